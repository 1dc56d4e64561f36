"""Large arenas (docs/large_arenas.md): evaluate, the QP and the env in log space.

* against an independent two-level raster computed in log space at 20 m and 50 m (no
  polygons, no triangles, no adaptive quadrature: nearest-robot pixels and the textbook
  density of eqs. 6-8);
* finiteness of every field, the controllers and the env up to 100 m, for the three layouts
  of `supply_env.problem.arenas` (bunched, spread, one corner);
* exact identities of the log fields: scaling the demands by a factor F shifts every log mass
  by log F and leaves every scale-free field as it was, so a scenario whose masses are beyond
  float64 must give the numbers of its representable twin;
* the log-mass derivative against central differences of ``log_mass`` at 50 m.
"""

from __future__ import annotations

import numpy as np
import pytest

from supply_env import Scenario
from supply_env.control.controllers import LloydController, QPController
from supply_env.envs.layouts import LOG10_RANGE
from supply_env.envs.parallel import parallel_env
from supply_env.envs.rewards import blended_cost
from supply_env.maths import presplit
from supply_env.maths.coverage import LOG_SAFE_RANGE, ScenarioBatch, evaluate, evaluate_batch
from supply_env.problem import scenarios
from supply_env.problem.arenas import LAYOUTS, square_arena

LOG_FLOAT64_MAX = float(np.log(np.finfo(float).max))


def _log_density(q, scenario, positions, j, idx):
    """log phi_j at points q (P, 2) by eqs. (6)-(8) as written, with a shifted log-sum-exp."""
    inv = np.linalg.inv(scenario.Sigma) / scenario.sigma
    dq = q - scenario.demand_locations[j]
    log_num = np.log(scenario.demands[j].sum()) - np.einsum("pa,ab,pb->p", dq, inv, dq)
    diff = q[:, None, :] - positions[idx][None]
    terms = np.log(scenario.kernel_weights[j, idx])[None] - np.einsum("pla,ab,plb->pl", diff, inv, diff)
    top = terms.max(1)
    return log_num - (top + np.log(np.exp(terms - top[:, None]).sum(1))), diff


