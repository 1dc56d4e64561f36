"""Scripted policies: QPPolicy through the env reproduces simulate; baselines behave."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

import supply_env  # noqa: F401  (registers the ids)
from supply_env import simulate
from supply_env.control.controllers import LloydController, QPController, RandomController
from supply_env.envs.gym import SupplyCoverageEnv
from supply_env.envs.parallel import ENV_TAU, parallel_env
from supply_env.policies.scripted import LloydPolicy, QPPolicy, RandomPolicy, StationaryPolicy
from supply_env.problem import scenarios

TAU = ENV_TAU  # the env's default accuracy, for controller and simulator alike (speed)

# Actions are fractions a = u / v_max and the env applies v_max * a, so each step can put one
# rounding of a position (<= eps * 1 m) between the env and simulate; which steps do depends on
# the CPU's rounding. Two things grow it (measured with simulate alone, starts perturbed by
# 2e-16 m in 3 random directions, on each test's scenario and horizon):
# - the closed loop: on paper1 the spread stays below 3e-10 m over 120 steps (120 x 2.2e-16 m
#   x a growth of at most 1.3e6);
# - the adaptive quadrature's discrete choices (pieces, pruning): where one flips, a command
#   moves by that tau's quadrature error (docs/accuracy.md: ~1e-5 v_max at tau 24), a position
#   by dt x that = 1e-7 m; on paper2 seed 1 this spread grows to 4.8e-7 m in 40 steps.
# POSITION_ATOL allows that spread with a 2x margin. J moved by at most 2.4 (relative) per metre
# of that spread (1.1e-6 at 4.8e-7 m): 2.4e-6 at POSITION_ATOL, and COST_RTOL is 4x that. Rounding the actions to float32 instead
# moves the robots by more than 10 POSITION_ATOL within 90 steps (test below).
POSITION_ATOL = 1e-6
COST_RTOL = 1e-5


def _rollout(env, policy, steps):
    observations, infos = env.reset(seed=0)
    positions, costs = [env.positions.copy()], [infos[env.agents[0]]["team_cost"]]
    for _ in range(steps):
        observations, _, _, _, infos = env.step(policy(observations))
        positions.append(env.positions.copy())
        costs.append(next(iter(infos.values()))["team_cost"])
    return np.array(positions), np.array(costs)


@pytest.fixture(scope="module")
def paper1_reference():
    sc = scenarios.paper(1, seed=0)  # 14 robots
    return sc, simulate(sc, QPController(tau=TAU), 120, tau=TAU)


@pytest.mark.slow
def test_qp_policy_through_the_env_reproduces_simulate(paper1_reference):
    sc, reference = paper1_reference
    env = parallel_env(scenario=sc, tau=TAU, max_cycles=None)
    positions, costs = _rollout(env, QPPolicy(env, tau=TAU), reference.steps)
    np.testing.assert_allclose(positions, reference.positions, rtol=0, atol=POSITION_ATOL)
    np.testing.assert_allclose(costs, reference.total_cost, rtol=COST_RTOL)
    assert costs[-1] < costs[0] / 10  # and the trajectory is a real one: the QP covers


@pytest.mark.parametrize("roster", ["fixed", "variable"])
def test_qp_policy_on_a_drawn_team_reproduces_simulate_in_both_rosters(paper1_reference, roster):
    """paper1's reset(seed=0) draws the fixture's 14-robot scenario: a 15th robot is absent
    with the fixed roster. The policy acts for every live agent (absent ones: zeros, float64)."""
    sc, reference = paper1_reference
    env = parallel_env(scenario="paper1", tau=TAU, max_cycles=None, roster=roster)
    policy = QPPolicy(env, tau=TAU)
    env.reset(seed=0)
    assert env.present_agents == env.possible_agents[: sc.num_robots] and sc.num_robots < 15
    actions = policy(None)
    assert list(actions) == env.agents and all(a.dtype == np.float64 for a in actions.values())
    if roster == "fixed":
        np.testing.assert_array_equal(actions["robot_14"], 0.0)
    steps = 40
    positions, costs = _rollout(env, policy, steps)
    np.testing.assert_allclose(positions, reference.positions[: steps + 1], rtol=0, atol=POSITION_ATOL)
    np.testing.assert_allclose(costs, reference.total_cost[: steps + 1], rtol=COST_RTOL)


@pytest.mark.parametrize(
    "make_policy", [StationaryPolicy, lambda env: RandomPolicy(env, seed=3), lambda env: LloydPolicy(env, tau=TAU)]
)
def test_scripted_policies_act_identically_in_both_rosters(make_policy):
    runs = {}
    for roster in ("fixed", "variable"):
        env = parallel_env(scenario="paper1", tau=TAU, roster=roster)
        runs[roster] = _rollout(env, make_policy(env), 6)
    np.testing.assert_array_equal(runs["fixed"][0], runs["variable"][0])
    np.testing.assert_array_equal(runs["fixed"][1], runs["variable"][1])


@pytest.mark.slow
def test_qp_policy_reproduces_simulate_with_variable_demands():
    sc = scenarios.paper(2, seed=1)
    reference = simulate(sc, QPController(tau=TAU), 40, tau=TAU)
    env = parallel_env(scenario=sc, tau=TAU)
    positions, costs = _rollout(env, QPPolicy(env, tau=TAU), 40)
    np.testing.assert_allclose(positions, reference.positions, rtol=0, atol=POSITION_ATOL)
    np.testing.assert_allclose(costs, reference.total_cost, rtol=COST_RTOL)


@pytest.mark.slow
def test_the_reproduction_tolerance_catches_float32_actions(paper1_reference):
    """Rounding the QP's actions to float32 (what RL libraries emit) moves the trajectory off
    simulate's by far more than POSITION_ATOL within 90 steps: the test above can fail, and the
    env's float64 action space is what lets scripted policies pass it."""
    sc, reference = paper1_reference
    env = parallel_env(scenario=sc, tau=TAU)
    policy = QPPolicy(env, tau=TAU)
    env.reset()
    for _ in range(90):
        env.step({a: u.astype(np.float32) for a, u in policy(None).items()})
    deviation = np.max(np.abs(env.positions - reference.positions[90]))
    assert deviation > 10 * POSITION_ATOL, deviation


