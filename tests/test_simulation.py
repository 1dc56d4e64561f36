"""Simulator: determinism, cost decrease, the position step, unicycle steering, cost definition."""

from __future__ import annotations

import numpy as np
import pytest

from supply_env import Scenario
from supply_env.control.controllers import LloydController, QPController, RandomController, StationaryController
from supply_env.control.simulation import (
    BOUNDARY_MARGIN,
    Unicycle,
    project_to_region,
    simulate,
    step_positions,
)
from supply_env.maths.coverage import evaluate
from supply_env.problem import scenarios

TAU = 16.0


# ------------------------------------------------------------------ determinism ---
@pytest.mark.parametrize(
    "controller, dynamics",
    [
        (QPController(tau=TAU), None),
        (QPController(hidden_capacity=True, tau=TAU), None),
        (RandomController(seed=3), None),
        (QPController(tau=TAU), Unicycle()),
    ],
    ids=["qp", "hidden", "random", "qp-unicycle"],
)
def test_simulate_is_deterministic(controller, dynamics):
    sc = scenarios.paper(1, seed=11)
    first = simulate(sc, controller, 15, tau=TAU, dynamics=dynamics)
    second = simulate(sc, controller, 15, tau=TAU, dynamics=dynamics)  # same controller object
    for name in ("positions", "velocities", "commands", "total_cost"):
        np.testing.assert_array_equal(getattr(first, name), getattr(second, name))
    if dynamics is not None:
        np.testing.assert_array_equal(first.headings, second.headings)


def test_random_controller_seed_changes_trajectory():
    sc = scenarios.paper(1, seed=11)
    a = simulate(sc, RandomController(seed=1), 5, tau=TAU)
    b = simulate(sc, RandomController(seed=1), 5, tau=TAU, seed=2)
    assert not np.array_equal(a.positions, b.positions)


# ------------------------------------------------------------------ cost decreases ---
def test_cost_decreases_statistically():
    # J is not monotone under eq. (10) (each robot only bounds its own J_i; the others' motion
    # moves its density and cells), so test the trend: pooled over trials, a step lowers J far
    # more often than the 1/2 of a trendless walk, and J ends far below its start.
    fractions, ratios, ends_lower = [], [], []
    for number, seed in ((1, 0), (1, 1), (1, 2), (2, 0), (2, 1), (2, 2)):
        sc = scenarios.paper(number, seed=seed)
        cost = simulate(sc, QPController(tau=TAU), 60, tau=TAU).total_cost
        fractions.append(np.diff(cost) < 0)
        ratios.append(cost[-1] / cost[0])
        ends_lower.append(cost[-1] < cost[0])
    pooled = np.concatenate(fractions)
    # null p = 1/2 over 360 steps: sd 0.026; 0.75 is ~10 sd above it
    assert pooled.mean() > 0.75, pooled.mean()
    assert all(ends_lower)
    assert np.median(ratios) < 0.2, ratios


def test_stationary_cost_is_constant():
    sc = scenarios.paper(2, seed=4)
    traj = simulate(sc, StationaryController(), 3, tau=TAU)
    np.testing.assert_array_equal(traj.positions, np.broadcast_to(sc.positions, traj.positions.shape))
    np.testing.assert_allclose(traj.total_cost, traj.total_cost[0], rtol=0, atol=0)


# ------------------------------------------------------------------ reported cost ---
def test_reported_cost_uses_true_capacities_for_hidden_baseline():
    sc = scenarios.paper(1, seed=0)
    traj = simulate(sc, QPController(hidden_capacity=True, tau=TAU), 6, tau=TAU)
    for t in (0, 3, 6):
        true = evaluate(sc, traj.positions[t], tau=TAU).total_cost
        binarised = evaluate(sc.hidden(), traj.positions[t], tau=TAU).total_cost
        assert traj.total_cost[t] == true
        assert abs(true - binarised) > 1e-3 * true  # the two definitions really differ here
    known = simulate(sc, QPController(tau=TAU), 6, tau=TAU)
    assert not np.array_equal(known.positions, traj.positions)  # the controller saw other data
    # the same cost function of positions: J(p_0) is shared
    assert known.total_cost[0] == traj.total_cost[0]


