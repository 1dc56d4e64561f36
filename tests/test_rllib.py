"""RLlib's PPO (new API stack, one policy shared by every robot) through RLlib's own PettingZoo
wrapper, ``ParallelPettingZooEnv``, on every registered id, on a local Ray.

RLlib pins gymnasium (ray 2.61.0: gymnasium 1.2.2), so ``.ci/run`` runs this file in a second
venv with the ``rllib`` extra. Without Ray it skips, unless ``SUPPLY_ENV_REQUIRE_RLLIB=1``
(set by ``.ci/run`` in that venv) says it must run.
"""

from __future__ import annotations

import csv
import importlib
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pettingzoo
import pytest

from supply_env.registration import ENV_IDS  # importing supply_env registers the ids
from tests.test_clients import doc_snippets, run_snippet
from training.rllib_backend import SAMPLE_TIMEOUT_S

CYCLES = 4  # short episodes: a 32-step batch spans eight of them, with new teams on paper1
BATCH = 32


def _require_ray():
    try:
        return importlib.import_module("ray")
    except ImportError as exc:
        if os.environ.get("SUPPLY_ENV_REQUIRE_RLLIB") == "1":
            pytest.fail(f"SUPPLY_ENV_REQUIRE_RLLIB=1 but ray is not installed ({exc}); pip install -e '.[rllib]'")
        pytest.skip("ray is not installed (pip install -e '.[rllib]', in its own venv)")


def test_docs_rllib_snippet_runs_verbatim():
    """docs/clients.md's RLlib snippet, as its own script (it starts and stops its own Ray, so
    this test comes before the ones that share the module's Ray)."""
    _require_ray()
    out = run_snippet(doc_snippets()["rllib"])
    assert int(float(out.split()[-1])) >= 200  # the snippet prints the env steps sampled


def _progress_rows(run: Path) -> list[dict[str, str]]:
    return list(csv.DictReader(open(run / "progress.csv"))) if (run / "progress.csv").is_file() else []


def test_ctrl_c_stops_at_an_iteration_boundary_saves_it_and_the_printed_command_resumes(tmp_path):
    """The SB3 path's Ctrl-C (exit 130, a checkpoint, the ``--resume`` command), here at the
    next iteration boundary. Its own processes and Ray, before the module's Ray starts."""
    _require_ray()
    batch = FAULT_STEPS * FAULT_COPIES * 15
    run = tmp_path / "cut"
    flags = [*FAULT_FLAGS, "--num-env-runners", "1", "--eval-freq", "0", "--checkpoint-freq", "0"]
    command = [sys.executable, "-m", "supply_env.cli", "train", "--backend", "rllib", *flags]
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    out = ["--out-dir", str(tmp_path), "--run-name", "cut", "--total-timesteps", str(200 * batch)]
    process = subprocess.Popen([*command, *out], stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 600
    while process.poll() is None and time.monotonic() < deadline and len(_progress_rows(run)) < 2:
        time.sleep(0.1)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=300)
    assert process.returncode == 130, err
    assert err.rstrip().endswith("supply-env train: interrupted")
    rows = _progress_rows(run)
    last = int(rows[-1]["time/total_timesteps"])
    assert 2 <= len(rows) < 200 and last == len(rows) * batch
    saved = run / "checkpoints" / f"rllib_{last}"
    assert saved.is_dir() and saved.with_suffix(".json").is_file()
    assert f"saved checkpoint {saved} ({last} timesteps, this iteration boundary)" in err
    hint = re.search(r"^continue it with: (.*)$", err, re.MULTILINE)
    assert hint is not None, err
    assert shlex.split(hint.group(1)) == ["supply-env", "train", "--resume", str(run)]
    more = ["--total-timesteps", str(last + batch)]
    resumed = subprocess.run(
        [*command[:3], *shlex.split(hint.group(1))[1:], *more], capture_output=True, text=True, env=env
    )
    assert resumed.returncode == 0, resumed.stderr
    assert f"from rllib_{last} ({last} timesteps)" in resumed.stderr
    assert [int(r["time/total_timesteps"]) for r in _progress_rows(run)] == [
        batch * (i + 1) for i in range(len(rows) + 1)
    ]


@pytest.fixture(scope="module")
def local_ray():
    ray = _require_ray()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def _creator(env_id):
    def make(config):
        # Ray's workers unpickle this function without running the driver's imports; importing
        # supply_env registers the ids there too.
        from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

        import supply_env  # noqa: F401

        return ParallelPettingZooEnv(pettingzoo.make("parallel", env_id, max_cycles=CYCLES))

    return make


