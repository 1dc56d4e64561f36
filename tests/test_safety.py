"""Collision avoidance: barrier maths, the discrete-time guarantee, reduction to eq. (10)."""

from __future__ import annotations

import numpy as np
import pytest

from supply_env.control.controllers import QPController, solve_halfspace_qp
from supply_env.control.safety import CollisionAvoidance
from supply_env.control.simulation import simulate
from supply_env.problem import scenarios

TAU = 16.0
V, DT = 0.1, 0.1


def test_defaults_satisfy_the_discrete_time_guarantee():
    for r in (0.01, 0.05, 0.1, 0.5):
        ca = CollisionAvoidance(r)
        big_r, gamma = ca.resolved(V, DT)
        assert big_r >= r + 2 * V * DT
        assert ca.guaranteed(V, DT)
        np.testing.assert_allclose(DT * gamma * (big_r**2 - r**2) ** 2, 1.0, rtol=1e-12)
    assert not CollisionAvoidance(0.1, gamma=1e9).guaranteed(V, DT)
    assert not CollisionAvoidance(0.1, sensing_range=0.105).guaranteed(V, DT)


def test_blocked_robot_stops_exactly_at_the_barrier_rate():
    # robot 0 wants to drive at full speed into robot 1 (straight +x); the barrier caps its
    # approach speed at gamma h^3 / (4 d), and the slack absorbs the rest of the coverage demand
    ca = CollisionAvoidance(0.1, sensing_range=0.2)
    _, gamma = ca.resolved(V, DT)
    positions = np.array([[0.0, 0.0], [0.15, 0.0]])
    a = np.array([[1.0, 0.0], [0.0, 0.0]])
    b = np.array([10.0, 0.0])
    u = ca.solve(positions, a, b, v_max=V, dt=DT)
    d = 0.15
    h = d**2 - 0.1**2
    np.testing.assert_allclose(u[0], [gamma * h**3 / (4 * d), 0.0], rtol=1e-8, atol=1e-12)
    np.testing.assert_array_equal(u[1], [0.0, 0.0])


def test_no_one_in_range_reduces_to_closed_form():
    sc = scenarios.paper(2, seed=3)
    ca = CollisionAvoidance(1e-3, sensing_range=2e-3)  # robots are further apart than 2 mm
    plain = QPController(tau=TAU).velocities(sc, sc.positions)
    safe = QPController(tau=TAU, collision_avoidance=ca).velocities(sc, sc.positions)
    np.testing.assert_array_equal(plain, safe)


def test_unblocked_robot_in_range_matches_closed_form():
    # a neighbour in range whose barrier is inactive must not change the eq. (10) answer
    ca = CollisionAvoidance(0.1, sensing_range=0.3)
    positions = np.array([[0.0, 0.0], [0.2, 0.0]])
    a = np.array([[-3.0, 1.0], [0.0, 2.0]])  # robot 0 moves away, robot 1 sideways
    b = np.array([0.25, 0.05])
    u = ca.solve(positions, a, b, v_max=V, dt=DT)
    np.testing.assert_allclose(u, solve_halfspace_qp(a, b, V), rtol=0, atol=1e-9)


@pytest.mark.parametrize("speed_limit", ["euclidean", "box"])
def test_one_step_keeps_every_pair_apart(speed_limit):
    # the guarantee of the module docstring, on random crowded configurations: every pair at
    # least r apart before the step is at least r apart after it (single integrators)
    rng = np.random.default_rng(0)
    ca = CollisionAvoidance(0.1)
    r = ca.min_distance
    tested = 0
    for _ in range(150):
        n = int(rng.integers(2, 6))
        positions = rng.uniform(-0.15, 0.15, size=(n, 2))
        dist = np.linalg.norm(positions[:, None] - positions[None], axis=2)[np.triu_indices(n, 1)]
        if dist.min() < r:
            continue
        tested += 1
        a = rng.normal(size=(n, 2))
        b = rng.uniform(0, 2, size=n) * V * np.linalg.norm(a, axis=1)
        u = ca.solve(positions, a, b, v_max=V, dt=DT, speed_limit=speed_limit)
        if speed_limit == "euclidean":
            assert np.all(np.linalg.norm(u, axis=1) <= V * (1 + 1e-12))
        else:
            assert np.all(np.abs(u) <= V * (1 + 1e-12))
        after = positions + DT * u
        gap = np.linalg.norm(after[:, None] - after[None], axis=2)[np.triu_indices(n, 1)]
        assert gap.min() >= r * (1 - 1e-9)
    assert tested > 30


