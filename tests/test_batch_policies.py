"""The batched scripted policies give every copy the per-env policy's actions, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

import supply_env
from supply_env.batch_policies import (
    BatchedLloydPolicy,
    BatchedQPPolicy,
    BatchedRandomPolicy,
    BatchedStationaryPolicy,
)
from supply_env.env import SupplyCoverageParallelEnv
from supply_env.policies import LloydPolicy, QPPolicy, RandomPolicy, StationaryPolicy

# (batched class, per-env class, keyword arguments of both)
CASES = {
    "qp": (BatchedQPPolicy, QPPolicy, dict(hidden_capacity=False, tau=32.0)),
    "qp-hidden": (BatchedQPPolicy, QPPolicy, dict(hidden_capacity=True, tau=32.0)),
    "qp-full-time": (BatchedQPPolicy, QPPolicy, dict(hidden_capacity=False, tau=32.0, time_mode="full")),
    "lloyd": (BatchedLloydPolicy, LloydPolicy, dict(hidden_capacity=False, tau=32.0)),
    "lloyd-hidden": (BatchedLloydPolicy, LloydPolicy, dict(hidden_capacity=True, tau=32.0)),
    "stationary": (BatchedStationaryPolicy, StationaryPolicy, {}),
}


def _compare(batched, per_env, venv, envs, steps):
    """Step the vector env with ``batched`` and the ParallelEnvs with ``per_env``; return the
    largest displacement seen (the robots must really move for the test to mean anything)."""
    moved = 0.0
    for t in range(steps):
        actions = batched()
        for e, (env, policy) in enumerate(zip(envs, per_env)):
            want = policy()
            n = env.scenario.num_robots
            assert np.array_equal(actions[e, :n], np.stack([want[a] for a in env.agents])), (t, e)
            assert np.all(actions[e, n:] == 0.0)
            env.step(want)
            if not env.agents:
                env.reset()
                if hasattr(policy, "reset"):
                    policy.reset()
        before = np.array(venv.positions)
        venv.step(actions)
        kept = venv.num_steps > 0  # copies not reset in this step (a reset jumps the robots)
        moved = max(moved, float(np.max(np.abs(np.array(venv.positions) - before)[kept], initial=0.0)))
        for e, env in enumerate(envs):
            assert np.array_equal(venv.positions[e, : env.scenario.num_robots], env.positions)
    return moved


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("scenario", ["paper1", "paper2"])
def test_batched_policy_equals_the_per_env_policy_per_copy(case, scenario):
    batched_cls, per_env_cls, kwargs = CASES[case]
    num_envs, seed = 3, 21
    env_kwargs = dict(scenario=scenario, max_cycles=5, tau=32.0)
    venv = supply_env.vector_env(num_envs=num_envs, **env_kwargs)
    batched = batched_cls(venv, **kwargs)
    # the variable roster: the per-env policy's action dict covers exactly the present robots
    envs = [SupplyCoverageParallelEnv(roster="variable", **env_kwargs) for _ in range(num_envs)]
    per_env = [per_env_cls(env, **kwargs) for env in envs]
    venv.reset(seed=seed)
    for e, env in enumerate(envs):
        env.reset(seed=seed + e)
    moved = _compare(batched, per_env, venv, envs, steps=12)  # two autoresets per copy
    assert (moved > 0.0) == (case != "stationary")


def test_batched_random_policy_follows_each_copys_seed():
    num_envs, seed = 2, 5
    env_kwargs = dict(scenario="paper1", max_cycles=20, tau=32.0)
    venv = supply_env.vector_env(num_envs=num_envs, **env_kwargs)
    batched = BatchedRandomPolicy(venv, seeds=[100, 101])
    envs = [SupplyCoverageParallelEnv(roster="variable", **env_kwargs) for _ in range(num_envs)]
    per_env = [RandomPolicy(env, seed=100 + e) for e, env in enumerate(envs)]
    venv.reset(seed=seed)
    for e, env in enumerate(envs):
        env.reset(seed=seed + e)
    assert _compare(batched, per_env, venv, envs, steps=6) > 0.0
    batched.reset([7, 8])
    again = BatchedRandomPolicy(venv, seeds=[7, 8])
    assert np.array_equal(batched(), again())


def test_bad_arguments():
    venv = supply_env.vector_env(scenario="paper2", num_envs=2)
    with pytest.raises(TypeError, match="venv must be"):
        BatchedLloydPolicy("env")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="tau must be"):
        BatchedLloydPolicy(venv, tau=-1.0)
    with pytest.raises(TypeError, match="hidden_capacity must be a bool"):
        BatchedQPPolicy(venv, hidden_capacity=1)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="time_mode must be"):
        BatchedQPPolicy(venv, time_mode="sometimes")
    with pytest.raises(ValueError, match="seeds must hold num_envs = 2"):
        BatchedRandomPolicy(venv, seeds=[1])
