"""The BenchMARL task family (supply_env.benchmarl): its specs as BenchMARL reads them, and a
tiny MAPPO experiment end to end (collection, training, evaluation, checkpoint), whose
checkpoint then acts as a policy in the project's evaluation harness."""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import os

import numpy as np
import pytest

# BenchMARL has its own venv (.ci/run, docs/benchmarl.md): skipped elsewhere, required there
if importlib.util.find_spec("benchmarl") is None:
    if os.environ.get("SUPPLY_ENV_REQUIRE_BENCHMARL") == "1":
        raise RuntimeError("SUPPLY_ENV_REQUIRE_BENCHMARL=1 but benchmarl is not installed (the benchmarl extra)")
    pytest.skip(
        'needs the benchmarl extra (pip install -c constraints/benchmarl.txt -e ".[benchmarl]")',
        allow_module_level=True,
    )
import torch  # noqa: E402
from benchmarl.algorithms import MappoConfig  # noqa: E402
from benchmarl.experiment import Callback, Experiment, ExperimentConfig  # noqa: E402
from benchmarl.models import MlpConfig  # noqa: E402
from supply_env.training.envs import make_vector_env  # noqa: E402
from supply_env.training.evaluate import resolve_policy, run_batched_episodes, run_episodes  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

import supply_env  # noqa: E402
from supply_env import cli  # noqa: E402
from supply_env.benchmarl import BenchMARLPolicy, SupplyEnvTask  # noqa: E402
from supply_env.envs.torchrl import SupplyCoverageTorchRLEnv  # noqa: E402
from supply_env.utils.flags import ConfigError  # noqa: E402

TINY = {"scenario": "paper1", "max_steps": 6, "tau": 32.0}


@pytest.mark.parametrize("task", list(SupplyEnvTask))
def test_yaml_tasks_build_batched_envs_with_checked_specs(task):
    spec = task.get_from_yaml()
    assert spec.config["max_steps"] == 500
    config = {**spec.config, "max_steps": 4, "tau": 32.0}
    task_class = task.get_task(config)
    env = task_class.get_env_fun(num_envs=3, continuous_actions=True, seed=0, device="cpu")()
    assert isinstance(env, SupplyCoverageTorchRLEnv) and env.batch_size == (3,)  # vectorised: no SerialEnv
    check_env_specs(env, seed=0)
    n = env.num_agents
    assert task_class.group_map(env) == {"robot": [f"robot_{i}" for i in range(n)]}
    obs = task_class.observation_spec(env)
    assert list(obs.keys(True, True)) == [("robot", "observation")]  # the model's only input
    assert obs["robot", "observation"].shape == (n, env.venv.observation_layout.size)
    info = task_class.info_spec(env)
    assert sorted(info.keys(True, True)) == [("robot", "cost"), ("robot", "mask")]
    assert info["robot", "mask"].shape == (n,)
    action = task_class.action_spec(env)["robot", "action"]
    assert action.shape == (n, 2) and float(action.space.low.min()) == -1.0 and float(action.space.high.max()) == 1.0
    assert task_class.state_spec(env) is None and task_class.action_mask_spec(env) is None
    assert task_class.max_steps(env) == 4
    assert (task.name == "DELIVERY") == (env.venv.delivery is not None)


def test_paper1_roster_is_fixed_with_the_presence_mask():
    task = SupplyEnvTask.PAPER1.get_task(TINY)
    env = task.get_env_fun(num_envs=4, continuous_actions=True, seed=3, device="cpu")()
    td = env.reset()
    mask = td["robot", "mask"]
    assert env.num_agents == 15 and mask.shape == (4, 15)
    twin = supply_env.vector_env("paper1", 4, max_cycles=6, tau=32.0, reward_transform="log1p")
    _, info = twin.reset(seed=3)
    np.testing.assert_array_equal(mask.numpy(), info["present"])  # copy e drawn with seed + e
    np.testing.assert_array_equal(td["robot", "observation"][..., -1].numpy(), info["present"].astype(np.float32))
    assert 5 <= int(mask.sum(-1).min()) and int(mask.sum(-1).max()) <= 15  # N = 5...15 of Table I


def test_bad_configs_are_one_line_errors():
    with pytest.raises(ConfigError, match="unknown key 'max_cycles'"):
        SupplyEnvTask.PAPER1.get_task({"max_cycles": 3}).get_env_fun(2, True, 0, "cpu")
    with pytest.raises(ConfigError, match="continuous, not discrete"):
        SupplyEnvTask.PAPER1.get_task(TINY).get_env_fun(2, False, 0, "cpu")
    assert not SupplyEnvTask.PAPER1.get_task(TINY).supports_discrete_actions()


class Record(Callback):
    """What the experiment collected and the losses it computed."""

    def __init__(self):
        super().__init__()
        self.batches, self.losses = [], []

    def on_batch_collected(self, batch):
        self.batches.append(batch.clone())

    def on_train_end(self, training_td, group):
        self.losses.append(training_td.clone())


