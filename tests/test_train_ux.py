"""What `supply-env train` tells a new user and what an interrupt keeps, and the typed factories.

* A run says what is being learned: every periodic evaluation is printed next to the scripted
  policies' levels on the same episodes, a short run still gets a curve, and the run ends with
  the commands to run next.
* The project's own recipe trains without library warnings (SB3's mini-batch warning,
  matplotlib's empty legend).
* Ctrl-C writes a checkpoint and prints the ``--resume`` command; that command continues the
  run exactly (the same weights and logs as an uninterrupted run).
* ``parallel_env`` and ``vector_env`` type their keywords with the env's TypedDicts (an editor
  shows them) and the package ships ``py.typed``.
"""

from __future__ import annotations

import contextlib
import csv
import importlib.util
import inspect
import io
import os
import re
import shlex
import signal
import subprocess
import sys
import time
import tomllib
import typing
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest

import supply_env
from supply_env.envs.config import EnvOptions, EnvSettings, ParallelEnvKwargs
from supply_env.envs.parallel import PARALLEL_ENV_KWARGS, SupplyCoverageParallelEnv
from supply_env.envs.vector import SupplyCoverageVectorEnv

REPOSITORY = Path(__file__).resolve().parent.parent
HAS_TRAIN = all(importlib.util.find_spec(m) is not None for m in ("stable_baselines3", "torch", "yaml"))
needs_train = pytest.mark.skipif(not HAS_TRAIN, reason="needs the train extra")


# --------------------------------------------------------------------------------------------
# typing
# --------------------------------------------------------------------------------------------
def _parameters(function, skip=("self",)):
    return [p for p in inspect.signature(function).parameters.values() if p.name not in skip]


def test_parallel_env_shows_the_envs_arguments():
    """The factory types its keywords with one TypedDict (PEP 692, shown by editors, checked by
    type checkers): every argument `EnvSettings.create` validates, with its annotation, and the
    view's own ``roster`` and ``render_mode``, in the order errors list them."""
    (factory,) = _parameters(supply_env.parallel_env)
    assert (factory.kind, factory.annotation) == (inspect.Parameter.VAR_KEYWORD, "Unpack[ParallelEnvKwargs]")
    typed = typing.get_type_hints(ParallelEnvKwargs)
    settings = typing.get_type_hints(EnvSettings.create)
    del settings["return"]
    own = typing.get_type_hints(SupplyCoverageParallelEnv.__init__)
    assert typed == settings | {"roster": own["roster"], "render_mode": own["render_mode"]}
    assert list(PARALLEL_ENV_KWARGS) == [p.name for p in _parameters(EnvSettings.create, skip=("cls",))] + [
        "roster",
        "render_mode",
    ]


def test_vector_env_shows_the_vector_envs_arguments():
    factory = {p.name: p for p in _parameters(supply_env.vector_env)}
    assert list(factory) == ["scenario", "num_envs", "num_threads", "autoreset", "options"]
    assert factory["options"].annotation == "Unpack[EnvOptions]"
    own = {p.name: p for p in _parameters(SupplyCoverageVectorEnv.__init__) if p.kind is not p.VAR_KEYWORD}
    settings = {p.name: p for p in _parameters(EnvSettings.create, skip=("cls",))}
    for name in ("num_envs", "num_threads", "autoreset"):
        assert (factory[name].default, factory[name].annotation) == (own[name].default, own[name].annotation), name
    assert factory["scenario"].default == settings["scenario"].default
    assert factory["scenario"].annotation == settings["scenario"].annotation
    typed = typing.get_type_hints(EnvOptions)
    assert {"scenario", *typed} == set(settings)
    hints = typing.get_type_hints(EnvSettings.create)
    assert all(typed[name] == hints[name] for name in typed)


def test_the_factories_still_build_the_env_and_reject_unknown_keywords():
    env = supply_env.parallel_env(scenario="paper2", max_cycles=7, tau=16.0)
    assert (env.max_cycles, env.tau, len(env.possible_agents)) == (7, 16.0, 10)
    venv = supply_env.vector_env("paper2", 3, autoreset=False, max_cycles=7)
    assert (venv.num_envs, venv.max_cycles, venv.autoreset) == (3, 7, False)
    with pytest.raises(TypeError, match=r"parallel_env\(\) got an unexpected keyword argument 'max_cycle'; "):
        supply_env.parallel_env(max_cycle=3)
    with pytest.raises(TypeError, match=r"accepted: \['scenario', 'max_cycles', .*'render_mode'\]"):
        supply_env.parallel_env(max_cycle=3)
    with pytest.raises(
        TypeError,
        match=r"vector_env\(\) got an unexpected keyword argument 'roster'; "
        r"accepted: \['scenario', 'num_envs', 'num_threads', 'autoreset', 'max_cycles'",
    ):
        supply_env.vector_env(roster="variable")


