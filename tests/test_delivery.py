"""Delivery dynamics (supply_env.control.delivery): conservation, bounds, eq. (5) re-evaluated, hooks."""

from __future__ import annotations

import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pettingzoo
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pettingzoo.test import parallel_api_test

import supply_env
from supply_env import Scenario, simulate
from supply_env.control.controllers import LloydController, QPController, RandomController
from supply_env.control.delivery import Delivery, all_met, as_delivery, deliver, transfer, with_quantities
from supply_env.maths.coverage import evaluate
from supply_env.policies.scripted import LloydPolicy, QPPolicy, RandomPolicy
from supply_env.problem import scenarios
from supply_env.registration import DELIVERY_IDS

# Sums of n float64 terms of size <= x are exact to within n * eps * x; 1e-12 relative is
# far above that for the tens of terms here and far below any real leak.
REL = 1e-12


def _two_demands(**changes) -> Scenario:
    """Two demands, three robots: robot 0 next to demand 0, robot 1 next to demand 1, robot 2 far."""
    fields = dict(
        region=scenarios.SQUARE,
        demand_locations=[[-0.5, -0.5], [0.5, 0.5]],
        demands=[[3.0, 0.0], [1.0, 2.0]],
        supplies=[[5.0, 1.0], [0.5, 4.0], [2.0, 2.0]],
        positions=[[-0.45, -0.5], [0.5, 0.4], [0.9, -0.9]],
    )
    return Scenario(**{**fields, **changes})


