"""The batched scripted policies: copy e's actions do not depend on E or on the other copies."""

from __future__ import annotations

import numpy as np
import pytest

import supply_env
from supply_env.control.controllers import QPController
from supply_env.policies.scripted import (
    BatchedLloydPolicy,
    BatchedQPPolicy,
    BatchedRandomPolicy,
    BatchedStationaryPolicy,
)

# (batched class, keyword arguments)
CASES = {
    "qp": (BatchedQPPolicy, dict(hidden_capacity=False, tau=32.0)),
    "qp-hidden": (BatchedQPPolicy, dict(hidden_capacity=True, tau=32.0)),
    "qp-full-time": (BatchedQPPolicy, dict(hidden_capacity=False, tau=32.0, time_mode="full")),
    "lloyd": (BatchedLloydPolicy, dict(hidden_capacity=False, tau=32.0)),
    "lloyd-hidden": (BatchedLloydPolicy, dict(hidden_capacity=True, tau=32.0)),
    "stationary": (BatchedStationaryPolicy, {}),
}
ENV_KWARGS = dict(max_cycles=5, tau=32.0)


def _rollout(make_policy, num_envs: int, seeds: list[int], steps: int, scenario: str):
    """Actions (steps, E, N, 2), positions (steps + 1, E, N, 2) and the env of a policy-driven
    vector env; ``env.moved`` (E,) is the largest step of a copy not reset in that step."""
    venv = supply_env.vector_env(num_envs=num_envs, scenario=scenario, **ENV_KWARGS)
    policy = make_policy(venv)
    venv.reset(seed=seeds)
    actions, positions = [], [np.array(venv.positions)]
    venv.moved = np.zeros(num_envs)  # type: ignore[attr-defined]
    for _ in range(steps):
        actions.append(policy())
        venv.step(actions[-1])
        positions.append(np.array(venv.positions))
        kept = venv.num_steps > 0  # copies not reset in this step (a reset jumps the robots)
        step = np.abs(positions[-1] - positions[-2]).max(axis=(1, 2))
        venv.moved = np.maximum(venv.moved, np.where(kept, step, 0.0))  # type: ignore[attr-defined]
    return np.array(actions), np.array(positions), venv


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("scenario", ["paper1", "paper2"])
def test_each_copy_acts_as_if_alone(case, scenario):
    """Three copies stepped together (variable teams, two autoresets each) act and move as
    each copy in a vector env of its own, bit for bit; actions stay on the unit disk, absent
    slots are 0, and the robots move unless the policy is the stationary one."""
    cls, kwargs = CASES[case]
    seeds, steps = [21, 22, 23], 12
    actions, positions, venv = _rollout(lambda v: cls(v, **kwargs), 3, seeds, steps, scenario)
    for e, seed in enumerate(seeds):
        alone, moved, _ = _rollout(lambda v: cls(v, **kwargs), 1, [seed], steps, scenario)
        assert np.array_equal(actions[:, e], alone[:, 0]), e
        assert np.array_equal(positions[:, e], moved[:, 0]), e
    assert np.all(np.hypot(actions[..., 0], actions[..., 1]) <= 1.0 + 1e-12)
    assert np.all(actions[-1][~venv.present] == 0.0)
    assert np.all(venv.moved > 0.0) == (case != "stationary") and np.all(venv.moved >= 0.0)


def test_qp_policy_actions_are_the_controller_velocities_over_v_max():
    """Copy e's action is ``QPController.compute`` of that copy's scenario and state / v_max."""
    venv = supply_env.vector_env(num_envs=2, scenario="paper1", **ENV_KWARGS)
    policy = BatchedQPPolicy(venv, tau=32.0)
    venv.reset(seed=3)
    venv.step(policy())
    actions = policy()
    for e, sc in enumerate(venv.scenarios):
        n = sc.num_robots
        want = QPController(tau=32.0).velocities(sc, venv.positions[e, :n], venv.velocities[e, :n]) / sc.v_max
        assert np.array_equal(actions[e, :n], want)


def test_batched_random_policy_follows_each_copys_seed():
    seeds = [100, 101]
    actions, _, venv = _rollout(lambda v: BatchedRandomPolicy(v, seeds=seeds), 2, [5, 6], 6, "paper1")
    for e, seed in enumerate(seeds):
        alone, _, _ = _rollout(lambda v: BatchedRandomPolicy(v, seeds=[seed]), 1, [5 + e], 6, "paper1")
        assert np.array_equal(actions[:, e], alone[:, 0])
    policy = BatchedRandomPolicy(venv, seeds=[1, 2])
    first = policy()
    assert not np.array_equal(first, policy())  # every call draws anew
    policy.reset()  # rewinds to the construction seeds
    assert np.array_equal(policy(), first)
    policy.reset([7, 8])
    assert np.array_equal(policy(), BatchedRandomPolicy(venv, seeds=[7, 8])())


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