@pytest.mark.parametrize("env_id", list(ENV_IDS))
def test_rllib_ppo_with_one_shared_policy_trains(local_ray, env_id):
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.tune.registry import register_env

    name = env_id.replace("/", "_")
    register_env(name, _creator(env_id))
    config = (
        PPOConfig()
        .environment(name)
        # the backend's timeout: RLlib's 60 s default drops the only sample on a loaded machine
        .env_runners(num_env_runners=1, sample_timeout_s=SAMPLE_TIMEOUT_S)
        .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent_id, episode, **kwargs: "shared")
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={"shared": RLModuleSpec()}))
        .training(train_batch_size_per_learner=BATCH, minibatch_size=BATCH, num_epochs=1)
    )
    algo = config.build_algo()
    try:
        robots = len(pettingzoo.make("parallel", env_id).possible_agents)
        before = {k: v.copy() for k, v in algo.get_module("shared").get_state().items()}
        result = algo.train()
        after = algo.get_module("shared").get_state()
    finally:
        algo.stop()
    runners, learner = result["env_runners"], result["learners"]["shared"]
    assert runners["num_env_steps_sampled_lifetime"] >= BATCH
    assert runners["num_episodes_lifetime"] >= BATCH // CYCLES - 1  # automatic resets happened
    # every possible robot is an agent of every episode, mapped to the one shared policy
    assert len(runners["num_agent_steps_sampled_lifetime"]) == robots
    assert learner["num_module_steps_trained_lifetime"] >= BATCH * robots
    assert np.isfinite(learner["total_loss"]) and np.isfinite(runners["episode_return_mean"])
    changed = [k for k in after if not np.array_equal(np.asarray(after[k]), np.asarray(before[k]))]
    assert changed, "the learner's update reached the env runner's module"


# --------------------------------------------------------------------------------------------
# supply-env train --backend rllib (training/rllib_backend.py) and its policies in evaluate
# --------------------------------------------------------------------------------------------
def test_without_ray_the_cli_names_the_rllib_extra(tmp_path):
    """Runs in either venv: ray hidden from the import system, the CLI says what to install."""
    code = (
        "import sys; sys.modules['ray'] = None\n"
        "from supply_env.cli import main\n"
        f"raise SystemExit(main(['train', '--backend', 'rllib', '--out-dir', {str(tmp_path)!r}, "
        "'--total-timesteps', '100']))\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert run.returncode == 2, run.stderr
    lines = [line for line in run.stderr.splitlines() if not line.startswith("note:")]
    assert lines == [
        "supply-env train: needs the 'rllib' extra (no module named 'ray'): pip install 'supply_env[rllib]'"
    ]


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="the guard reads /proc (Linux)")
@pytest.mark.parametrize("stopped", [False, True])
def test_the_guard_of_a_local_ray_ends_a_killed_drivers_processes(tmp_path, stopped):
    """`rllib_backend.GUARD` as `start_ray` starts it, under a stand-in driver whose child and
    grandchild play raylet and agent: SIGKILLing the driver takes both down (Ray's own fate
    sharing misses the agents), and a driver that said "stopped" (after ``ray.shutdown``) takes
    nothing down."""
    from supply_env.training.rllib_backend import GUARD

    driver = (
        "import subprocess, sys, os, time\n"
        f"guard = subprocess.Popen([sys.executable, '-c', {GUARD!r}, str(os.getpid())], stdin=subprocess.PIPE, "
        "text=True, start_new_session=True)\n"
        "tree = subprocess.Popen(['sh', '-c', 'sleep 600 & echo $!; wait'], stdout=subprocess.PIPE, text=True)\n"
        "print(guard.pid, tree.pid, tree.stdout.readline().strip(), flush=True)\n"
        f"time.sleep(3)\nif {stopped}:\n    guard.communicate('stopped')\ntime.sleep(600)\n"
    )
    process = subprocess.Popen([sys.executable, "-c", driver], stdout=subprocess.PIPE, text=True)
    guard, child, grandchild = map(int, process.stdout.readline().split())
    try:
        time.sleep(5)  # the guard has looked at the tree (every second), and been told "stopped" or not
        process.kill()
        process.wait()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and (_alive(child) or _alive(grandchild)) and not stopped:
            time.sleep(0.2)
        assert _alive(child) == _alive(grandchild) == stopped
        assert not _alive(guard)
    finally:
        for pid in (child, grandchild, guard):
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_rllib_env_has_the_team_as_agents_and_disjoint_seeds():
    _require_ray()
    from supply_env.training.rllib_env import SupplyMultiAgentEnv

    config = {
        "scenario": "paper1",
        "max_cycles": 3,
        "reward": "team",
        "env_kwargs": {"tau": 32.0},
        "cost_transform": "log",
        "log_eps": 1e-5,
        "obs_features": "none",
        "seed": 5,
        "copies": 3,
    }

    class Context(dict):  # RLlib's EnvContext: the config dict with the runner's index
        worker_index = 2

    env = SupplyMultiAgentEnv(Context(config))
    # RLlib resets copy 1 of runner 2 with 5 + 2 + 1; it plays seed 5 + 2 * 3 + 1
    assert env.own_seed(5 + 2 + 1) == 12 and env.own_seed(None) is None
    assert {env.own_seed(5 + w + c) for w in (2,) for c in range(3)} == {11, 12, 13}
    observations, infos = env.reset(seed=8)
    reference = pettingzoo.make("parallel", "supply_env/SupplyCoveragePaper1-v0", max_cycles=3, tau=32.0)
    _, ref_infos = reference.reset(seed=12)
    team = [a for a in reference.agents if ref_infos[a]["present"]]
    assert list(observations) == team == env.agents and 5 <= len(team) <= 15
    assert len(env.possible_agents) == 15 and set(env.observation_spaces) == set(env.possible_agents)
    for step in range(3):
        observations, rewards, terminated, truncated, infos = env.step({a: np.zeros(2, np.float32) for a in team})
        assert set(observations) == set(rewards) == set(team)
        assert truncated["__all__"] == (step == 2) and not terminated["__all__"]
    assert env.agents == []