def test_hidden_capacity_qp_and_lloyd_reproduce_simulate():
    sc = scenarios.paper(2, seed=4)
    for policy_cls, controller in (
        (QPPolicy, QPController(True, tau=TAU)),
        (LloydPolicy, LloydController(True, tau=TAU)),
    ):
        reference = simulate(sc, controller, 12, tau=TAU)
        env = parallel_env(scenario=sc, tau=TAU)
        positions, costs = _rollout(env, policy_cls(env, hidden_capacity=True, tau=TAU), 12)
        np.testing.assert_allclose(positions, reference.positions, rtol=0, atol=POSITION_ATOL)
        # the reward uses the true capacities, whatever the controller saw
        np.testing.assert_allclose(costs, reference.total_cost, rtol=COST_RTOL)


def test_random_policy_is_seeded_and_matches_the_random_controller():
    sc = scenarios.paper(1, seed=2)
    reference = simulate(sc, RandomController(9), 25)
    env = parallel_env(scenario=sc)
    policy = RandomPolicy(env, seed=9)
    positions, _ = _rollout(env, policy, 25)
    # no feedback through positions (except at walls), so differences stay at rounding level
    np.testing.assert_allclose(positions, reference.positions, rtol=0, atol=1e-13)
    env.reset()
    policy.reset()
    first = policy(None)
    policy.reset()
    again = policy(None)
    assert all(np.array_equal(first[a], again[a]) for a in first)
    assert all(np.hypot(*a) <= 1.0 + 1e-12 for a in first.values())


def test_stationary_policy_keeps_everything_fixed():
    env = parallel_env(scenario="paper2")
    positions, costs = _rollout(env, StationaryPolicy(env), 5)
    assert np.all(positions == positions[0]) and np.all(costs == costs[0])


def test_lloyd_reduces_the_cost():
    env = parallel_env(scenario="paper1")
    _, costs = _rollout(env, LloydPolicy(env, tau=TAU), 30)
    assert costs[-1] < 0.5 * costs[0]


def test_policies_on_the_gymnasium_view_return_the_joint_action():
    env = gymnasium.make("supply_env/SupplyCoverage-v0")
    _, info = env.reset(seed=1)
    policy = QPPolicy(env, tau=TAU)  # reaches the env through the wrappers
    action = policy(None)
    n = info["num_robots"]
    assert action.shape == env.action_space.shape == (30,)
    np.testing.assert_array_equal(action[2 * n :], 0.0)
    # the same actions as the policy gives on the parallel env in the same state
    base = env.unwrapped
    assert isinstance(base, SupplyCoverageEnv)
    per_agent = QPPolicy(base.parallel_env, tau=TAU)(None)
    np.testing.assert_array_equal(
        action[: 2 * n], np.concatenate([per_agent[a] for a in base.parallel_env.present_agents])
    )
    env.step(action)


def test_policies_reject_other_environments():
    with pytest.raises(TypeError, match="SupplyCoverage"):
        QPPolicy(gymnasium.make("CartPole-v1"))