def tiny_experiment(tmp_path, seed=0):
    config = ExperimentConfig.get_from_yaml()
    config.max_n_frames = 48
    config.on_policy_collected_frames_per_batch = 24  # 2 iterations of 4 copies x 6 steps
    config.on_policy_n_envs_per_worker = 4
    config.on_policy_n_minibatch_iters = 2
    config.on_policy_minibatch_size = 12
    config.evaluation_interval = 24
    config.evaluation_episodes = 2
    config.loggers = ["csv"]
    config.render = False
    config.checkpoint_at_end = True
    config.save_folder = str(tmp_path)
    record = Record()
    experiment = Experiment(
        task=SupplyEnvTask.PAPER1.get_task(TINY),
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=seed,
        config=config,
        callbacks=[record],
    )
    return experiment, record


def test_tiny_mappo_experiment_end_to_end_and_its_checkpoint_as_a_policy(tmp_path):
    torch.set_num_threads(1)
    experiment, record = tiny_experiment(tmp_path)
    experiment.run()
    assert experiment.total_frames == 48 and len(record.batches) == 2
    batch = record.batches[0]
    n = 15
    assert batch.batch_size == (4, 6)  # the copies x their steps: one vectorised env
    assert batch["next", "robot", "reward"].shape == (4, 6, n, 1)
    assert batch["next", "done"].shape == (4, 6, 1)
    assert batch["next", "done"][:, -1].all() and not batch["next", "done"][:, :-1].any()  # max_steps = 6
    assert batch["next", "robot", "mask"].shape == (4, 6, n)
    absent = ~batch["next", "robot", "mask"]
    assert (batch["next", "robot", "reward"][..., 0][absent] == 0).all()  # absent slots earn nothing
    present = batch["next", "robot", "reward"][..., 0][~absent]
    assert (present < 0).all() and torch.isfinite(present).all()  # -log(1 + B_i), B_i > 0
    for losses in record.losses:
        for key in ("loss_objective", "loss_critic"):
            assert torch.isfinite(losses[key]).all(), key

    folder = experiment.folder_name
    (report,) = [p for p in folder.glob("*.json")]
    data = json.loads(report.read_text())
    run = data["supply_env"]["paper1"]["mappo"]["seed_0"]
    steps = [k for k in run if k.startswith("step_")]
    assert steps and all(len(run[k]["return"]) == 2 and all(map(math.isfinite, run[k]["return"])) for k in steps)

    (checkpoint,) = (folder / "checkpoints").glob("checkpoint_*.pt")
    policy = BenchMARLPolicy(checkpoint)
    assert policy.meta["scenario"] == "paper1" and policy.meta["algorithm"] == "mappo"
    env = experiment.test_env
    td = env.reset()
    with torch.no_grad():
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        with set_exploration_type(ExplorationType.DETERMINISTIC):
            expected = experiment.policy(td.clone())["robot", "action"].numpy()
    got = policy.per_copy(td["robot", "observation"].numpy())
    np.testing.assert_allclose(got, expected, rtol=0, atol=0)  # the reloaded weights act as the trained ones
    assert got.shape == (2, n, 2) and np.abs(got).max() <= 1.0
    experiment.close()

    entry = resolve_policy(policy)
    rows = run_episodes(entry, "paper1", 5, {"tau": 32.0}, [10000, 10001], num_envs=1)
    assert [r["seed"] for r in rows] == [10000, 10001] and all(r["steps"] == 5 for r in rows)
    assert all(math.isfinite(r["J_final"]) and r["J_final"] > 0 for r in rows)
    assert all(5 <= r["num_robots"] <= 15 for r in rows)
    # the harness's batched path (benchmarks/benchmarl_results.py's held-out table) gives the same rows
    batched = run_batched_episodes(
        lambda count: make_vector_env("paper1", count, 5, {"tau": 32.0}, "none"),
        lambda venv: policy.per_copy,
        [10000, 10001],
        num_envs=2,
    )
    assert batched == rows
    # supply-env evaluate takes the checkpoint as benchmarl:<path> (the one policy registry)
    out = tmp_path / "eval"
    argv = ["evaluate", "--policies", f"benchmarl:{checkpoint}", "--episodes", "2", "--seed", "10000"]
    assert cli.main([*argv, "--max-cycles", "5", "--env-kwargs", '{"tau": 32.0}', "--out-dir", str(out)]) == 0
    with open(out / "episodes.csv", newline="") as handle:
        written = list(csv.DictReader(handle))
    assert {r["policy"] for r in written} == {f"benchmarl:{folder.name}/{checkpoint.stem}"}
    assert [float(r["J_final"]) for r in written] == [r["J_final"] for r in rows]
    missing = tmp_path / "nothing.pt"
    assert cli.main(["evaluate", "--policies", f"benchmarl:{missing}", "--out-dir", str(out)]) == 2


def test_a_missing_checkpoint_is_a_one_line_error(tmp_path):
    with pytest.raises(ConfigError, match="is not a file"):
        BenchMARLPolicy(tmp_path / "checkpoint_1.pt")
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "checkpoint_1.pt").write_bytes(b"")
    with pytest.raises(ConfigError, match="no config.pkl"):
        BenchMARLPolicy(tmp_path / "checkpoints" / "checkpoint_1.pt")
