"""`supply-env evaluate` on the batched env gives the per-episode harness's rows, exactly."""

from __future__ import annotations

import pytest
from supply_env.training.config import EvalConfig
from supply_env.training.envs import batched_unsupported
from supply_env.training.evaluate import SCRIPTED, evaluate_policy, make_policy, run_episode

POLICIES = [*SCRIPTED, "imitation", "default"]


def _per_episode_rows(spec, cfg):
    """The rows of the per-episode harness (one ParallelEnv, one episode after the other)."""
    policy, env = make_policy(spec, cfg)
    return [run_episode(env, policy, cfg.seed + e) for e in range(cfg.episodes)]


@pytest.mark.parametrize("spec", POLICIES)
def test_batched_rows_equal_the_per_episode_rows(spec):
    if spec in ("imitation", "default"):
        pytest.importorskip("stable_baselines3")
    # 4 episodes 3 at a time: a group of 3 copies, then one of 1
    cfg = EvalConfig(policies=[spec], scenario="paper1", episodes=4, max_cycles=4, num_envs=3, progress_bar=False)
    want = _per_episode_rows(spec, cfg)
    seen = []
    got = evaluate_policy(spec, cfg, on_episode=seen.append, label=spec)
    assert [r["episode"] for r in got] == [0, 1, 2, 3] and len(seen) == 4
    for row, ref in zip(got, want):
        assert {k: v for k, v in row.items() if k not in ("policy", "episode")} == ref  # exact floats
    assert len({r["num_robots"] for r in got}) > 1  # variable teams across the copies


def test_early_termination_ends_each_copy_at_its_own_step():
    """With terminate_below_cost copies end at different steps: each row stops at its own end."""
    probe = EvalConfig(policies=["qp"], scenario="paper2", episodes=3, max_cycles=8, progress_bar=False)
    costs = [r["J_final"] for r in _per_episode_rows("qp", probe)]
    threshold = sorted(costs)[1] * 1.0001  # some copies reach it within 8 steps, not all
    cfg = EvalConfig(
        policies=["qp"],
        scenario="paper2",
        episodes=3,
        max_cycles=8,
        env_kwargs={"terminate_below_cost": threshold},
        num_envs=3,
        progress_bar=False,
    )
    want = _per_episode_rows("qp", cfg)
    got = evaluate_policy("qp", cfg, label="qp")
    assert [{k: v for k, v in r.items() if k not in ("policy", "episode")} for r in got] == want
    assert min(r["steps"] for r in want) < 8


def test_resume_runs_only_the_missing_episodes_batched():
    cfg = EvalConfig(policies=["lloyd"], scenario="paper1", episodes=3, max_cycles=3, num_envs=4, progress_bar=False)
    full = evaluate_policy("lloyd", cfg, label="lloyd")
    seen = []
    part = evaluate_policy("lloyd", cfg, on_episode=seen.append, label="lloyd", done={1: full[1]})
    assert part == full and [r["episode"] for r in seen] == [0, 2]


def test_what_the_batched_env_cannot_run_goes_episode_by_episode():
    assert batched_unsupported("paper1", {}) is None
    assert batched_unsupported("paper1", {"roster": "variable"}) is not None
    assert batched_unsupported("mpe2_simple_spread", {}) is not None
    cfg = EvalConfig(
        policies=["qp"], scenario="paper1", episodes=2, max_cycles=3, env_kwargs={"roster": "variable"}, num_envs=2
    )
    got = evaluate_policy("qp", cfg, label="qp")
    assert [{k: v for k, v in r.items() if k not in ("policy", "episode")} for r in got] == _per_episode_rows("qp", cfg)


@pytest.mark.parametrize("name, scenario", [("scratch", "paper1"), ("scratch-paper2", "paper2")])
def test_training_evaluation_on_the_batched_env_gives_the_parallel_env_rows(name, scenario, monkeypatch):
    """`sb3_backend.evaluation_rows` (the periodic evaluation of `supply-env train`) runs its episodes
    as copies of one batched env; the rows equal one ParallelEnv episode after the other."""
    pytest.importorskip("stable_baselines3")
    from types import SimpleNamespace

    from supply_env.training import evaluate
    from supply_env.training.config import TrainConfig
    from supply_env.training.evaluate import ModelPolicy, model_path
    from supply_env.training.sb3_backend import evaluation_rows

    loaded = ModelPolicy(model_path(name))
    model = SimpleNamespace(predict=loaded.model.predict, get_vec_normalize_env=lambda: loaded.vecnorm)
    cfg = TrainConfig(
        scenario=scenario,
        obs_features="centroid",
        max_cycles=6,
        eval_episodes=3,
        eval_seed=20000,
        env_kwargs={"tau": 32.0},
    )
    first: dict = {}
    batched = evaluation_rows(model, cfg, first)
    assert "env" not in first  # no ParallelEnv: the batched env ran
    monkeypatch.setattr(evaluate, "batched_unsupported", lambda *a: "forced: one episode at a time")
    cache: dict = {}
    looped = evaluation_rows(model, cfg, cache)
    assert "env" in cache  # the fallback ran
    assert batched == looped  # exact floats
    assert [r["seed"] for r in batched] == [20000, 20001, 20002]