CONNECTORS = ("env_to_module_connector", "module_to_env_connector")


def _state(checkpoint: Path, part: str):
    """One component's state in an RLlib checkpoint, without its timers (wall-clock averages)."""
    import pickle

    state = pickle.loads((checkpoint / part).read_bytes())
    state.pop("metrics_logger", None)
    return state


def _assert_same(a, b, where: str) -> None:
    """Nested dicts / lists of arrays, tensors and scalars equal bit for bit."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            _assert_same(a[key], b[key], f"{where}/{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same(x, y, f"{where}[{i}]")
    elif hasattr(a, "shape"):
        assert np.array_equal(np.asarray(a), np.asarray(b)), where
    else:
        assert a == b, where


def _train(*flags):
    from supply_env.cli import main

    return main(["train", "--backend", "rllib", *flags])


def test_train_backend_rllib_checkpoints_resumes_and_evaluates(local_ray, tmp_path, capsys):
    """Two iterations with a checkpoint after each; resume from the first (the weights are the
    checkpoint's, the counters continue); then evaluate the run beside lloyd."""
    import torch
    from supply_env.training.rllib_policy import load_rllib_policy

    from supply_env.cli import main

    steps, copies, slots, cycles = 8, 2, 15, 8
    batch = steps * copies * slots  # timesteps of one iteration: n_steps x n_envs env steps, 15 robot slots
    flags = [
        *("--scenario", "paper1", "--bc-teacher", "none", "--max-cycles", str(cycles)),
        *("--normalize-obs", "false", "--normalize-reward", "false"),
        *("--n-steps", str(steps), "--n-envs", str(copies), "--batch-size", "32", "--n-epochs", "1"),
        *("--learning-rate", "1e-5", "--learning-rate-schedule", "constant", "--log-std-init", "-0.5"),
        *("--env-kwargs", '{"tau": 32.0}', "--eval-freq", str(batch), "--eval-episodes", "1"),
        *("--checkpoint-freq", str(batch), "--num-env-runners", "1", "--progress-bar", "false"),
        *("--out-dir", str(tmp_path), "--run-name", "run"),
    ]
    assert _train(*flags, "--total-timesteps", str(2 * batch)) == 0
    out, err = capsys.readouterr()
    # ... and ends with the next commands, the run folder being its model
    assert f"  supply-env evaluate --policies {tmp_path / 'run'} qp lloyd --scenario paper1" in out
    # the SB3 path's schedule and lines: before training, at each boundary, against QP/Lloyd
    for t in (0, batch, 2 * batch):
        assert re.search(rf"^eval at {t} timesteps: final J \S+ \(same episodes: qp \S+, lloyd \S+; lower", err, re.M)
    run = tmp_path / "run"
    assert [int(r["timesteps"]) for r in csv.DictReader(open(run / "eval.csv"))] == [0, batch, 2 * batch]
    first, second = run / "checkpoints" / f"rllib_{batch}", run / "checkpoints" / f"rllib_{2 * batch}"
    assert (run / "model.json").is_file() and second.is_dir() and (run / "learning_curves.png").is_file()
    assert any((run / "tb").iterdir())
    rows = list(csv.DictReader(open(run / "progress.csv")))
    assert [int(r["time/env_steps"]) for r in rows] == [steps * copies, 2 * steps * copies]
    assert [int(r["time/total_timesteps"]) for r in rows] == [batch, 2 * batch]
    for r in rows:  # only the team's robots (5..15 of the 15 slots) are agents
        assert 5 * int(r["time/env_steps"]) <= int(r["time/agent_steps"]) <= 15 * int(r["time/env_steps"])
    # log_std_init reached the policy: Adam moves it by at most about lr per step (a few steps here)
    log_std = load_rllib_policy(first).module.pi.log_std.detach().numpy()
    np.testing.assert_allclose(log_std, -0.5, atol=1e-3)

    # a run killed after the first checkpoint: resuming to that checkpoint's timesteps changes
    # nothing, so its final model holds exactly the restored weights
    for name in (second, second.with_suffix(".json"), run / "model", run / "model.json"):
        shutil.rmtree(name) if name.is_dir() else name.unlink()
    assert (
        _train("--resume", "auto", "--out-dir", str(tmp_path), "--run-name", "run", "--total-timesteps", str(batch))
        == 0
    )
    restored = load_rllib_policy(run).module.state_dict()
    saved = load_rllib_policy(first).module.state_dict()
    assert restored.keys() == saved.keys()
    for key in saved:
        assert torch.equal(restored[key], saved[key]), key
    # ... and so does the rest of what RLlib restores: Adam's moments and step counts, the
    # connector states (empty: no observation filter), the runner's sampled-steps counter
    for part in ("learner_group/learner/state.pkl", *(f"env_runner/{c}/state.pkl" for c in CONNECTORS)):
        _assert_same(_state(first, part), _state(run / "model", part), part)
    # ... and continuing it counts on from the checkpoint; the logs hold each iteration once
    (run / "model.json").unlink()
    shutil.rmtree(run / "model")
    assert (
        _train("--resume", "auto", "--out-dir", str(tmp_path), "--run-name", "run", "--total-timesteps", str(2 * batch))
        == 0
    )
    rows = list(csv.DictReader(open(run / "progress.csv")))
    assert [int(r["time/iterations"]) for r in rows] == [1, 2]
    assert [int(r["time/env_steps"]) for r in rows] == [steps * copies, 2 * steps * copies]
    assert [int(r["timesteps"]) for r in csv.DictReader(open(run / "eval.csv"))] == [0, batch, 2 * batch]
    assert json.loads((run / "model.json").read_text())["resumed_from"] == first.name

    # the policy is the module's Gaussian mean (the action space is the box [-1, 1]^2)
    policy = load_rllib_policy(run)
    x = np.random.default_rng(0).uniform(-1, 1, size=(7, policy.module.observation_space.shape[0])).astype(np.float32)
    with torch.no_grad():
        mean = policy.module.forward_inference({"obs": torch.as_tensor(x)})["action_dist_inputs"][:, :2].numpy()
    np.testing.assert_allclose(policy.actions(x), np.clip(mean, -1, 1), atol=1e-6)

    # evaluate: the run (labelled by its folder) and lloyd on the same seeded episodes
    out = tmp_path / "eval"
    status = main(
        ["evaluate", "--policies", str(run), "lloyd", "--episodes", "2", "--max-cycles", "5"]
        + ["--out-dir", str(out), "--progress-bar", "false"]
    )
    assert status == 0
    episodes = list(csv.DictReader(open(out / "episodes.csv")))
    assert {r["policy"] for r in episodes} == {"rllib:run", "lloyd"}
    by = {(r["policy"], r["episode"]): r for r in episodes}
    for e in ("0", "1"):
        assert by[("rllib:run", e)]["num_robots"] == by[("lloyd", e)]["num_robots"]
        assert float(by[("rllib:run", e)]["J_initial"]) == pytest.approx(
            float(by[("lloyd", e)]["J_initial"]), rel=1e-12
        )
        assert np.isfinite(float(by[("rllib:run", e)]["J_final"]))
    # the module's weights are its digest: a later evaluation reuses these episodes
    again = tmp_path / "eval_again"
    args = ["--episodes", "2", "--max-cycles", "5", "--progress-bar", "false", "--reuse", str(out)]
    assert main(["evaluate", "--policies", str(run), *args, "--out-dir", str(again)]) == 0
    assert "reusing 2 of the 2 episodes of 'rllib:run'" in capsys.readouterr().err
    reused = {r["episode"]: r["J_final"] for r in csv.DictReader(open(again / "episodes.csv"))}
    assert reused == {e: by[("rllib:run", e)]["J_final"] for e in ("0", "1")}


# --------------------------------------------------------------------------------------------
# faults: a runner killed mid-episode, Ctrl-C, what a resume restores
# --------------------------------------------------------------------------------------------
FAULT_STEPS, FAULT_COPIES = 8, 2  # an iteration: 16 env steps, 8 from each of two runners
FAULT_FLAGS = [
    *("--scenario", "paper1", "--bc-teacher", "none", "--max-cycles", "40", "--env-kwargs", '{"tau": 32.0}'),
    *("--normalize-obs", "false", "--normalize-reward", "false", "--n-epochs", "1", "--batch-size", "32"),
    *("--n-steps", str(FAULT_STEPS), "--n-envs", str(FAULT_COPIES), "--progress-bar", "false"),
]


def _killer(marker: Path, at_step: int):
    """RLlib's ``on_episode_step`` callback: runner 1 SIGKILLs itself at its ``at_step``-th env
    step, once (``marker`` tells its re-created self not to)."""

    def kill(*, env_runner, _steps=[0], **kwargs):  # noqa: B006 (the runner process's own count)
        if env_runner.worker_index != 1 or marker.exists():
            return
        _steps[0] += 1
        if _steps[0] == at_step:
            marker.write_text(str(os.getpid()))
            os.kill(os.getpid(), signal.SIGKILL)

    return kill


def test_a_runner_killed_mid_episode_is_restarted_and_only_returned_steps_are_counted(local_ray, tmp_path):
    """Runner 1 dies at its 12th env step: inside its second ``sample()`` call (fragments of 8)
    and in the middle of its first episode (40 steps). Ray re-creates it; its 4 steps of that
    call are lost, runner 2 samples the batch's rest, and progress.csv counts returned steps only,
    with the loss and its bound on the lost steps."""
    from ray.tune.registry import register_env
    from supply_env.training import rllib_backend as rb
    from supply_env.training.rllib_env import SupplyMultiAgentEnv
    from supply_env.training.train import parse_args

    batch = FAULT_STEPS * FAULT_COPIES
    cfg = parse_args(
        [*FAULT_FLAGS, "--num-env-runners", "2", "--total-timesteps", str(4 * batch * 15)]
        + ["--eval-freq", "0", "--checkpoint-freq", "0", "--tensorboard", "false"]
        + ["--out-dir", str(tmp_path), "--run-name", "kill"]
    )
    register_env(rb.ENV_NAME, SupplyMultiAgentEnv)
    marker = tmp_path / "killed"
    algo = rb.rllib_ppo_config(cfg, 15).callbacks(on_episode_step=_killer(marker, 12)).build_algo()
    run = tmp_path / "kill"
    run.mkdir()
    try:
        counts = rb.Loop(cfg, run, algo, None).run()
        for _ in range(30):  # Ray re-creates the runner in its own time; RLlib restores it at an iteration's start
            algo.train()
            if algo.env_runner_group.num_remote_worker_restarts():
                break
        back = algo.env_runner_group.healthy_env_runner_ids()
    finally:
        algo.stop()
    assert marker.exists(), "runner 1 was not killed"
    rows = list(csv.DictReader(open(run / "progress.csv")))
    env_steps = [int(r["time/env_steps"]) for r in rows]
    fragment = batch // 2
    # every iteration still trained on at least a whole batch, and on whole fragments only:
    # the killed call's 4 steps are in no count
    assert all(b - a >= batch for a, b in zip([0, *env_steps], env_steps, strict=False)), env_steps
    assert all(n % fragment == 0 for n in env_steps), env_steps
    assert int(rows[-1]["faults/env_runner_losses"]) == 1 == counts.losses
    assert int(rows[-1]["faults/env_steps_lost_at_most"]) == fragment
    assert sorted(back) == [1, 2], "the killed runner was not re-created"