def test_cost_every_keeps_trajectory_and_marks_skipped_steps():
    sc = scenarios.paper(2, seed=0)
    ctrl = QPController(hidden_capacity=True, tau=TAU)
    full = simulate(sc, ctrl, 7, tau=TAU)
    sparse = simulate(sc, ctrl, 7, tau=TAU, cost_every=3)
    np.testing.assert_array_equal(full.positions, sparse.positions)
    recorded = np.isfinite(sparse.total_cost)
    np.testing.assert_array_equal(np.flatnonzero(recorded), [0, 3, 6, 7])
    np.testing.assert_array_equal(sparse.total_cost[recorded], full.total_cost[recorded])


def test_trajectory_shapes_and_realised_velocities():
    sc = scenarios.paper(1, seed=2)
    traj = simulate(sc, LloydController(tau=TAU), 4, tau=TAU)
    n = sc.num_robots
    assert traj.positions.shape == (5, n, 2) and traj.velocities.shape == (4, n, 2)
    assert traj.commands.shape == (4, n, 2) and traj.total_cost.shape == (5,)
    np.testing.assert_allclose(traj.times, [0.0, 0.1, 0.2, 0.3, 0.4])
    np.testing.assert_array_equal(traj.velocities, np.diff(traj.positions, axis=0) / sc.dt)
    # nobody touched the boundary: realised = commanded up to the rounding of (p + dt u - p) / dt
    np.testing.assert_allclose(traj.velocities, traj.commands, rtol=0, atol=1e-14)


# ------------------------------------------------------------------ position step ---
def test_step_inside_is_exact_euler():
    sc = scenarios.paper(1, seed=3)
    u = np.full((sc.num_robots, 2), 0.01)
    np.testing.assert_array_equal(step_positions(sc, sc.positions * 0.5, u), sc.positions * 0.5 + sc.dt * u)


def test_step_leaving_region_is_projected():
    sc = scenarios.paper(2, seed=0)  # square [-1, 1]^2, robots at (+-0.9, ...)
    p = sc.positions.copy()
    u = np.zeros_like(p)
    u[0] = [-5.0, 0.0]  # (-0.9, -0.9) -> (-1.4, -0.9): onto the left wall
    u[3] = [3.0, -3.0]  # (0.9, -0.9) -> (1.2, -1.2): into the corner
    new = step_positions(sc, p, u)
    margin = BOUNDARY_MARGIN * sc.diameter
    np.testing.assert_allclose(new[0], [-1.0 + margin, -0.9], rtol=0, atol=1e-15)
    np.testing.assert_allclose(new[3], [1.0 - margin, -1.0 + margin], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(new[1:3], p[1:3])
    assert np.all(sc.contains(new))


def test_projection_onto_general_convex_polygon_is_nearest_point():
    hexagon = np.array([[np.cos(t), np.sin(t)] for t in np.linspace(0, 2 * np.pi, 7)[:-1]])
    rng = np.random.default_rng(0)
    points = rng.uniform(-2, 2, size=(200, 2))
    projected = project_to_region(hexagon, points)
    # brute force: a dense sampling of the boundary
    s = np.linspace(0, 1, 4001)[:, None]
    boundary = np.concatenate([hexagon[k] + s * (hexagon[(k + 1) % 6] - hexagon[k]) for k in range(6)])
    edges, rel = np.roll(hexagon, -1, 0) - hexagon, points[:, None] - hexagon
    inside = np.all(edges[:, 0] * rel[..., 1] - edges[:, 1] * rel[..., 0] >= 0, axis=1)
    np.testing.assert_array_equal(projected[inside], points[inside])
    d_projected = np.linalg.norm(projected - points, axis=1)[~inside]
    d_brute = np.min(np.linalg.norm(points[~inside, None] - boundary[None], axis=2), axis=1)
    spacing = np.linalg.norm(hexagon[1] - hexagon[0]) / 4000
    assert np.all(d_projected <= d_brute + 1e-12)
    assert np.all(d_projected >= d_brute - spacing)


# ------------------------------------------------------------------ unicycle ---
def test_unicycle_steering_uses_atan2():
    uni = Unicycle(k_v=1.0, k_omega=2.0)
    headings = np.zeros(4)
    desired = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 1.0], [-1.0, -1e-9]])
    speed, turn = uni.commands(headings, desired)
    np.testing.assert_allclose(speed, [1.0, 0.0, -1.0, -1.0])
    # ahead: no turn; left: +pi/2; behind-left (135 deg): +3pi/4 (atan of the ratio gives -pi/4,
    # the wrong way); just behind-right: about -pi
    np.testing.assert_allclose(turn, 2.0 * np.array([0.0, np.pi / 2, 3 * np.pi / 4, -np.pi]), atol=1e-8)


