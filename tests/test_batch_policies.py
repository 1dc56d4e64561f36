"""The batched Lloyd policy gives every copy LloydPolicy's actions, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

import supply_env
from supply_env.batch_policies import BatchedLloydPolicy
from supply_env.env import SupplyCoverageParallelEnv
from supply_env.policies import LloydPolicy


@pytest.mark.parametrize("hidden", [False, True])
def test_batched_lloyd_equals_lloyd_policy_per_copy(hidden):
    num_envs, seed = 3, 21
    kwargs = dict(scenario="paper1", max_cycles=5, tau=32.0)
    venv = supply_env.vector_env(num_envs=num_envs, **kwargs)
    policy = BatchedLloydPolicy(venv, hidden_capacity=hidden, tau=32.0)
    # the variable roster: LloydPolicy's action dict covers exactly the present robots
    envs = [SupplyCoverageParallelEnv(roster="variable", **kwargs) for _ in range(num_envs)]
    loop_policies = [LloydPolicy(env, hidden_capacity=hidden, tau=32.0) for env in envs]
    venv.reset(seed=seed)
    for e, env in enumerate(envs):
        env.reset(seed=seed + e)
    moved = 0.0
    for t in range(12):  # two autoresets per copy
        actions = policy()
        for e, (env, lloyd) in enumerate(zip(envs, loop_policies)):
            want = lloyd()
            n = env.scenario.num_robots
            assert np.array_equal(actions[e, :n], np.stack([want[a] for a in env.agents])), (t, e)
            assert np.all(actions[e, n:] == 0.0)
            env.step(want)
            if not env.agents:
                env.reset()
        before = np.array(venv.positions)
        venv.step(actions)
        moved = max(moved, float(np.max(np.abs(np.array(venv.positions) - before))))
        for e, env in enumerate(envs):
            assert np.array_equal(venv.positions[e, : env.scenario.num_robots], env.positions)
    assert moved > 0.0  # the robots really moved


def test_bad_arguments():
    venv = supply_env.vector_env(scenario="paper2", num_envs=2)
    with pytest.raises(TypeError, match="venv must be"):
        BatchedLloydPolicy("env")
    with pytest.raises(ValueError, match="tau must be"):
        BatchedLloydPolicy(venv, tau=-1.0)
    with pytest.raises(TypeError, match="hidden_capacity must be a bool"):
        BatchedLloydPolicy(venv, hidden_capacity=1)