def test_filter_leaves_safe_commands_and_fixes_unsafe_ones():
    ca = CollisionAvoidance(0.1)
    positions = np.array([[0.0, 0.0], [0.12, 0.0]])
    nominal = np.array([[0.0, 0.1], [0.1, 0.0]])  # both move without closing the gap
    np.testing.assert_array_equal(ca.filter(positions, nominal, v_max=V, dt=DT), nominal)
    head_on = np.array([[0.1, 0.0], [-0.1, 0.0]])
    u = ca.filter(positions, head_on, v_max=V, dt=DT)
    after = positions + DT * u
    assert np.linalg.norm(after[0] - after[1]) >= 0.1 * (1 - 1e-9)
    assert np.all(np.linalg.norm(u, axis=1) <= V * (1 + 1e-12))


def test_trajectories_never_come_closer_than_r():
    # scenario 2, seed 1: without the layer two robots of different partitions converge onto
    # the same point; with it every pair stays >= r (they start >= r apart)
    # (they meet after ~50 steps)
    sc = scenarios.paper(2, seed=1)
    r = 0.1
    plain = simulate(sc, QPController(tau=TAU), 80, tau=TAU)
    assert plain.min_distance().min() < r
    for hidden in (False, True):
        ctrl = QPController(hidden_capacity=hidden, tau=TAU, collision_avoidance=CollisionAvoidance(r))
        traj = simulate(sc, ctrl, 80, tau=TAU, cost_every=40)
        assert traj.min_distance()[0] >= r
        assert traj.min_distance().min() >= r * (1 - 1e-9)


def test_pairs_starting_too_close_separate():
    sc = scenarios.paper(1, seed=0)  # two robots start 0.085 apart
    r = 0.1
    start = simulate(sc, QPController(tau=TAU), 0, tau=TAU).min_distance()[0]
    assert start < r
    traj = simulate(sc, QPController(tau=TAU, collision_avoidance=CollisionAvoidance(r)), 40, tau=TAU)
    distances = traj.min_distance()
    assert distances.min() >= start * (1 - 1e-9)  # never closer than at the start


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(min_distance=0.0), "min_distance"),
        (dict(min_distance=0.1, sensing_range=0.05), "sensing_range"),
        (dict(min_distance=0.1, gamma=-1.0), "gamma"),
        (dict(min_distance=0.1, slack_weight=0.0), "slack_weight"),
    ],
)
def test_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CollisionAvoidance(**kwargs)


def test_step_stays_inside_region_when_a_neighbour_is_in_range():
    # the simulator projects a step that leaves the region, which changes the motion after the
    # barriers were checked; robots with a neighbour in range keep their step inside instead
    ca = CollisionAvoidance(0.1)
    region = scenarios.SQUARE
    positions = np.array([[1.0 - 1e-7, 0.0], [0.85, 0.05]])
    a = np.array([[1.0, -1.0], [0.0, 1.0]])  # robot 0 wants out through the wall x = 1
    b = np.array([1.0, 0.01])
    u = ca.solve(positions, a, b, v_max=V, dt=DT, region=region, margin=1e-9)
    assert positions[0, 0] + DT * u[0, 0] <= 1.0 - 1e-9 + 1e-15
    assert u[0, 1] < -0.5 * V  # it still moves along the wall


def test_no_pair_closes_at_the_wall():
    # scenario 1, seed 3: without the wall rows two robots met at the wall y = -1 (step 41)
    sc = scenarios.paper(1, seed=3)
    ctrl = QPController(tau=TAU, collision_avoidance=CollisionAvoidance(0.1))
    traj = simulate(sc, ctrl, 60, tau=TAU, cost_every=30)
    assert traj.min_distance()[0] >= 0.1
    assert traj.min_distance().min() >= 0.1 * (1 - 1e-9)