def test_unicycle_facing_its_command_moves_like_single_integrator():
    sc = Scenario(
        region=scenarios.SQUARE,
        demand_locations=[[0.5, 0.5]],
        demands=[[1.0]],
        supplies=[[1.0]],
        positions=[[0.0, 0.0]],
    )

    class Constant(StationaryController):
        def compute(self, scenario, positions, previous_velocities=None):
            out = super().compute(scenario, positions, previous_velocities)
            return type(out)(velocities=np.array([[0.06, 0.08]]))

    heading = np.arctan2(0.08, 0.06)
    traj = simulate(sc, Constant(), 5, tau=TAU, dynamics=Unicycle(initial_headings=[heading]))
    np.testing.assert_allclose(traj.positions[-1], [[0.03, 0.04]], atol=1e-15)
    np.testing.assert_allclose(traj.headings, heading, atol=1e-15)


def test_unicycle_turns_towards_command():
    sc = scenarios.paper(1, seed=0)
    traj = simulate(
        sc,
        QPController(tau=TAU),
        40,
        tau=TAU,
        dynamics=Unicycle(k_omega=5.0, initial_headings=np.full(sc.num_robots, np.pi)),
    )
    forward = np.stack([np.cos(traj.headings[-2]), np.sin(traj.headings[-2])], axis=-1)
    command = traj.commands[-1]
    moving = np.linalg.norm(command, axis=1) > 0.5 * sc.v_max
    cosine = np.sum(forward * command, axis=1)[moving] / np.linalg.norm(command[moving], axis=1)
    assert np.median(cosine) > 0.9  # after 4 s, headings track the commands


# ------------------------------------------------------------------ validation ---
@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(steps=-1), ValueError, "steps"),
        (dict(steps=2.5), TypeError, "steps"),
        (dict(tau=0.0), ValueError, "tau"),
        (dict(tau="fine"), TypeError, "tau"),
        (dict(cost_every=0), ValueError, "cost_every"),
        (dict(dynamics="unicycle"), TypeError, "dynamics"),
        (dict(controller=object()), TypeError, "controller"),
    ],
)
def test_simulate_rejects_bad_arguments(kwargs, error, match):
    sc = scenarios.paper(1, seed=0)
    args = dict(controller=StationaryController(), steps=1) | kwargs
    with pytest.raises(error, match=match):
        simulate(sc, args.pop("controller"), args.pop("steps"), **args)


def test_unicycle_rejects_bad_gains():
    with pytest.raises(ValueError, match="k_omega"):
        Unicycle(k_omega=-1.0)
    with pytest.raises(ValueError, match="initial_headings"):
        Unicycle(initial_headings=[0.0]).headings(3)