# --- the rule, on hand-computed cases ---------------------------------------------------------
def test_a_robot_in_reach_hands_over_at_the_bounded_rate():
    sc = _two_demands()
    step = deliver(sc, sc.positions, Delivery(radius=0.2, rate=2.0), dt=0.1)  # 0.2 per resource
    # robot 0 -> demand 0, resource 0 only (demand 0 asks for no resource 1)
    # robot 1 -> demand 1, both resources; robot 2 is out of reach
    np.testing.assert_allclose(step.given, [[0.2, 0.0], [0.2, 0.2], [0.0, 0.0]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(step.delivered, [[0.2, 0.0], [0.2, 0.2]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(step.supplies, [[4.8, 1.0], [0.3, 3.8], [2.0, 2.0]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(step.demands, [[2.8, 0.0], [0.8, 1.8]], rtol=0, atol=1e-15)


def test_a_robot_never_gives_more_than_it_carries_and_a_demand_never_goes_below_zero():
    sc = _two_demands(supplies=[[0.05, 1.0], [0.5, 4.0], [2.0, 2.0]], demands=[[3.0, 0.0], [0.1, 2.0]])
    step = deliver(sc, sc.positions, Delivery(radius=0.2, rate=10.0), dt=0.1)  # up to 1 unit each
    assert step.given[0, 0] == 0.05 and step.supplies[0, 0] == 0.0  # all it had
    assert step.demands[1, 0] == 0.0 and step.given[1, 0] == pytest.approx(0.1, rel=REL)  # all it asked
    assert step.supplies[1, 0] == pytest.approx(0.4, rel=REL)


def test_offers_beyond_the_demand_are_scaled_alike():
    # two robots at the same distance from one demand asking 1.0; they offer 0.9 and 0.3
    sc = Scenario(
        region=scenarios.SQUARE,
        demand_locations=[[0.0, 0.0]],
        demands=[[1.0]],
        supplies=[[0.9], [0.3]],
        positions=[[0.1, 0.0], [-0.1, 0.0]],
    )
    step = deliver(sc, sc.positions, Delivery(radius=0.2, rate=1.0), dt=1.0)
    np.testing.assert_allclose(step.given[:, 0], [0.75, 0.25], rtol=REL)  # 1.0 split 3 : 1
    assert step.demands[0, 0] == 0.0 and step.delivered[0, 0] == 1.0


def test_a_robot_serves_the_nearest_demand_in_reach_per_resource():
    sc = Scenario(
        region=scenarios.SQUARE,
        demand_locations=[[0.0, 0.0], [0.3, 0.0]],
        demands=[[1.0, 1.0], [1.0, 0.0]],
        supplies=[[1.0, 1.0]],
        positions=[[0.2, 0.0]],
    )
    step = deliver(sc, sc.positions, Delivery(radius=0.25, rate=0.5), dt=1.0)
    # resource 0: demand 1 is nearer (0.1 < 0.2); resource 1: only demand 0 asks for it
    np.testing.assert_allclose(step.delivered, [[0.0, 0.5], [0.5, 0.0]], rtol=0, atol=1e-15)


def test_membership_is_re_evaluated_on_the_remaining_quantities():
    sc = _two_demands()
    emptied = with_quantities(sc, transfer(sc.supplies, sc.demands, sc.positions, sc.demand_locations, 0.2, 100.0))
    # robot 0 gave all of resource 0 to demand 0 (3.0 asked, 5.0 carried: it keeps 2.0) ...
    np.testing.assert_allclose(emptied.demands[0], [0.0, 0.0], atol=0)
    # ... so demand 0's partition is empty. Robot 1 gave its 0.5 of resource 0 and met demand
    # 1's resource 1 (2.0 of its 4.0): demand 1 now asks only for resource 0, which robot 1 no
    # longer carries, so it leaves that partition although it still carries 2.0 of resource 1
    assert not emptied.membership[0].any()
    np.testing.assert_allclose(emptied.demands[1], [0.5, 0.0], atol=0)
    np.testing.assert_allclose(emptied.supplies[1], [0.0, 2.0], atol=0)
    assert emptied.membership[1].tolist() == [True, False, True]
    cov = evaluate(emptied, emptied.positions)
    assert cov.cost[0].sum() == 0.0 and not cov.member[0].any()


def test_met_demands_and_empty_robots_are_handled_downstream():
    sc = _two_demands(demands=[[0.0, 0.0], [0.0, 0.0]], supplies=[[0.0, 0.0], [0.0, 1.0], [2.0, 0.0]])
    assert all_met(sc) and not sc.membership.any()
    cov = evaluate(sc, sc.positions, derivatives=True)
    assert cov.total_cost == 0.0 and np.all(np.isfinite(cov.dcost_dp))
    for controller in (QPController(), QPController(hidden_capacity=True), LloydController(), RandomController(0)):
        np.testing.assert_array_equal(controller.velocities(sc, sc.positions), 0.0)
    # one demand left, and a robot that carries nothing stays out of every partition
    one = _two_demands(demands=[[0.0, 0.0], [1.0, 0.0]], supplies=[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    assert one.membership.tolist() == [[False, False, False], [False, True, True]]
    u = QPController().velocities(one, one.positions)
    assert np.all(u[0] == 0.0) and np.all(np.isfinite(u))


# --- properties -------------------------------------------------------------------------------
@st.composite
def _states(draw):
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    n, m, k = draw(st.integers(1, 8)), draw(st.integers(1, 4)), draw(st.integers(1, 3))
    # exact zeros are common on purpose (met demands, emptied robots)
    supplies = rng.uniform(0.0, 5.0, (n, k)) * (rng.random((n, k)) < 0.7)
    demands = rng.uniform(0.0, 5.0, (m, k)) * (rng.random((m, k)) < 0.7)
    positions = rng.uniform(-1.0, 1.0, (n, 2))
    locations = rng.uniform(-1.0, 1.0, (m, 2))
    # some robots exactly on a demand, some exactly at the radius
    radius = draw(st.sampled_from([0.05, 0.3, 1.0, 3.0]))
    if n > 1:
        positions[0] = locations[0]
        positions[1] = np.clip(locations[-1] + [radius, 0.0], -1.0, 1.0)
    amount = draw(st.sampled_from([1e-3, 0.1, 1.0, 100.0]))
    return supplies, demands, positions, locations, radius, amount


@settings(
    max_examples=200, deadline=None, derandomize=True, database=None, suppress_health_check=[HealthCheck.too_slow]
)
@given(_states())
def test_conservation_and_bounds_hold_for_any_state(state):
    supplies, demands, positions, locations, radius, amount = state
    step = transfer(supplies, demands, positions, locations, radius, amount)
    scale = max(supplies.sum(), demands.sum(), 1.0)
    # nothing negative, nothing created
    assert np.all(step.supplies >= 0.0) and np.all(step.demands >= 0.0)
    assert np.all(step.given >= 0.0) and np.all(step.delivered >= 0.0)
    # a robot never gives more than it carried, nor more than the rate allows per resource
    residue = 1e-9 * amount  # what step 4 may zero per robot or demand and resource
    assert np.all(step.given <= supplies) and np.all(step.given <= amount + residue)
    # what the robots lose is what they gave; what the demands lose is what they received
    np.testing.assert_array_equal(supplies - step.supplies, step.given)
    np.testing.assert_array_equal(demands - step.demands, step.delivered)
    # total delivered == drop in demand == total given, per resource
    bound = REL * scale + residue * (len(supplies) + len(demands))
    np.testing.assert_allclose(step.delivered.sum(axis=0), step.given.sum(axis=0), rtol=0, atol=bound)
    # no residue is left: a quantity is either 0 or above the residue
    assert not np.any((step.supplies > 0) & (step.supplies < residue))
    assert not np.any((step.demands > 0) & (step.demands < residue))
    # only robots within reach give, only demands that asked receive
    distance = np.hypot(*(positions[None] - locations[:, None]).transpose(2, 0, 1))
    out_of_reach = ~(distance <= radius).any(axis=0)
    assert np.all(step.given[out_of_reach] == 0.0)
    assert np.all(step.delivered[demands == 0.0] == 0.0)


@settings(max_examples=25, deadline=None, derandomize=True, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10_000), st.sampled_from([0.3, 2.0]), st.sampled_from([0.5, 5.0]))
def test_conservation_over_a_simulated_episode(seed, radius, rate):
    sc = scenarios.paper(1 + seed % 2, seed)
    traj = simulate(
        sc, RandomController(seed), 40, tau=32.0, delivery=Delivery(radius=radius, rate=rate), cost_every=40
    )
    given = traj.supplies[0] - traj.supplies[-1]  # (N, K) carried away
    received = traj.demands[0] - traj.demands[-1]  # (M, K) used up
    assert np.all(traj.supplies >= 0.0) and np.all(traj.demands >= 0.0)
    assert np.all(np.diff(traj.supplies, axis=0) <= 0.0) and np.all(np.diff(traj.demands, axis=0) <= 0.0)
    # rounding plus at most one residue (1e-9 rate dt) per robot / demand and resource
    bound = REL * sc.demands.sum() + 1e-9 * rate * sc.dt * (sc.num_robots + sc.num_demands)
    np.testing.assert_allclose(given.sum(axis=0), received.sum(axis=0), rtol=0, atol=bound)
    assert np.all(given <= sc.supplies)
    # the rate bound: no robot hands over more than rate * dt of a resource per step
    assert np.all(-np.diff(traj.supplies, axis=0) <= rate * sc.dt * (1 + 1e-9))


# --- the simulate hook --------------------------------------------------------------------------
def _reachable() -> Scenario:
    """One demand of 2 units and two robots already at it: met after a known number of steps."""
    return Scenario(
        region=scenarios.SQUARE,
        demand_locations=[[0.0, 0.0]],
        demands=[[2.0]],
        supplies=[[1.5], [1.5]],
        positions=[[0.05, 0.0], [-0.05, 0.0]],
    )


def test_simulate_records_quantities_and_the_time_to_meet():
    sc = _reachable()
    # each robot gives rate * dt = 0.1 per step: 0.2 per step for the team, 2.0 after 10 steps
    traj = simulate(sc, LloydController(), 15, delivery=Delivery(radius=0.2, rate=1.0))
    assert traj.supplies.shape == (16, 2, 1) and traj.demands.shape == (16, 1, 1)
    np.testing.assert_allclose(traj.demand_remaining[:11], 2.0 - 0.2 * np.arange(11), atol=1e-12)
    assert traj.time_to_meet == pytest.approx(1.0) and traj.demand_remaining[-1] == 0.0
    np.testing.assert_allclose(traj.supplies[-1, :, 0], [0.5, 0.5], atol=1e-12)
    assert traj.total_cost[-1] == 0.0  # a met demand's partition is empty
    plain = simulate(sc, LloydController(), 15)
    assert plain.supplies is None and plain.time_to_meet == float("inf")


def test_simulate_without_delivery_is_unchanged_by_the_hook():
    sc = scenarios.paper(2, 4)
    a = simulate(sc, QPController(tau=32.0), 20, tau=32.0)
    b = simulate(sc, QPController(tau=32.0), 20, tau=32.0, delivery=None)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.total_cost, b.total_cost)


def test_bad_delivery_settings_name_the_field_and_value():
    with pytest.raises(ValueError, match=r"Delivery.radius must be a finite number > 0, got -1.0"):
        Delivery(radius=-1.0)
    with pytest.raises(ValueError, match=r"Delivery.rate must be a finite number > 0, got nan"):
        Delivery(rate=float("nan"))
    with pytest.raises(ValueError, match=r"Delivery.reward_weight must be a finite number >= 0, got -0.5"):
        Delivery(reward_weight=-0.5)
    with pytest.raises(TypeError, match=r"Delivery.radius must be a number, got '1'"):
        Delivery(radius="1")
    with pytest.raises(TypeError, match=r"Delivery.terminate_when_met must be a bool, got 1"):
        Delivery(terminate_when_met=1)
    with pytest.raises(ValueError, match=r"unknown field\(s\) \['speed'\]"):
        as_delivery({"speed": 1.0})
    with pytest.raises(TypeError, match="delivery must be None, a bool, a Delivery"):
        as_delivery("yes")
    assert as_delivery({"radius": 0.5}) == Delivery(radius=0.5) and as_delivery(True) == Delivery()
    with pytest.raises(TypeError, match="delivery must be None"):
        supply_env.parallel_env(delivery=3)


# --- the environments ---------------------------------------------------------------------------
def test_env_terminates_when_all_demand_is_met_and_info_carries_deliveries():
    env = supply_env.parallel_env(scenario=_reachable(), delivery=Delivery(radius=0.2, rate=1.0), max_cycles=50)
    obs, infos = env.reset(seed=0)
    assert infos["robot_0"]["delivered"] == 0.0 and infos["robot_0"]["demand_remaining"] == 2.0
    layout = env.observation_layout
    steps, delivered = 0, 0.0
    while env.agents:
        obs, rewards, terminations, truncations, infos = env.step({a: np.zeros(2) for a in env.agents})
        steps += 1
        delivered += sum(info["delivered"] for info in infos.values())
        assert infos["robot_0"]["team_delivered"] == pytest.approx(sum(i["delivered"] for i in infos.values()))
    assert steps == 10 and all(terminations.values()) and not any(truncations.values())
    assert delivered == pytest.approx(2.0, rel=REL) and infos["robot_0"]["demand_remaining"] == 0.0
    # observations show the remaining quantities: own supplies 0.5, demand 0 (met)
    fields = layout.unpack(obs["robot_0"])
    np.testing.assert_allclose(fields["supplies"], [0.5], atol=1e-6)
    np.testing.assert_allclose(fields["demand_quantities"][0], [0.0], atol=0)
    assert env.scenario.demands.sum() == 0.0  # the current scenario


def test_env_without_termination_runs_to_the_horizon_and_adds_the_delivery_reward():
    delivery = Delivery(radius=0.2, rate=1.0, reward_weight=2.0, terminate_when_met=False)
    env = supply_env.parallel_env(scenario=_reachable(), delivery=delivery, max_cycles=12, reward="team")
    env.reset(seed=0)
    steps = 0
    while env.agents:
        _, rewards, terminations, truncations, infos = env.step({a: np.zeros(2) for a in env.agents})
        steps += 1
        team_cost, team_delivered = infos["robot_0"]["team_cost"], infos["robot_0"]["team_delivered"]
        assert rewards["robot_0"] == pytest.approx(-team_cost + 2.0 * team_delivered, rel=1e-12, abs=1e-15)
        if steps <= 10:
            assert team_delivered == pytest.approx(0.2, rel=1e-9)
    assert steps == 12 and all(truncations.values()) and not any(terminations.values())


def test_qp_policy_through_the_env_reproduces_simulate_with_delivery():
    delivery = Delivery(radius=0.3, rate=1.0)
    env = supply_env.parallel_env(scenario="paper1", delivery=delivery, max_cycles=60, tau=32.0)
    env.reset(seed=5)
    start = env.scenario
    policy = QPPolicy(env, tau=32.0)
    remaining = [float(start.demands.sum())]
    positions = [np.array(env.positions)]
    while env.agents:
        _, _, _, _, infos = env.step(policy(None))
        remaining.append(next(iter(infos.values()))["demand_remaining"])
        positions.append(np.array(env.positions))
    traj = simulate(start, QPController(tau=32.0), len(remaining) - 1, tau=32.0, delivery=delivery)
    # The env's action is u / v_max, scaled back by v_max: each step can put at most one rounding
    # of a position (ulp <= eps * 1 m = 2.2e-16 m in this region) between the env and simulate.
    # How this closed loop grows such a difference is a measured property of the trajectory, not
    # of a CPU: starts perturbed by 2e-16 and 1e-15 m (4 random directions each, simulate only)
    # deviate by at most 190x the perturbation up to step 25, then robots 5 and 9 amplify it by
    # ~e^0.6 per step until the deviation saturates near 4e-5 m by step 60, whatever its size
    # (2e-16 to 1e-12 m all end there). So: up to step 25, 25 steps x 2.2e-16 m x 190 ~ 1e-12 m;
    # over the whole episode, the saturated spread 4e-5 m with a 2.5x margin. The demands follow
    # the positions only through the radius test, and were equal in every perturbed run.
    positions = np.array(positions)
    np.testing.assert_allclose(positions[:26], traj.positions[:26], rtol=0, atol=1e-12)
    np.testing.assert_allclose(positions, traj.positions, rtol=0, atol=1e-4)
    np.testing.assert_allclose(remaining, traj.demand_remaining, rtol=1e-7)
    assert remaining[-1] < remaining[0]  # something was delivered


@pytest.mark.parametrize("env_id", list(DELIVERY_IDS))
def test_pettingzoo_parallel_api_on_the_delivery_ids(env_id):
    env = pettingzoo.make("parallel", env_id, max_cycles=3)
    assert env.delivery == Delivery()
    parallel_api_test(env, num_cycles=3)


@pytest.mark.parametrize("env_id", list(DELIVERY_IDS))
def test_gymnasium_env_checker_on_the_delivery_ids(env_id):
    env = gymnasium.make(env_id)
    assert gymnasium.spec(env_id).kwargs["delivery"] is True
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # as in test_registration: the render check would build the env in "human" mode, which
        # is refused without a display (tests/test_render.py checks rendering)
        check_env(env.unwrapped, skip_render_check=True)
    assert not [str(w.message) for w in caught], [str(w.message) for w in caught]
    _, info = env.reset(seed=0)
    assert "demand_remaining" in info and "team_delivered" in info


@pytest.mark.parametrize("make", [QPPolicy, lambda env: QPPolicy(env, hidden_capacity=True), LloydPolicy])
def test_scripted_policies_deliver_on_the_delivery_id(make):
    env = pettingzoo.make("parallel", "supply_env/SupplyDeliveryPaper1-v0", max_cycles=150, tau=32.0)
    env.reset(seed=0)
    policy = make(env)
    while env.agents:
        _, _, _, _, infos = env.step(policy(None))
    left = next(iter(infos.values()))["demand_remaining"]
    assert left < 155.0 - 1.0  # paper 1 asks for 155 units; every policy hands some over
    # and the controller saw the current quantities: it ran on env.scenario, which is depleted
    assert env.scenario.demands.sum() == pytest.approx(left)


def test_random_policy_runs_on_the_delivery_id():
    env = pettingzoo.make("parallel", "supply_env/SupplyDeliveryPaper2-v0", max_cycles=5)
    env.reset(seed=1)
    policy = RandomPolicy(env, seed=1)
    while env.agents:
        env.step(policy(None))


# --- the reproduction part ----------------------------------------------------------------------
def test_the_delivery_part_writes_its_table_and_figure(tmp_path):
    from types import SimpleNamespace

    from supply_env.baselines import delivery as part

    example = Path(__file__).resolve().parent.parent / "examples" / "scenarios" / "two_sites.yaml"
    cfg = SimpleNamespace(
        scenario=example, trials=2, steps=6, tau=32.0, seed=0, workers=1, progress=False, out=tmp_path
    )
    report: dict = {}
    part.run_part(cfg, report)
    for name in ("delivery_episodes.csv", "delivery_remaining.npz", "delivery_remaining.png"):
        assert (tmp_path / name).is_file()
    traces = np.load(tmp_path / "delivery_remaining.npz")
    assert traces["remaining"].shape == (2 * len(part.POLICIES), 7)
    assert np.all(np.diff(traces["remaining"], axis=1) <= 0.0)  # demand only ever falls
    assert "| two_sites.yaml |" not in report["delivery"]["markdown"]  # rows are labelled by path
    assert len(report["delivery"]["summary"]) == len(part.POLICIES)


def test_summary_counts_unmet_episodes_as_beyond_the_horizon():
    from supply_env.baselines.delivery import markdown, summarise

    rows = [
        dict(scenario=1, policy="qp", meetable=True, all_met=met, time_to_meet_s=t, fraction_left=f)
        for met, t, f in ((True, 10.0, 0.0), (True, 20.0, 0.0), (False, float("inf"), 0.5))
    ]
    (s,) = summarise(rows)
    assert (s["all_met"], s["time_median_s"], s["time_q3_s"]) == (2, 20.0, float("inf"))
    assert s["left_median_pct"] == 0.0 and s["left_mean_pct"] == pytest.approx(50.0 / 3)
    assert s["time_median_met_s"] == 15.0 and s["left_median_meetable_pct"] == 0.0
    assert "20.0 [10.0, not met] | 15.0 |" in markdown([s], trials=3, steps=500, tau=32.0)