def log_raster(scenario, positions, coarse: int = 150, drop: float = 45.0, fine_nats: float = 0.2):
    """Log masses, centroids and a log error bound per cell from a two-level pixel raster.

    Coarse level: ``coarse^2`` pixels of the bounding box; each pixel's log phi at its centre
    plus ``G h`` (G = 2 ||A|| max_l |mu - p_l| bounds |grad log phi|, h the pixel diagonal)
    bounds it over the pixel. Pixels whose bound is ``drop`` nats below the peak of every cell
    they may touch are skipped (they hold < e^-drop of the peak density each). Fine level: the
    other coarse pixels are cut into ``s^2`` sub-pixels with ``G h / s <= fine_nats``, each
    assigned to its nearest robot (midpoint rule, error ~ (G h / s)^2 / 12 relative). A
    sub-pixel within one sub-pixel diagonal of a bisector or of the boundary adds its mass to
    the error bound of the cells it could belong to (as `tests.test_coverage.raster_reference`).
    """
    xmin, ymin, xmax, ymax = scenario.bounds
    hx, hy = (xmax - xmin) / coarse, (ymax - ymin) / coarse
    centres = np.stack(
        np.meshgrid(xmin + hx * (np.arange(coarse) + 0.5), ymin + hy * (np.arange(coarse) + 0.5), indexing="ij"), -1
    ).reshape(-1, 2)
    reg = scenario.region
    edge = np.roll(reg, -1, 0) - reg
    normal = np.stack([edge[:, 1], -edge[:, 0]], 1) / np.hypot(*edge.T)[:, None]
    inv_norm = np.linalg.norm(np.linalg.inv(scenario.Sigma) / scenario.sigma, 2)
    shape = (scenario.num_demands, scenario.num_robots)
    log_mass, log_bound = np.full(shape, -np.inf), np.full(shape, -np.inf)
    centroid = np.zeros((*shape, 2))
    diag_c = np.hypot(hx, hy)
    for j in range(scenario.num_demands):
        idx = np.flatnonzero(scenario.membership[j])
        if idx.size == 0:
            continue
        g = 2.0 * inv_norm * np.max(np.hypot(*(positions[idx] - scenario.demand_locations[j]).T))
        value, diff = _log_density(centres, scenario, positions, j, idx)
        dist = np.hypot(diff[..., 0], diff[..., 1])
        near = dist <= dist.min(1, keepdims=True) + diag_c  # cells a coarse pixel may touch
        own = dist == dist.min(1, keepdims=True)  # the centre lies in that cell
        peak = np.max(np.where(own, value[:, None], -np.inf), axis=0)  # a lower bound per cell (-inf: none)
        threshold = np.min(np.where(near, peak[None, :], np.inf), axis=1) - drop
        keep = value + g * diag_c >= threshold
        s = int(np.ceil(g * diag_c / fine_nats))
        sub = (np.arange(s) + 0.5) / s - 0.5
        offsets = np.stack(np.meshgrid(hx * sub, hy * sub, indexing="ij"), -1).reshape(-1, 2)
        fx, fy = hx / s, hy / s
        diag_f = np.hypot(fx, fy)
        k = len(idx)
        acc_top = np.full(k, -np.inf)
        sums = np.zeros((k, 3))  # sum exp(log phi - top) [1, x, y]
        bound_terms = [[] for _ in range(k)]
        chosen = centres[keep]
        step = max(1, 400_000 // len(offsets))
        for start in range(0, len(chosen), step):
            q = (chosen[start : start + step, None, :] + offsets[None]).reshape(-1, 2)
            outside = np.max(np.einsum("pvk,vk->pv", q[:, None, :] - reg[None], normal), axis=1)
            lp, d = _log_density(q, scenario, positions, j, idx)
            lp = lp + np.log(fx * fy)
            dd = np.hypot(d[..., 0], d[..., 1])
            order = np.argsort(dd, axis=1)
            nearest = order[:, 0]
            ambiguous = np.abs(outside) < diag_f
            if k > 1:
                two = np.take_along_axis(dd, order[:, :2], 1)
                ambiguous |= (two[:, 1] - two[:, 0]) < diag_f
            for c in range(k):
                mine = (outside <= 0) & (nearest == c)
                if np.any(mine):
                    top = max(acc_top[c], float(lp[mine].max()))
                    if np.isfinite(acc_top[c]):
                        sums[c] *= np.exp(acc_top[c] - top)
                    acc_top[c] = top
                    w = np.exp(lp[mine] - top)
                    sums[c] += [w.sum(), (w * q[mine, 0]).sum(), (w * q[mine, 1]).sum()]
                touch = ambiguous & (dd[:, c] <= dd.min(1) + diag_f)
                if np.any(touch):
                    bound_terms[c].append(np.logaddexp.reduce(lp[touch]))
        for c, i in enumerate(idx):
            assert sums[c, 0] > 0, f"the raster has no sub-pixel in robot {i}'s cell: refine it"
            log_mass[j, i] = acc_top[c] + np.log(sums[c, 0])
            centroid[j, i] = sums[c, 1:] / sums[c, 0]
            if bound_terms[c]:
                log_bound[j, i] = np.logaddexp.reduce(bound_terms[c])
    return log_mass, centroid, log_bound


def _near_demand_team(side: float, spread: float, n: int = 6, seed: int = 0, factor: float = 1.0) -> Scenario:
    """One demand in a square of side ``side``, the team in a ``2 spread`` box centred
    ``1.5 spread`` beside it along both axes (so the demand lies outside the team's hull and
    the density grows away from the team towards the demand's side): log phi changes by at
    most ``2 |A| max |mu - p| ~ 60 spread`` nats per metre, which a raster resolves, while it
    spans ~150 nats over the arena."""
    rng = np.random.default_rng(seed)
    mu = side * np.array([0.3, 0.6])
    centre = mu + 1.5 * spread
    return Scenario(
        region=side * np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]),
        demand_locations=[mu],
        demands=[[75.0 * factor, 20.0 * factor]],
        supplies=rng.uniform(1.0, 20.0, (n, 2)),
        positions=centre + rng.uniform(-spread, spread, (n, 2)),
    )


