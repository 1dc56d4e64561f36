"""Faults lose nothing: atomic files, exact resume of training, resumed evaluation, and the
command line a new user meets (validation, overwrite rules, labels, help, errors, bars).

The kill itself is simulated: a finished run folder is copied and put back into the state a
SIGKILL at a given moment leaves (later checkpoints and log rows present, a checkpoint or a
log row cut half way). ``benchmarks/fault_resume.py`` kills real processes.
"""

from __future__ import annotations

import csv
import importlib.util
import io
import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from supply_env import cli
from supply_env.utils.files import atomic_path, atomic_write_text, complete_lines

HAS_TRAIN = all(importlib.util.find_spec(m) is not None for m in ("stable_baselines3", "torch", "yaml"))
needs_train = pytest.mark.skipif(not HAS_TRAIN, reason="needs the train extra")


# --------------------------------------------------------------------------------------------
# files
# --------------------------------------------------------------------------------------------
def test_atomic_write_keeps_the_old_file_when_the_writer_fails(tmp_path):
    target = tmp_path / "table.csv"
    atomic_write_text(target, "old\n")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half of the new")
        raise RuntimeError("killed")
    assert target.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["table.csv"], "no temporary file left behind"
    with atomic_path(tmp_path / "plot.png") as tmp:
        assert tmp.suffix == ".png" and tmp.parent == tmp_path  # libraries choose the format by suffix
        tmp.write_bytes(b"png")
    assert (tmp_path / "plot.png").read_bytes() == b"png"


def test_complete_lines_drops_a_line_cut_by_a_kill(tmp_path):
    journal = tmp_path / "j.jsonl"
    journal.write_text('{"a": 1}\n{"a": 2}\n{"a"')
    assert complete_lines(journal) == ['{"a": 1}', '{"a": 2}']
    assert complete_lines(tmp_path / "missing") == []


# --------------------------------------------------------------------------------------------
# training: exact continuation
# --------------------------------------------------------------------------------------------
TINY_PAPER1 = [
    "--scenario",
    "paper1",
    "--bc-teacher",
    "none",
    "--n-envs",
    "1",
    "--max-cycles",
    "20",  # episodes of 20 steps, rollouts of 32: checkpoints fall mid-episode
    "--n-steps",
    "32",
    "--batch-size",
    "240",
    "--n-epochs",
    "2",
    "--total-timesteps",
    "1920",  # 4 iterations of 480 timesteps (32 steps x 15 robot slots)
    "--checkpoint-freq",
    "960",
    "--eval-freq",
    "960",
    "--eval-episodes",
    "1",
    "--progress-bar",
    "false",
]


def _progress(run: Path) -> list[dict[str, str]]:
    """progress.csv without its wall-clock columns."""
    from supply_env.training.checkpoints import WALL_CLOCK_COLUMNS

    rows = list(csv.DictReader(open(run / "progress.csv", newline="")))
    return [{k: v for k, v in r.items() if k not in WALL_CLOCK_COLUMNS} for r in rows]


def _weights(zip_path: Path) -> dict[str, bytes]:
    """The torch state files inside an SB3 .zip (policy, optimiser), byte for byte."""
    with zipfile.ZipFile(zip_path) as archive:
        return {n: archive.read(n) for n in archive.namelist() if n.endswith(".pth")}


@pytest.fixture(scope="module")
def paper1_run(tmp_path_factory):
    """One uninterrupted tiny paper1 run (the reference)."""
    pytest.importorskip("stable_baselines3")
    from supply_env.training import train

    out = tmp_path_factory.mktemp("train")
    assert train.main([*TINY_PAPER1, "--out-dir", str(out), "--run-name", "ref"]) == 0
    return out / "ref"


