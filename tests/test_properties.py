"""Property-based tests (hypothesis) over random scenarios, degenerate ones included.

Scenarios are drawn with a random convex region (square, rectangle, triangle, random convex
hull, or a square with a vertex in the middle of a side), 1-8 robots, 1-3 demands and 1-3
resource types, random zeros in the supplies and demands (so robots in no partition, single-
robot partitions and all-zero demands occur), and with some probability coincident robots,
three collinear robots, robots on an edge or a vertex, and demands at a vertex. ``sigma`` is
kept large enough that the density's log-range over the region, ``diam^2 ||Sigma^-1|| /
sigma``, stays below 400 nats (float64 holds ~709; see tests/test_reliability.py for what
happens beyond).

Properties: the cells of every partition tile the region (areas sum to its area within
1e-9 relative, pairwise overlaps below 1e-9 of it, every cell inside the region), masses are
>= 0, every centroid lies in its cell, every output is finite, the QP controller's speed
never exceeds ``v_max`` (Euclidean or box limit), and the environment's observations stay
in their space with finite rewards under arbitrary (even huge) actions.

Examples are derandomised (a fixed hypothesis seed) so a run is reproducible.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull
from shapely.geometry import Polygon

import supply_env
from supply_env import Scenario
from supply_env.control.controllers import QPController
from supply_env.maths.coverage import evaluate
from supply_env.maths.geometry import polygon_area
from tests.cases import COVERAGE_ARRAYS

SETTINGS = settings(
    max_examples=40, deadline=None, derandomize=True, database=None, suppress_health_check=[HealthCheck.too_slow]
)
MAX_LOG_RANGE = 400.0  # nats of log-density across the region (float64 overflows past ~709)


def _region(kind: str, rng: np.random.Generator, scale: float) -> np.ndarray:
    if kind == "square":
        r = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    elif kind == "rectangle":
        h = rng.uniform(0.05, 1.0)
        r = np.array([[-1.0, -h], [1.0, -h], [1.0, h], [-1.0, h]])
    elif kind == "triangle":
        r = np.array([[-1.0, -0.8], [1.0, -0.6], [rng.uniform(-0.9, 0.9), 1.0]])
    elif kind == "collinear_vertex":  # a 180-degree vertex in the middle of the bottom side
        r = np.array([[-1.0, -1.0], [rng.uniform(-0.9, 0.9), -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    else:  # a random convex hull of 5-12 points
        pts = rng.uniform(-1.0, 1.0, size=(int(rng.integers(5, 13)), 2))
        r = pts[ConvexHull(pts).vertices]
    theta = rng.uniform(0, 2 * np.pi)
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    return scale * r @ rot.T + rng.uniform(-3.0, 3.0, size=2)


def _inside(region: np.ndarray, rng: np.random.Generator, n: int) -> np.ndarray:
    """n points inside the convex region: random convex combinations of its vertices."""
    w = rng.dirichlet(np.full(len(region), 0.7), size=n)
    return w @ region


@st.composite
def random_scenarios(draw):
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    kind = draw(st.sampled_from(["square", "rectangle", "triangle", "collinear_vertex", "hull"]))
    scale = draw(st.sampled_from([0.01, 0.3, 1.0, 2.5]))
    region = _region(kind, rng, scale)
    n = draw(st.integers(1, 8))
    m = draw(st.integers(1, 3))
    k = draw(st.integers(1, 3))
    positions = _inside(region, rng, n)
    v = len(region)
    if n >= 2 and draw(st.booleans()):  # coincident robots
        positions[1] = positions[0]
    if n >= 3 and draw(st.booleans()):  # three collinear robots (robot 2 between 0 and 1)
        positions[2] = positions[0] + rng.uniform(0.1, 0.9) * (positions[1] - positions[0])
    if draw(st.booleans()):  # a robot on an edge, another on a vertex
        e = int(rng.integers(v))
        positions[-1] = region[e] + rng.uniform() * (region[(e + 1) % v] - region[e])
        if n >= 2:
            positions[0] = region[int(rng.integers(v))]
    locations = _inside(region, rng, m)
    if draw(st.booleans()):  # a demand at a vertex
        locations[0] = region[int(rng.integers(v))]
    zero_p = draw(st.sampled_from([0.0, 0.3, 0.6]))
    supplies = np.where(rng.random((n, k)) < zero_p, 0.0, rng.uniform(0.0, 20.0, (n, k)))
    demands = np.where(rng.random((m, k)) < zero_p, 0.0, rng.uniform(0.0, 50.0, (m, k)))
    angle = rng.uniform(0, np.pi)
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    Sigma = rot @ np.diag(rng.uniform(0.5, 2.0, 2)) @ rot.T
    Sigma = (Sigma + Sigma.T) / 2
    diam = max(np.hypot(*(a - b)) for a in region for b in region)
    sigma = draw(st.sampled_from([0.05, 0.12, 0.5]))
    # keep log phi's range over the region, diam^2 ||A||, within MAX_LOG_RANGE nats
    sigma = max(sigma, diam**2 * float(np.linalg.norm(np.linalg.inv(Sigma), 2)) / MAX_LOG_RANGE)
    return Scenario(
        region=region,
        demand_locations=locations,
        demands=demands,
        supplies=supplies,
        positions=positions,
        sigma=sigma,
        Sigma=Sigma,
        v_max=draw(st.sampled_from([0.1, 1.0])),
    )


def _outward(cell: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Largest signed distance of each point beyond the edge lines of a CCW convex cell."""
    e = np.roll(cell, -1, axis=0) - cell
    normal = np.stack([e[:, 1], -e[:, 0]], axis=1) / np.hypot(e[:, 0], e[:, 1])[:, None]
    return np.max(np.einsum("pvk,vk->pv", np.atleast_2d(points)[:, None, :] - cell[None], normal), axis=1)