def test_the_package_ships_py_typed():
    assert (REPOSITORY / "supply_env" / "py.typed").is_file()
    package_data = tomllib.loads((REPOSITORY / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert "py.typed" in package_data["supply_env"]


# --------------------------------------------------------------------------------------------
# a tiny run of the project's own recipe
# --------------------------------------------------------------------------------------------
# ppo_scratch.yml evaluates every 50000 timesteps; this run has 2 iterations of 1920 (64 steps x
# 2 copies x 15 robot slots), so the evaluation interval is cut to 3840 // 4 = 960.
SCRATCH = [
    *("--hyperparams", str(REPOSITORY / "training" / "hyperparams" / "ppo_scratch.yml")),
    *("--scenario", "paper1", "--n-envs", "2", "--max-cycles", "50", "--n-steps", "64"),
    *("--n-epochs", "2", "--total-timesteps", "3840", "--eval-episodes", "2", "--progress-bar", "false"),
]
LIBRARY_WARNINGS = (r"You have specified a mini-batch size", r"No artists with labels found to put in legend")


@pytest.fixture(scope="module")
def scratch_run(tmp_path_factory):
    """The run, its stdout and stderr, and every warning it raised (those of `LIBRARY_WARNINGS`
    are errors: the run fails on one)."""
    pytest.importorskip("stable_baselines3")
    from supply_env.training import train

    out = tmp_path_factory.mktemp("scratch")
    stdout, stderr = io.StringIO(), io.StringIO()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # Python's default filters hide ResourceWarning from users, and the garbage collector
        # raises it wherever it happens to run (here: files an earlier test left unclosed)
        warnings.simplefilter("ignore", ResourceWarning)
        for message in LIBRARY_WARNINGS:
            warnings.filterwarnings("error", message=message)
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            assert train.main([*SCRATCH, "--out-dir", str(out), "--run-name", "try"]) == 0
    return out / "try", stdout.getvalue(), stderr.getvalue(), caught


@needs_train
def test_the_scratch_recipe_raises_no_warning(scratch_run):
    _, _, _, caught = scratch_run
    assert [f"{w.filename}:{w.lineno}: {w.message}" for w in caught] == []


def _eval_rows(run: Path) -> list[dict[str, str]]:
    with open(run / "eval.csv", newline="") as fh:
        return list(csv.DictReader(fh))


@needs_train
def test_a_short_run_evaluates_at_every_iteration_and_at_the_end(scratch_run):
    run, _, err, _ = scratch_run
    assert [int(r["timesteps"]) for r in _eval_rows(run)] == [0, 1920, 3840]
    assert "evaluating every 960 timesteps instead" in err
    assert (
        "a rollout is 64 steps x 30 = 1920 timesteps, cut into 2 mini-batches per epoch (1 of 1024, one of 896)" in err
    )
    assert (run / "learning_curves.png").stat().st_size > 0


@needs_train
def test_every_evaluation_is_printed_against_qp_and_lloyd_on_the_same_episodes(scratch_run, tmp_path):
    """The printed levels are eval.csv's and eval_reference.csv's, and the references are what
    `supply-env evaluate` gives qp and lloyd on the periodic evaluation's episodes."""
    from supply_env.training import evaluate

    run, _, err, _ = scratch_run
    printed = re.findall(r"eval at (\d+) timesteps: final J (\S+) \(same episodes: qp (\S+), lloyd (\S+);", err)
    assert [int(p[0]) for p in printed] == [0, 1920, 3840]
    with open(run / "eval_reference.csv", newline="") as fh:
        references = {r["policy"]: float(r["final_J_median"]) for r in csv.DictReader(fh)}
    for (_, ppo, qp, lloyd), row in zip(printed, _eval_rows(run), strict=True):
        assert float(ppo) == pytest.approx(float(row["final_J_median"]), rel=1e-3)  # printed to 4 digits
        assert (float(qp), float(lloyd)) == pytest.approx((references["qp"], references["lloyd"]), rel=1e-3)

    args = ["--policies", "qp", "lloyd", "--seed", "20000", "--episodes", "2", "--max-cycles", "50"]
    args += ["--env-kwargs", '{"tau": 32.0}', "--out-dir", str(tmp_path / "ev"), "--progress-bar", "false"]
    assert evaluate.main(args) == 0
    with open(tmp_path / "ev" / "summary.csv", newline="") as fh:
        summary = {r["policy"]: float(r["final_J_median"]) for r in csv.DictReader(fh)}
    assert references == pytest.approx({"qp": summary["qp"], "lloyd": summary["lloyd"]}, rel=1e-12)


@needs_train
def test_the_run_ends_with_the_next_commands(scratch_run):
    from supply_env.training import evaluate

    run, out, _, _ = scratch_run
    lines = out.splitlines()
    assert lines[-4:-2] == [f"run folder: {run}", "next:"]
    command, board = (shlex.split(line) for line in lines[-2:])
    assert board == ["tensorboard", "--logdir", str(run / "tb")] and (run / "tb").is_dir()
    assert command[:2] == ["supply-env", "evaluate"]
    cfg = evaluate.parse_args(command[2:])  # a command the evaluate parser accepts as it is
    assert cfg.policies == [str(run / "model.zip"), "qp", "lloyd"] and (run / "model.zip").is_file()
    assert (cfg.scenario, cfg.out_dir) == ("paper1", str(run / "eval"))


def test_learning_curves_of_a_run_without_evaluations_draw_no_empty_legend(tmp_path):
    from supply_env.training.curves import plot_learning_curves

    (tmp_path / "progress.csv").write_text("time/total_timesteps,rollout/ep_rew_mean\n480,-3.5\n960,-3.1\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert plot_learning_curves(tmp_path, tmp_path / "curves.png").stat().st_size > 0


def test_eval_every_gives_a_short_run_a_curve():
    from supply_env.training.runs import EVALUATIONS_AT_LEAST, eval_every

    assert EVALUATIONS_AT_LEAST == 4
    assert eval_every(50_000, 600_000) == 50_000  # a long run keeps its recipe's interval
    assert eval_every(50_000, 20_000) == 5_000
    assert eval_every(50_000, 3) == 1
    assert eval_every(0, 20_000) == 0  # no evaluation stays none


# --------------------------------------------------------------------------------------------
# Ctrl-C
# --------------------------------------------------------------------------------------------
# 20 iterations of 480 timesteps (32 steps x 15 robot slots); no periodic checkpoint or
# evaluation, so the interrupt's checkpoint is the only one
TINY = [
    *("--scenario", "paper1", "--bc-teacher", "none", "--n-envs", "1", "--max-cycles", "20"),
    *("--n-steps", "32", "--batch-size", "240", "--n-epochs", "2", "--total-timesteps", "9600"),
    *("--checkpoint-freq", "0", "--eval-freq", "0", "--progress-bar", "false", "--tensorboard", "false"),
]


def _weights(zip_path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(zip_path) as archive:
        return {n: archive.read(n) for n in archive.namelist() if n.endswith(".pth")}


def _progress(run: Path) -> list[dict[str, str]]:
    from supply_env.training.checkpoints import WALL_CLOCK_COLUMNS

    with open(run / "progress.csv", newline="") as fh:
        return [{k: v for k, v in r.items() if k not in WALL_CLOCK_COLUMNS} for r in csv.DictReader(fh)]


@needs_train
def test_a_ctrl_c_while_a_checkpoint_is_written_waits_for_the_checkpoint():
    # the CI failure this guards: SIGINT inside torch.save left its zip writer half done, and
    # the RuntimeError it then raised replaced the KeyboardInterrupt (exit 1, nothing saved)
    from supply_env.training.sb3_backend import sigint_deferred

    written = []
    with pytest.raises(KeyboardInterrupt):
        with sigint_deferred():
            os.kill(os.getpid(), signal.SIGINT)
            written.append("the rest of the checkpoint")
    assert written == ["the rest of the checkpoint"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


@needs_train
def test_ctrl_c_saves_a_checkpoint_and_its_resume_command_continues_exactly(tmp_path):
    from supply_env.training import train
    from supply_env.training.checkpoints import checkpoint_stems, is_complete

    run = tmp_path / "cut"
    process = subprocess.Popen(
        [sys.executable, "-m", "supply_env.cli", "train", *TINY, "--out-dir", str(tmp_path), "--run-name", "cut"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "NUMBA_NUM_THREADS": "1"},
    )
    deadline = time.monotonic() + 600
    while process.poll() is None and time.monotonic() < deadline:
        if (run / "progress.csv").is_file() and len((run / "progress.csv").read_text().splitlines()) >= 3:
            break  # two iterations done: the third is under way
        time.sleep(0.05)
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=300)
    assert process.returncode == 130, err
    assert err.rstrip().endswith("supply-env train: interrupted")
    hint = re.search(r"^continue it with: (.*)$", err, re.MULTILINE)
    assert hint is not None, err
    assert shlex.split(hint.group(1)) == ["supply-env", "train", "--resume", str(run)]
    stems = checkpoint_stems(run)
    assert len(stems) == 1 and is_complete(stems[0][1]) and stems[0][0] in range(480, 9600, 480)
    assert f"saved checkpoint {stems[0][1]}.zip ({stems[0][0]} timesteps" in err
    assert not (run / "model.zip").exists()

    assert train.main(shlex.split(hint.group(1))[2:]) == 0  # the printed command, as it is
    assert train.main([*TINY, "--out-dir", str(tmp_path), "--run-name", "ref"]) == 0
    ref = tmp_path / "ref"
    assert _weights(run / "model.zip") == _weights(ref / "model.zip")
    assert _progress(run) == _progress(ref) and len(_progress(ref)) == 21
    assert np.isfinite(float(_progress(run)[-1]["train/loss"]))