@needs_train
def test_resume_after_a_kill_continues_bit_for_bit(paper1_run, tmp_path):
    """A kill while writing checkpoint 1920's files, after progress rows beyond checkpoint 960
    had been written (one of them cut): --resume auto picks checkpoint 960, drops the rows
    after it, and ends with the same weights, optimiser, logs and evaluations as the
    uninterrupted run."""
    from supply_env.training import train

    run = tmp_path / "ref"
    shutil.copytree(paper1_run, run)
    (run / "checkpoints" / "ppo_1920.json").unlink()  # its marker is written last: incomplete
    for name in ("model.zip", "model.json", "model.vecnormalize.pkl", "learning_curves.png"):
        (run / name).unlink()
    with open(run / "progress.csv", "a") as fh:
        fh.write("0.1,0.2,0.3")  # a row cut by the kill
    assert train.main([*TINY_PAPER1, "--out-dir", str(tmp_path), "--run-name", "ref", "--resume", "auto"]) == 0

    assert _progress(run) == _progress(paper1_run)
    assert len(_progress(run)) == 5  # 4 iterations + the last update's row, none lost or doubled
    assert (run / "eval.csv").read_text() == (paper1_run / "eval.csv").read_text()
    assert _weights(run / "model.zip") == _weights(paper1_run / "model.zip")
    assert _weights(run / "checkpoints" / "ppo_1920.zip") == _weights(paper1_run / "checkpoints" / "ppo_1920.zip")
    commands = (run / "command.txt").read_text()
    assert commands.count("supply-env train") == 2 and "--resume auto" in commands


@needs_train
def test_resume_from_the_warm_start_checkpoint_is_exact(tmp_path):
    """The DAgger warm start's checkpoint (before PPO's first rollout) resumes exactly too."""
    from supply_env.training import train

    args = [*TINY_PAPER1, "--total-timesteps", "960", "--out-dir", str(tmp_path), "--tensorboard", "false"]
    args[args.index("--bc-teacher") + 1] = "lloyd"
    bc = ["--bc-rounds", "1", "--bc-episodes", "1", "--bc-epochs", "1"]
    assert train.main([*args, *bc, "--run-name", "ref"]) == 0
    shutil.copytree(tmp_path / "ref", tmp_path / "cut")
    cut = tmp_path / "cut"
    assert train.main(["--resume", str(cut / "checkpoints" / "ppo_0_bc.zip"), "--progress-bar", "false"]) == 0
    assert _weights(cut / "model.zip") == _weights(tmp_path / "ref" / "model.zip")
    assert _progress(cut) == _progress(tmp_path / "ref")
    assert (cut / "eval.csv").read_text() == (tmp_path / "ref" / "eval.csv").read_text()
    assert (cut / "bc.csv").read_text() == (tmp_path / "ref" / "bc.csv").read_text()


@needs_train
def test_resume_without_the_saved_random_state_is_not_exact(paper1_run, tmp_path, monkeypatch):
    """The comparison above can fail: resuming with SB3's save alone (random states, env
    copies and normaliser accumulators as a fresh process has them) changes the weights."""
    from supply_env.training import checkpoints, train

    run = tmp_path / "ref"
    shutil.copytree(paper1_run, run)
    monkeypatch.setattr(checkpoints, "restore_random_state", lambda model, state: None)
    assert train.main(["--resume", str(run / "checkpoints" / "ppo_960.zip"), "--progress-bar", "false"]) == 0
    assert _weights(run / "model.zip")["policy.pth"] != _weights(paper1_run / "model.zip")["policy.pth"]
    assert not (run / "checkpoints" / "ppo_1920.json").exists() or _weights(
        run / "checkpoints" / "ppo_1920.zip"
    ) != _weights(paper1_run / "checkpoints" / "ppo_1920.zip")


@needs_train
def test_tensorboard_events_after_the_checkpoint_are_replaced(paper1_run, tmp_path):
    from supply_env.training import train
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = tmp_path / "ref"
    shutil.copytree(paper1_run, run)
    assert train.main(["--resume", str(run / "checkpoints" / "ppo_960.zip"), "--progress-bar", "false"]) == 0

    def scalars(folder):
        acc = EventAccumulator(str(folder), size_guidance={"scalars": 0})
        acc.Reload()
        return {t: [(e.step, e.value) for e in acc.Scalars(t)] for t in acc.Tags()["scalars"] if t != "time/fps"}

    assert len(list((run / "tb").iterdir())) == 2  # the killed run's events and the resumed run's
    assert scalars(run / "tb") == scalars(paper1_run / "tb")