@SETTINGS
@given(random_scenarios())
def test_cells_tile_the_region(sc):
    cov = evaluate(sc, sc.positions)
    area = sc.area
    region = Polygon(sc.region)
    for j in range(sc.num_demands):
        cells = [c for c in cov.cells[j] if c is not None]
        assert (len(cells) > 0) == bool(cov.member[j].any())
        assert [c is not None for c in cov.cells[j]] == cov.member[j].tolist()
        if not cells:
            continue
        assert sum(polygon_area(c) for c in cells) == pytest.approx(area, rel=1e-9)
        polys = [Polygon(c) for c in cells if len(c) >= 3]
        for a, pa in enumerate(polys):
            assert pa.is_valid and polygon_area(cells[a]) >= 0  # simple and counter-clockwise
            assert pa.difference(region).area <= 1e-9 * area
            for pb in polys[a + 1 :]:
                assert pa.intersection(pb).area <= 1e-9 * area


@SETTINGS
@given(random_scenarios(), st.sampled_from(["paper", "full", "none"]))
def test_outputs_finite_masses_nonnegative_centroids_in_cells(sc, time_mode):
    rng = np.random.default_rng(0)
    velocities = rng.uniform(-sc.v_max, sc.v_max, (sc.num_robots, 2))
    cov = evaluate(sc, sc.positions, velocities, derivatives=True, time_mode=time_mode, pairwise=True)
    for name in COVERAGE_ARRAYS:
        assert np.all(np.isfinite(getattr(cov, name))), name
    assert np.isfinite(cov.total_cost) and cov.total_cost >= 0
    assert np.all(cov.mass >= 0) and np.all(cov.cost >= 0)
    assert cov.total_cost == pytest.approx(cov.cost.sum(), rel=1e-12)
    assert np.all(cov.mass[~cov.member] == 0)
    tol = 1e-9 * sc.diameter
    for j, i in zip(*np.nonzero(cov.member)):
        cell = cov.cells[j][i]
        if len(cell) >= 3:
            assert _outward(cell, cov.centroid[j, i])[0] <= tol
    # non-members sit at their own position; degenerate cells have zero derivatives
    np.testing.assert_array_equal(
        cov.centroid[~cov.member], np.broadcast_to(sc.positions, cov.centroid.shape)[~cov.member]
    )
    assert np.all(cov.dcost_dp[cov.degenerate] == 0) and np.all(cov.dcost_dt[cov.degenerate] == 0)


@SETTINGS
@given(random_scenarios(), st.sampled_from(["euclidean", "box"]), st.sampled_from([None, 0.3]))
def test_controller_speed_never_exceeds_v_max(sc, speed_limit, slack_weight):
    rng = np.random.default_rng(1)
    previous = rng.uniform(-sc.v_max, sc.v_max, (sc.num_robots, 2))
    u = QPController(speed_limit=speed_limit, slack_weight=slack_weight).velocities(sc, sc.positions, previous)
    assert u.shape == (sc.num_robots, 2) and np.all(np.isfinite(u))
    if speed_limit == "euclidean":
        assert np.all(np.hypot(u[:, 0], u[:, 1]) <= sc.v_max * (1 + 1e-12))
    else:
        assert np.all(np.abs(u) <= sc.v_max * (1 + 1e-12))
    assert np.all(u[~sc.membership.any(axis=0)] == 0)  # robots in no partition stay put


@settings(max_examples=20, deadline=None, derandomize=True, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_scenarios(), st.integers(0, 2**31 - 1), st.sampled_from([1.0, 1e6]))
def test_env_stays_in_its_spaces_under_arbitrary_actions(sc, seed, magnitude):
    env = supply_env.parallel_env(scenario=sc, max_cycles=None)
    observations, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(5):
        actions = {a: magnitude * rng.uniform(-1, 1, 2) for a in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)
        for agent, obs in observations.items():
            assert env.observation_space(agent).contains(obs), agent
        assert env.state_space.contains(env.state())
        assert all(np.isfinite(r) and r <= 0 for r in rewards.values())
        assert np.all(sc.contains(env.positions))
        assert np.all(np.hypot(*env.velocities.T) <= sc.v_max * (1 + 1e-9))