@pytest.mark.parametrize(
    ("side", "spread", "n", "factor"),
    [(20.0, 0.3, 6, 1.0), (20.0, 0.3, 6, 1e300), (50.0, 0.15, 3, 1.0), (50.0, 0.15, 3, 1e300)],
    ids=["20m", "20m-beyond-float64", "50m", "50m-beyond-float64"],
)
def test_log_mass_and_centroid_match_log_raster(side, spread, n, factor):
    """Per cell: log m within the raster's own error, centroid within its error x extent.

    With demands x 1e300 every cell mass passes exp(600) and some pass 1.8e308: the plain
    ``mass`` is inf there, ``log_mass`` must still match the raster (which never forms a mass).
    The raster's own resolution (sub-pixels spanning <= 0.2 nats) limits the agreement to a
    few 1e-3; the exact identities are tested below.
    """
    sc = _near_demand_team(side, spread, n=n, factor=factor)  # (3 robots at 50 m: no cell thinner than a sub-pixel)
    cov = evaluate(sc, sc.positions)
    log_m, c, log_b = log_raster(sc, sc.positions)
    member = sc.membership
    assert np.all(np.isfinite(cov.log_mass[member]))
    if factor > 1.0:
        assert np.any(cov.log_mass[member] > LOG_FLOAT64_MAX)  # the case is beyond float64
        assert np.all(np.isinf(cov.mass[cov.log_mass > LOG_FLOAT64_MAX]))
    # midpoint error <= 2 (G h)^2 / 24 with G h <= 0.2 (3.3e-3), plus the misassignable sub-pixels
    rel_bound = np.exp(log_b - log_m)
    tol = np.log1p(2.0 * rel_bound + 4e-3)
    err = np.abs(cov.log_mass - log_m)
    assert np.all(err[member] <= tol[member]), np.max(err[member] - tol[member])
    err_c = np.hypot(*(cov.centroid - c).transpose(2, 0, 1))
    tol_c = (2.0 * rel_bound + 4e-3) * sc.diameter
    assert np.all(err_c[member] <= tol_c[member])
    assert np.median(err[member]) < 4e-3  # typical agreement: the raster's resolution


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("side", [20.0, 50.0, 100.0])
def test_every_field_finite_up_to_100_m(side, layout):
    """No FloatingPointError, no NaN, no inf in any log or scale-free field, on any layout."""
    sc = square_arena(side, layout)
    v = np.full_like(sc.positions, 0.03)
    cov = evaluate(sc, sc.positions, v, derivatives=True)
    member = cov.member
    for name in ("log_mass", "log_cost"):
        assert np.all(np.isfinite(getattr(cov, name)[member])), name
    for name in ("centroid", "dcentroid_dp", "dcentroid_dt", "dlog_mass_dp", "dlog_mass_dt"):
        assert np.all(np.isfinite(getattr(cov, name))), name
    for name in ("dcost_dp_over_mass", "dcost_dt_over_mass"):
        assert np.all(np.isfinite(getattr(cov, name))), name
    assert np.isfinite(cov.log_total_cost)
    # plain fields: float64's nearest value, never NaN; inf exactly where log m passes 709.8
    for name in ("mass", "cost", "dmass_dp", "dcost_dp", "dmass_dt", "dcost_dt"):
        assert not np.any(np.isnan(getattr(cov, name))), name
    assert np.array_equal(np.isinf(cov.mass), cov.log_mass > LOG_FLOAT64_MAX)
    assert np.all(sc.contains(cov.centroid.reshape(-1, 2)))
    # the log fields agree with the plain ones wherever those are normal floats
    normal = member & (cov.mass > 1e-300) & (cov.mass < 1e300)
    np.testing.assert_allclose(cov.log_mass[normal], np.log(cov.mass[normal]), rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("side", [20.0, 100.0])
def test_controllers_finite_up_to_100_m(side, layout):
    sc = square_arena(side, layout)
    controllers = [QPController(), LloydController()]
    if side < 50:  # the other variants share the log-space rows; one size suffices
        controllers += [QPController(alpha="linear"), QPController(slack_weight=10.0)]
    for controller in controllers:
        u = controller.velocities(sc, sc.positions, np.full_like(sc.positions, 0.02))
        assert np.all(np.isfinite(u)), controller
        assert np.all(np.hypot(u[:, 0], u[:, 1]) <= sc.v_max * (1 + 1e-12))


def test_scaled_demands_give_the_same_scale_free_fields():
    """F = 1e306 and 1e-300 (every cell mass beyond exp(+-600), so the plain fields come from
    the log ones): log m shifts by log F exactly (up to the quadrature's rounding), centroids
    and per-mass derivatives do not move."""
    sc = scenarios.paper(1, seed=3)
    v = 0.03 * np.sign(sc.positions)
    ref = evaluate(sc, sc.positions, v, derivatives=True)
    member = ref.member
    for factor in (1e306, 1e-300):
        cov = evaluate(sc.replace(demands=sc.demands * factor), sc.positions, v, derivatives=True)
        np.testing.assert_allclose(cov.log_mass[member], ref.log_mass[member] + np.log(factor), rtol=0, atol=1e-11)
        np.testing.assert_allclose(cov.log_cost[member], ref.log_cost[member] + np.log(factor), rtol=0, atol=1e-11)
        assert cov.log_total_cost == pytest.approx(ref.log_total_cost + np.log(factor), abs=1e-11)
        np.testing.assert_allclose(cov.centroid, ref.centroid, rtol=0, atol=1e-13)
        scale = np.abs(ref.dcost_dp_over_mass).max()
        for name in ("dlog_mass_dp", "dlog_mass_dt", "dcost_dp_over_mass", "dcost_dt_over_mass", "dcentroid_dp"):
            np.testing.assert_allclose(getattr(cov, name), getattr(ref, name), rtol=1e-10, atol=1e-11 * scale)
        # the plain fields are float64's nearest: inf past 1.8e308, exp(log m) x per-mass below
        assert np.all(np.abs(cov.log_mass[member & (ref.mass > 0)]) > 600)  # all through the log path
        beyond = cov.log_mass > LOG_FLOAT64_MAX
        assert np.all(np.isinf(cov.mass[beyond]))
        fits = member & ~beyond & (cov.mass > 1e-300)
        np.testing.assert_allclose(cov.mass[fits], ref.mass[fits] * factor, rtol=1e-11)


def test_per_mass_fields_match_the_plain_ones_on_the_paper_square():
    sc = scenarios.paper(2, seed=5)
    cov = evaluate(sc, sc.positions, 0.02 * np.ones_like(sc.positions), derivatives=True)
    m = np.where(cov.member, cov.mass, 1.0)
    np.testing.assert_allclose(cov.dlog_mass_dp, cov.dmass_dp / m[..., None], rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(cov.dcost_dp_over_mass, cov.dcost_dp / m[..., None], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(cov.dcost_dt_over_mass, cov.dcost_dt / m, rtol=1e-9, atol=1e-12)


def test_log_mass_derivative_matches_central_differences_at_50_m():
    """d log m / dp_i against (log m(p + h e) - log m(p - h e)) / 2h on the spread 50 m square.

    The full derivative (the cells move with p_i), as `dlog_mass_dp` is. h = 1e-5 m: the
    truncation error is h^2 |d^3 log m| / 6, ~1e-8 for third derivatives ~1e2 (|A| = 8.3 per
    m^2 times gradients of ~1e1); the quadrature's noise at tau 4 (~1e-12 in log m) adds
    ~1e-7 / h... i.e. 1e-7. Tolerance 1e-5 relative or absolute (|d log m / dp| ~ 1e1 ... 1e3).
    """
    sc = square_arena(50.0, "spread", num_robots=4, seed=1)
    p = sc.positions
    cov = evaluate(sc, p, derivatives=True, tau=4.0)
    h = 1e-5
    for i in range(sc.num_robots):
        for axis in range(2):
            step = np.zeros_like(p)
            step[i, axis] = h
            plus = evaluate(sc, p + step, tau=4.0).log_mass
            minus = evaluate(sc, p - step, tau=4.0).log_mass
            for j in np.flatnonzero(cov.member[:, i]):
                fd = (plus[j, i] - minus[j, i]) / (2 * h)
                assert cov.dlog_mass_dp[j, i, axis] == pytest.approx(fd, rel=1e-5, abs=1e-5), (j, i, axis)


def test_env_log1p_reward_and_observations_finite_on_a_20_m_square():
    """The log1p reward is taken from log J where J overflows; the log10 observations from
    log m, saturating at +-LOG10_RANGE (the spaces are unchanged)."""
    sc = square_arena(20.0, "corner")
    env = parallel_env(scenario=sc, reward_transform="log1p", reward="team", max_cycles=3)
    obs, infos = env.reset(seed=0)
    cov = env.coverage
    assert cov.total_cost == np.inf and np.isfinite(cov.log_total_cost)
    for _ in range(2):
        obs, rewards, *_ = env.step({a: np.zeros(2) for a in env.agents})
    cov = env.coverage
    team = -next(iter(rewards.values()))
    assert np.isfinite(team) and team == pytest.approx(np.logaddexp(0.0, cov.log_total_cost), rel=1e-12)
    rows = np.stack(list(obs.values()))
    assert np.all(np.isfinite(rows)) and np.all(np.abs(rows) <= LOG10_RANGE)
    assert np.max(rows) == pytest.approx(LOG10_RANGE)  # 1e2500 saturates


def test_blended_cost_is_the_plain_arithmetic_where_it_fits():
    """Where J fits float64, `blended_cost` is exactly the old ``log1p(w J_i + (1 - w) J)``."""
    rng = np.random.default_rng(3)
    cost = rng.uniform(0, 50, (2, 5))
    member = np.ones((2, 5), dtype=bool)
    total = float(cost.sum())
    for w in (0.0, 0.3, 1.0):
        old = np.log1p(w * cost.sum(axis=0) + (1 - w) * total)
        new = blended_cost(cost, total, np.log(cost), np.log(total), member, w, "log1p")
        assert np.array_equal(old, new)
    # and from the logs where it does not: 1e400 = exp(921)
    log_cost = np.log(cost) + 900.0
    huge = blended_cost(
        np.full_like(cost, np.inf), np.inf, log_cost, np.logaddexp.reduce(log_cost.ravel()), member, 0.5, "log1p"
    )
    expected = np.logaddexp(
        np.log(0.5) + np.logaddexp.reduce(log_cost, axis=0), np.log(0.5) + np.logaddexp.reduce(log_cost.ravel())
    )
    np.testing.assert_allclose(np.ravel(huge), expected, rtol=1e-14)


def test_recursive_refinement_matches_the_uniform_split(monkeypatch):
    """`presplit.refine` drops only what cannot matter: on a 15 m spread square (fan triangles
    spanning up to ~3000 nats, where the uniform split alone is still affordable) evaluating
    with and without it agrees to the quadrature's accuracy (tau = 4: ~1e-11)."""
    sc = square_arena(15.0, "spread", num_robots=6, seed=2)
    v = np.full_like(sc.positions, 0.03)
    refined = evaluate(sc, sc.positions, v, derivatives=True, tau=4.0)
    monkeypatch.setattr(presplit, "REFINE_NATS", np.inf)  # the uniform split of `presplit.prune` only
    uniform = evaluate(sc, sc.positions, v, derivatives=True, tau=4.0)
    member = sc.membership
    assert np.sum(refined.num_points) != np.sum(uniform.num_points)  # the refinement acted
    np.testing.assert_allclose(refined.log_mass[member], uniform.log_mass[member], rtol=0, atol=1e-9)
    np.testing.assert_allclose(refined.centroid, uniform.centroid, rtol=0, atol=1e-9 * sc.diameter)
    for name in ("dlog_mass_dp", "dcost_dp_over_mass", "dcentroid_dp"):
        ref = getattr(uniform, name)
        np.testing.assert_allclose(getattr(refined, name), ref, rtol=1e-7, atol=1e-9 * np.abs(ref).max())


def test_batched_evaluate_and_controllers_on_a_large_arena():
    """`evaluate_batch` and the batched controllers: a 20 m copy beside a paper copy. Each copy
    gets what it gets alone, and the batched QP and Lloyd velocities are finite."""
    large = square_arena(20.0, "corner")
    paper = scenarios.paper(1, seed=3).replace(
        supplies=large.supplies[:8], positions=scenarios.paper(1, 3).positions[:8]
    )
    batch = ScenarioBatch([paper, large])
    positions = np.stack([paper.positions, large.positions])
    cov = evaluate_batch(batch, positions)
    for e, sc in enumerate((paper, large)):
        alone = evaluate(sc, sc.positions)
        assert np.array_equal(cov.log_mass[e], alone.log_mass) and np.array_equal(cov.centroid[e], alone.centroid)
        assert cov.log_total_cost[e] == alone.log_total_cost
    u = QPController().compute_batch(batch, positions, np.zeros_like(positions)).velocities
    assert np.all(np.isfinite(u)) and np.all(np.hypot(u[..., 0], u[..., 1]) <= 0.1 * (1 + 1e-12))
    np.testing.assert_array_equal(u[1], QPController().velocities(large, large.positions))
    u = LloydController().compute_batch(batch, positions, None).velocities
    assert np.all(np.isfinite(u))


def test_large_arena_and_extreme_copies_in_one_batch_match_the_raster():
    """No whole-copy fallback: beside paper copies, the pre-split items of a 20 m copy whose
    masses are beyond float64 (demands x 1e300) and of a 50 m copy are integrated by the engine
    item by item and meet the raster reference of `test_log_mass_and_centroid_match_log_raster`
    (same tolerances); the plain masses are float64's nearest values (inf past 1.8e308) and the
    per-mass fields come with them."""
    extreme = _near_demand_team(20.0, 0.3, n=6, factor=1e300)
    large = _near_demand_team(50.0, 0.15, n=3)
    copies = [scenarios.paper(1, seed=2), extreme, scenarios.paper(2, seed=3), large]
    batch = ScenarioBatch(copies)
    p = np.zeros((len(copies), batch.max_robots, 2))
    for e, sc in enumerate(copies):
        p[e, : sc.num_robots] = sc.positions
    cov = evaluate_batch(batch, p, derivatives=True)
    for e in (1, 3):
        sc = copies[e]
        n, m = sc.num_robots, sc.num_demands
        log_mass, centroid = cov.log_mass[e, :m, :n], cov.centroid[e, :m, :n]
        log_m, c, log_b = log_raster(sc, sc.positions)
        member = sc.membership
        rel_bound = np.exp(log_b - log_m)
        tol = np.log1p(2.0 * rel_bound + 4e-3)
        assert np.all(np.abs(log_mass - log_m)[member] <= tol[member])
        err_c = np.hypot(*(centroid - c).transpose(2, 0, 1))
        assert np.all(err_c[member] <= ((2.0 * rel_bound + 4e-3) * sc.diameter)[member])
        assert np.array_equal(np.isinf(cov.mass[e, :m, :n]), log_mass > LOG_FLOAT64_MAX)
        for name in ("dlog_mass_dp", "dcost_dp_over_mass", "dcentroid_dp"):
            assert np.all(np.isfinite(getattr(cov, name)[e])), name
    assert np.any(cov.log_mass[1] > LOG_FLOAT64_MAX)  # the extreme copy is beyond float64
    assert np.all(np.abs(cov.log_mass[0][cov.member[0]]) < LOG_SAFE_RANGE)  # and the paper copies are not