@needs_train
def test_existing_run_folder_is_refused_without_overwrite_or_resume(paper1_run, tmp_path):
    from supply_env.training import train
    from supply_env.training.config import ConfigError

    args = [*TINY_PAPER1, "--total-timesteps", "480", "--out-dir", str(tmp_path), "--run-name", "ref"]
    shutil.copytree(paper1_run, tmp_path / "ref")
    with pytest.raises(ConfigError, match="already exists.*--resume auto.*--overwrite"):
        train.main(args)
    assert train.main([*args, "--overwrite"]) == 0
    assert not (tmp_path / "ref" / "checkpoints" / "ppo_960.zip").exists(), "the old run's files are gone"
    assert json.loads((tmp_path / "ref" / "model.json").read_text())["num_timesteps"] == 480
    with pytest.raises(ConfigError, match=r"TrainConfig\.learning_rate: a resumed run keeps its configuration"):
        train.main([*args, "--resume", "auto", "--learning-rate", "0.1"])
    with pytest.raises(ConfigError, match="cannot be combined"):
        train.main([*args, "--resume", "auto", "--overwrite"])
    # a folder whose checkpoints are not resumable (an earlier version's) is not restarted
    shutil.rmtree(tmp_path / "ref" / "checkpoints", ignore_errors=True)
    (tmp_path / "ref" / "checkpoints").mkdir()
    (tmp_path / "ref" / "checkpoints" / "ppo_480.json").write_text('{"num_timesteps": 480}')
    with pytest.raises(ConfigError, match="holds results but no resumable checkpoint"):
        train.main([*args, "--total-timesteps", "960", "--resume", "auto"])
    assert (tmp_path / "ref" / "model.zip").is_file(), "nothing deleted"


@needs_train
def test_train_progress_bar_counts_the_timesteps_it_will_reach(tmp_path, capsys):
    """total_timesteps 1000 with rollouts of 480: the run ends at 1440, and says so."""
    from supply_env.training import train

    args = [*TINY_PAPER1, "--total-timesteps", "1000", "--eval-freq", "0", "--checkpoint-freq", "0"]
    args[args.index("--progress-bar") + 1] = "true"
    assert train.main([*args, "--out-dir", str(tmp_path), "--run-name", "bar", "--tensorboard", "false"]) == 0
    err = capsys.readouterr().err
    assert "this run ends at 1440, not total_timesteps=1000" in err
    assert "1440/1440" in err and "/1000" not in err


# --------------------------------------------------------------------------------------------
# evaluation: resume, no mixed folders, validation, labels
# --------------------------------------------------------------------------------------------
EVAL = ["--policies", "qp", "lloyd", "random", "--episodes", "3", "--max-cycles", "4", "--progress-bar", "false"]


def _evaluate(args):
    from supply_env.training import evaluate

    return evaluate.main(args)


def _files(folder: Path) -> dict[str, bytes]:
    return {
        p.name: p.read_bytes() for p in folder.iterdir() if p.name not in ("command.txt", "config.yaml", "boxplot.png")
    }


@needs_train
def test_evaluate_resume_reuses_completed_episodes_and_gives_the_same_tables(tmp_path, monkeypatch):
    from supply_env.training import evaluate

    assert _evaluate([*EVAL, "--out-dir", str(tmp_path / "ref")]) == 0
    # the state of a kill after 4 episodes (the 5th row half written)
    work = tmp_path / "run.partial"
    work.mkdir()
    for name in ("config.yaml", "models.json", "command.txt"):
        shutil.copy(tmp_path / "ref" / name, work / name)
    lines = (tmp_path / "ref" / "episodes.csv").read_text().splitlines()
    (work / "episodes.csv").write_text("\n".join(lines[:5]) + "\n" + lines[5][:12])
    from supply_env.training.config import ConfigError

    with pytest.raises(ConfigError, match="interrupted evaluation; add --resume"):
        _evaluate([*EVAL, "--out-dir", str(tmp_path / "run")])
    seeds = []
    real, real_batched = evaluate.run_episode, evaluate.run_batched_episodes
    monkeypatch.setattr(
        evaluate, "run_episode", lambda env, policy, seed, *rest: seeds.append(seed) or real(env, policy, seed, *rest)
    )
    # paper1 episodes run as copies of the batched env (--num-envs): count those too
    monkeypatch.setattr(
        evaluate, "run_batched_episodes", lambda *args, **kw: seeds.extend(args[2]) or real_batched(*args, **kw)
    )
    assert _evaluate([*EVAL, "--out-dir", str(tmp_path / "run"), "--resume"]) == 0
    assert len(seeds) == 9 - 4, "only the episodes not finished before the kill run again"
    assert not work.exists()
    assert _files(tmp_path / "run") == _files(tmp_path / "ref")
    # a complete folder resumed again runs nothing and changes nothing
    seeds.clear()
    assert _evaluate([*EVAL, "--out-dir", str(tmp_path / "run"), "--resume"]) == 0
    assert seeds == [] and _files(tmp_path / "run") == _files(tmp_path / "ref")
    with pytest.raises(ConfigError, match="different max_cycles"):
        _evaluate([*EVAL, "--max-cycles", "5", "--out-dir", str(tmp_path / "run"), "--resume"])


@needs_train
def test_failed_evaluate_leaves_earlier_results_untouched(tmp_path, monkeypatch):
    from supply_env.training import evaluate
    from supply_env.training.config import ConfigError

    out = tmp_path / "eval"
    assert _evaluate([*EVAL, "--out-dir", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(ConfigError, match="already holds results.*--overwrite.*--resume"):
        _evaluate([*EVAL, "--out-dir", str(out)])
    # the refusal comes before any policy is loaded (a model takes seconds: torch)
    monkeypatch.setattr(evaluate, "resolve_policy", lambda *a, **k: pytest.fail("a policy was loaded first"))
    with pytest.raises(ConfigError, match="already holds results"):
        _evaluate([*EVAL, "--out-dir", str(out)])
    monkeypatch.undo()
    calls = []
    real = evaluate.run_episode

    def failing(env, policy, seed, on_step=None):
        calls.append(seed)
        if len(calls) == 2:
            raise RuntimeError("the machine ran out of memory")
        return real(env, policy, seed, on_step)

    monkeypatch.setattr(evaluate, "run_episode", failing)
    real_batched = evaluate.run_batched_episodes

    def failing_batched(make_venv, make_policy, seeds, num_envs, on_chunk=None, on_step=None):
        calls.append(seeds)
        if len(calls) == 2:  # the second policy (paper1 runs its episodes as batched copies)
            raise RuntimeError("the machine ran out of memory")
        return real_batched(make_venv, make_policy, seeds, num_envs, on_chunk, on_step)

    monkeypatch.setattr(evaluate, "run_batched_episodes", failing_batched)
    with pytest.raises(RuntimeError):
        _evaluate([*EVAL, "--episodes", "4", "--out-dir", str(out), "--overwrite"])
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before, "old results intact, nothing mixed in"
    assert (tmp_path / "eval.partial" / "episodes.csv").is_file()


@needs_train
def test_unknown_policy_is_rejected_before_any_episode(tmp_path, monkeypatch, capsys):
    from supply_env.training import evaluate

    monkeypatch.setattr(evaluate, "run_episode", lambda *a: pytest.fail("an episode ran"))
    monkeypatch.setattr(evaluate, "run_batched_episodes", lambda *a, **k: pytest.fail("an episode ran"))
    status = cli.main(["evaluate", "--policies", "qp", "lloyd", "ppo", "--out-dir", str(tmp_path / "e")])
    err = capsys.readouterr().err
    assert status == 2 and len(err.strip().splitlines()) == 1
    valid = ", ".join((*evaluate.NAMED_MODELS, *evaluate.SCRIPTED))  # every name, listed in the message
    assert "unknown policy 'ppo'" in err and f"valid: {valid}" in err
    assert all(f" {name}," in err for name in ("default", "scratch", "imitation", "qp", "lloyd"))
    assert cli.main(["evaluate", "--policies", "qp", "nope.zip", "--out-dir", str(tmp_path / "e")]) == 2
    assert "model file 'nope.zip' does not exist" in capsys.readouterr().err
    assert not (tmp_path / "e").exists() and not (tmp_path / "e.partial").exists()


@needs_train
def test_models_with_the_same_file_name_are_labelled_by_their_run_folders(tmp_path):
    from supply_env.training.config import ConfigError
    from supply_env.training.evaluate import policy_labels

    a, b = tmp_path / "runs" / "a" / "model.zip", tmp_path / "runs" / "b" / "model.zip"
    c = tmp_path / "runs" / "c" / "checkpoints" / "ppo_960.zip"
    d = tmp_path / "runs" / "d" / "checkpoints" / "ppo_960.zip"
    assert policy_labels(["qp", str(a), str(b)]) == ["qp", "ppo:a/model", "ppo:b/model"]
    assert policy_labels([str(c), str(d), str(a)]) == [
        "ppo:c/checkpoints/ppo_960",
        "ppo:d/checkpoints/ppo_960",
        "ppo:model",
    ]
    with pytest.raises(ConfigError, match="listed twice"):
        policy_labels([str(a), str(tmp_path / "runs" / "x" / ".." / "a" / "model.zip")])


@needs_train
def test_evaluate_progress_bars_count_episode_steps_per_policy(tmp_path, capsys):
    args = [a if a != "false" else "true" for a in EVAL]
    assert _evaluate([*args, "--out-dir", str(tmp_path / "e")]) == 0
    err = capsys.readouterr().err
    for label in ("qp", "lloyd", "random"):  # 3 episodes x 4 steps each, one bar per policy
        assert f"{label} (3 episodes x 4 steps): 100%" in err and "12/12" in err
    assert "36/36" not in err


@needs_train
def test_python_harness_evaluates_a_callable_on_the_same_episodes(tmp_path):
    """A callable that stays put (per dict, and batched) gives exactly the rows of the
    scripted stationary policy: same seeded episodes, same table."""
    from supply_env.training.config import EvalConfig
    from supply_env.training.evaluate import BatchedPolicy, evaluate

    cfg = EvalConfig(policies=["stationary", "lloyd"], episodes=2, max_cycles=4, out_dir=str(tmp_path / "h"))
    cfg.progress_bar = False

    def still(observations):
        return {agent: np.zeros(2, dtype=np.float32) for agent in observations}

    summary, table = evaluate(
        cfg, policies={"mine": still, "mine-batched": BatchedPolicy(lambda x: np.zeros((len(x), 2)))}
    )
    by = {s["policy"]: s for s in summary}
    for label in ("mine", "mine-batched"):
        assert {k: v for k, v in by[label].items() if k != "policy"} == {
            k: v for k, v in by["stationary"].items() if k != "policy"
        }
    rows = list(csv.DictReader(open(tmp_path / "h" / "episodes.csv", newline="")))
    assert [r["policy"] for r in rows] == ["stationary"] * 2 + ["lloyd"] * 2 + ["mine"] * 2 + ["mine-batched"] * 2
    assert "| mine |" in table and (tmp_path / "h" / "results.md").read_text() == table
    with pytest.raises(TypeError, match=r"policies\['x'\] must be callable"):
        evaluate(cfg, policies={"x": 3})


# --------------------------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------------------------
@needs_train
def test_train_help_shows_the_values_of_the_chosen_scenario(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["train", "--scenario", "paper1", "--help"])
    assert info.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: 3e-05)" in text and "(default: team)" in text  # ppo.yml [paper1]
    assert "(default: 0.0003)" not in text and "Defaults shown are those of the --scenario" in text
    with pytest.raises(SystemExit):
        cli.main(["train", "--scenario", "mpe2_simple_spread", "--help"])
    assert "(default: 25)" in " ".join(capsys.readouterr().out.split())  # max_cycles of mpe2


@needs_train
def test_cli_errors_are_one_line_with_exit_status_2(capsys):
    assert cli.main(["train", "--gamma", "1.5"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--gamma must be in (0, 1]" in err and "Traceback" not in err


def test_train_without_the_train_extra_says_what_to_install():
    """A Python without yaml/torch/SB3 (blocked here by an import hook) gets one line."""
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('yaml', 'torch', 'stable_baselines3'):\n"
        "            raise ModuleNotFoundError(f'No module named {name!r}', name=name)\n"
        "sys.meta_path.insert(0, Block())\n"
        "from supply_env import cli\n"
        "raise SystemExit(cli.main(['train', '--help']))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip() == (
        "supply-env train: needs the 'train' extra (no module named 'yaml'): pip install 'supply_env[train]'"
    )


def test_reproduce_resume_ignores_a_checkpoint_line_cut_by_a_kill(tmp_path):
    from supply_env.baselines import reproduce

    args = ["--parts", "fig2", "--trials", "2", "--steps", "2", "--tau", "16", "--no-progress", "--out", str(tmp_path)]
    assert reproduce.main(args) == 0
    reference = (tmp_path / "fig2_trials.csv").read_text()
    checkpoint = tmp_path / "checkpoint_fig2.jsonl"
    lines = checkpoint.read_text().splitlines()
    checkpoint.write_text("\n".join(lines[:2]) + "\n" + lines[2][:30])  # killed while appending trial 3
    assert reproduce.main([*args, "--resume"]) == 0
    # 4 QP trials (trial 0 keeps its trajectory, never checkpointed) + 4 Lloyd trials (all)
    assert len(complete_lines(checkpoint)) == 4 + 4 and checkpoint.read_text().endswith("\n")

    def without_wall_time(text):
        return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in csv.DictReader(io.StringIO(text))]

    assert without_wall_time((tmp_path / "fig2_trials.csv").read_text()) == without_wall_time(reference)
    assert (tmp_path / "command.txt").read_text().count("supply-env reproduce") == 2
