"""The maths of supply_env.maths.coverage against independent references.

* a brute-force nearest-robot raster (no polygons, no adaptive quadrature),
* eq. (9) recomputed from the returned masses and centroids,
* central finite differences of `evaluate` itself for every derivative.
"""

from __future__ import annotations

import numpy as np
import pytest

from supply_env.maths.coverage import evaluate
from supply_env.maths.geometry import polygon_area
from supply_env.problem import scenarios
from tests.cases import maths_cases

CASES = maths_cases()
# An accurate tau: its own quadrature error (~1e-11) is far below the finite-difference
# tolerances, and the subdivision stays constant under the tiny perturbations used.
TIGHT_TAU = 5.0


def raster_reference(scenario, positions, pixels: int):
    """Masses, centroids and an error bound from a pixel raster, nearest-robot assignment.

    Independent of the polygon and quadrature code: every pixel centre is assigned to its
    nearest robot of each partition and the density is evaluated by the textbook formula
    (eqs. 6-8, with a shifted log-sum-exp only to avoid 0/0). A pixel whose assignment could
    be wrong (within one pixel diagonal of a bisector or of the region boundary) adds its
    mass to the error bound of the cells it could belong to.
    """
    xmin, ymin, xmax, ymax = scenario.bounds
    hx, hy = (xmax - xmin) / pixels, (ymax - ymin) / pixels
    xs = xmin + hx * (np.arange(pixels) + 0.5)
    ys = ymin + hy * (np.arange(pixels) + 0.5)
    q = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
    diag = np.hypot(hx, hy)
    # signed distance to the region (<= 0 inside), from the edge lines of the convex polygon
    reg = scenario.region
    e = np.roll(reg, -1, 0) - reg
    normal = np.stack([e[:, 1], -e[:, 0]], 1) / np.hypot(*e.T)[:, None]
    outside = np.max(np.einsum("pvk,vk->pv", q[:, None, :] - reg[None], normal), axis=1)
    inside = outside <= 0
    near_edge = np.abs(outside) < diag
    inv = np.linalg.inv(scenario.Sigma) / scenario.sigma
    M, N = scenario.num_demands, scenario.num_robots
    mass = np.zeros((M, N))
    centroid = np.zeros((M, N, 2))
    bound = np.zeros((M, N))
    for j in range(M):
        idx = np.flatnonzero(scenario.membership[j])
        if idx.size == 0:
            continue
        dq = q - scenario.demand_locations[j]
        log_num = np.log(scenario.demands[j].sum()) - np.einsum("pa,ab,pb->p", dq, inv, dq)
        w = scenario.kernel_weights[j, idx]
        diff = q[:, None, :] - positions[idx][None]
        terms = np.log(w)[None] - np.einsum("pla,ab,plb->pl", diff, inv, diff)
        top = terms.max(1)
        log_phi = log_num - (top + np.log(np.exp(terms - top[:, None]).sum(1)))
        phi = np.exp(log_phi) * hx * hy
        dist = np.hypot(diff[..., 0], diff[..., 1])
        order = np.argsort(dist, axis=1)
        nearest = order[:, 0]
        ambiguous = near_edge.copy()
        if idx.size > 1:
            d_sorted = np.take_along_axis(dist, order[:, :2], 1)
            ambiguous |= (d_sorted[:, 1] - d_sorted[:, 0]) < diag
        for k, i in enumerate(idx):
            mine = inside & (nearest == k)
            mass[j, i] = phi[mine].sum()
            centroid[j, i] = (phi[mine, None] * q[mine]).sum(0) / mass[j, i]
            touch = ambiguous & (dist[:, k] <= np.min(dist, 1) + diag)
            bound[j, i] = phi[touch].sum()
    return mass, centroid, bound


@pytest.mark.parametrize("name", ["paper1", "pentagon", "no_partition_single", "sigma"])
def test_mass_and_centroid_match_raster(name):
    sc = CASES[name]
    cov = evaluate(sc, sc.positions)
    mass, centroid, bound = raster_reference(sc, sc.positions, pixels=800)
    member = sc.membership
    # Midpoint-rule error of the smooth part is O(h^2); the misassignable pixels bound the rest.
    tol_m = 2.0 * bound + 1e-4 * mass
    assert np.all(np.abs(cov.mass - mass)[member] <= tol_m[member])
    # centroid moves by at most (misassigned mass) * (cell extent) / m
    tol_c = (2.0 * bound / np.where(mass > 0, mass, 1.0)) * sc.diameter + 1e-4 * sc.diameter
    err_c = np.hypot(*(cov.centroid - centroid).transpose(2, 0, 1))
    assert np.all(err_c[member] <= tol_c[member])
    # The bound above is rigorous but loose (errors of cut pixels mostly cancel). Typical
    # agreement is much closer: the raster's own resolution error at 2000^2 is ~3e-4 (docs/accuracy.md)
    # and scales like the pixel size, so ~7.5e-4 at 800^2.
    rel = np.abs(cov.mass - mass)[member] / mass[member]
    assert np.median(rel) < 1e-3


@pytest.mark.parametrize("name", list(CASES))
def test_cost_is_eq9_from_mass_and_centroid(name):
    sc = CASES[name]
    cov = evaluate(sc, sc.positions)
    d = sc.positions[None] - cov.centroid
    expected = np.where(sc.membership, 0.5 * cov.mass * np.sum(d * d, -1), 0.0)
    np.testing.assert_allclose(cov.cost, expected, rtol=1e-14, atol=0)
    assert cov.total_cost == pytest.approx(expected.sum(), rel=1e-13)


@pytest.mark.parametrize("name", list(CASES))
def test_cells_tile_the_region(name):
    sc = CASES[name]
    cov = evaluate(sc, sc.positions)
    for j in range(sc.num_demands):
        cells = [c for c in cov.cells[j] if c is not None]
        if not cells:
            continue
        total = sum(polygon_area(c) for c in cells)
        assert total == pytest.approx(sc.area, rel=1e-9)
        # neighbour relation symmetric
        nb = cov.neighbours[j]
        assert np.array_equal(nb, nb.T)


@pytest.mark.parametrize("name", ["paper1", "paper2", "bunched", "sigma", "boundary"])
def test_default_accuracy(name):
    """Default tau: relative error of m <= 1e-6 and of c <= 1e-6 x diameter (issue acceptance)."""
    sc = CASES[name]
    cov = evaluate(sc, sc.positions)
    ref = evaluate(sc, sc.positions, tau=4.0)  # error ~1e-12 with the order-8 rule
    member = sc.membership
    rel_m = np.abs(cov.mass - ref.mass)[member] / ref.mass[member]
    err_c = np.hypot(*(cov.centroid - ref.centroid).transpose(2, 0, 1))[member]
    assert rel_m.max() <= 1e-6
    assert err_c.max() <= 1e-6 * sc.diameter


def _derivative_error(cov, ref):
    """Largest |d - d_ref| / |d_ref| over the live cells, for the three self derivatives."""
    live = ref.member & ~ref.degenerate
    worst = 0.0
    for name, axes in (("dmass_dp", -1), ("dcentroid_dp", (-2, -1)), ("dcost_dp", -1)):
        a, b = getattr(cov, name), getattr(ref, name)
        err = np.sqrt(np.sum((a - b) ** 2, axis=axes)) / np.sqrt(np.sum(b**2, axis=axes))
        worst = max(worst, float(err[live].max()))
    return worst


@pytest.mark.parametrize("name", ["paper1", "paper2", "bunched", "sigma", "hardware"])
def test_default_derivative_accuracy(name):
    """Default tau: every self derivative within 1e-6 relative of a tight run (issue 14).

    The reference (tau = 2) is within ~1e-11 of tau = 1. Measured at the default tau (degree-25
    rule sized by the gradient and the responsibilities' sharpness): <= 8.3e-8 over 42 states
    (benchmarks/accuracy_study.py, docs/accuracy.md), a 12-fold margin. paper2 (seed 5), whose
    interior and edge terms cancel 11-fold, was 2.2e-6 off with the order-10 collapsed rule.
    """
    sc = CASES[name]
    velocities = np.full((sc.num_robots, 2), 0.01)
    cov = evaluate(sc, sc.positions, velocities, derivatives=True)
    ref = evaluate(sc, sc.positions, velocities, derivatives=True, tau=2.0)
    assert _derivative_error(cov, ref) <= 1e-6


def test_robot_in_no_partition_and_single_robot_partition():
    sc = CASES["no_partition_single"]
    cov = evaluate(sc, sc.positions, derivatives=True)
    assert not cov.member[:, 2].any()
    assert np.all(cov.cost[:, 2] == 0) and np.all(cov.dcost_dp[:, 2] == 0)
    # robot 0 alone in partition 0: its cell is the whole region
    assert cov.member[0].tolist() == [True, False, False, False, False]
    assert polygon_area(cov.cells[0][0]) == pytest.approx(sc.area, rel=1e-12)
    assert not cov.neighbours[0].any()


# --- derivatives against central finite differences of evaluate itself ---------------------


def _fd(fun, x0, h=1e-4):
    """4th-order central difference of fun at x0 along each coordinate of the (n, 2) array."""

    def at(dx):
        return fun(x0 + dx)

    grads = {}
    for k in range(2):
        e = np.zeros_like(x0)
        e[..., k] = h
        grads[k] = (-at(2 * e) + 8 * at(e) - 8 * at(-e) + at(-2 * e)) / (12 * h)
    return grads


def _close(analytic, numeric, rtol=1e-6, floor=0.0):
    """|analytic - numeric| <= rtol |analytic| + floor.

    ``floor`` is 1e-6 of the derivative's natural scale (m / L for dm/dp, 1 for dc/dp,
    m L for dJ/dp, with L the region's diameter): a derivative far smaller than its natural
    scale is compared with that scale, below which the differences only see quadrature noise.
    """
    err = np.linalg.norm(np.ravel(analytic - numeric))
    scale = np.linalg.norm(np.ravel(analytic))
    assert err <= rtol * scale + floor, f"err {err:.3e} vs scale {scale:.3e}"


def _pick(sc, cov, j):
    """A member robot of partition j with a neighbour, and that neighbour and a non-neighbour."""
    idx = np.flatnonzero(cov.member[j])
    for i in idx:
        nbs = np.flatnonzero(cov.neighbours[j, i])
        if nbs.size:
            others = [l for l in idx if l != i and l not in nbs]
            return i, nbs[0], (others[0] if others else None)
    return idx[0], None, None


@pytest.mark.parametrize("name", list(CASES))
def test_position_derivatives_match_finite_differences(name):
    sc = CASES[name]
    p0 = sc.positions.copy()
    # keep perturbations inside the region: pull boundary robots in a little
    centre = sc.region.mean(0)
    p0 = centre + (p0 - centre) * (1 - 1e-3)
    cov = evaluate(sc, p0, derivatives=True, tau=TIGHT_TAU, pairwise=True)
    # The 9 m arena needs ~20x more quadrature points than the square: check one partition.
    partitions = [0] if name == "hardware" else range(sc.num_demands)
    for j in partitions:
        if not cov.member[j].any():
            continue
        i, nb, far = _pick(sc, cov, j)
        for l in [x for x in (i, nb, far) if x is not None]:

            def f(dp, l=l):
                p = p0.copy()
                p[l] += dp[0]
                c = evaluate(sc, p, tau=TIGHT_TAU)
                return np.concatenate([[c.mass[j, i]], c.centroid[j, i], [c.cost[j, i]]])

            g = _fd(f, np.zeros((1, 2)))
            dm = np.array([g[0][0], g[1][0]])
            dc = np.stack([g[0][1:3], g[1][1:3]], axis=1)
            m, L = cov.mass[j, i], sc.diameter
            _close(cov.dmass_dp_all[j, i, l], dm, floor=1e-6 * m / L)
            _close(cov.dcentroid_dp_all[j, i, l], dc, floor=1e-6)
            if l == i:
                dj = np.array([g[0][3], g[1][3]])
                _close(cov.dcost_dp[j, i], dj, floor=1e-6 * m * L)
                np.testing.assert_array_equal(cov.dmass_dp[j, i], cov.dmass_dp_all[j, i, i])


@pytest.mark.parametrize("name", ["paper1", "pentagon", "sigma", "hardware", "no_partition_single"])
@pytest.mark.parametrize("mode", ["full", "paper"])
def test_time_derivatives_match_finite_differences(name, mode):
    """d/dt along the other robots' velocities (robot i itself held still).

    "full": cells move with the robots. "paper": cells held fixed (cell_positions = p0).
    """
    sc = CASES[name]
    rng = np.random.default_rng(0)
    p0 = sc.positions.copy()
    centre = sc.region.mean(0)
    p0 = centre + (p0 - centre) * (1 - 1e-2)
    vel = rng.normal(scale=0.1, size=p0.shape)
    cov = evaluate(sc, p0, vel, derivatives=True, time_mode=mode, tau=TIGHT_TAU)
    h = 1e-4
    per_partition = 1 if name == "hardware" else 3  # the 9 m arena is ~20x costlier
    for j in range(sc.num_demands):
        for i in np.flatnonzero(cov.member[j])[:per_partition]:
            v = vel.copy()
            v[i] = 0.0

            def f(t):
                c = evaluate(sc, p0 + t * v, tau=TIGHT_TAU, cell_positions=None if mode == "full" else p0)
                return np.array([c.mass[j, i], *c.centroid[j, i], c.cost[j, i]])

            d = (-f(2 * h) + 8 * f(h) - 8 * f(-h) + f(-2 * h)) / (12 * h)
            # natural scales with |v| ~ 0.1: m |v| / L, |v|, m L |v|
            m, L, s = cov.mass[j, i], sc.diameter, 0.1
            _close(cov.dmass_dt[j, i], d[0], floor=1e-6 * m * s / L)
            _close(cov.dcentroid_dt[j, i], d[1:3], floor=1e-6 * s)
            # dJ/dt with p_i fixed is exactly d/dt of J_i^j along the motion of the others
            _close(cov.dcost_dt[j, i], d[3], floor=1e-6 * m * L * s)


def test_time_modes_differ_and_none_is_zero():
    sc = CASES["paper1"]
    vel = np.random.default_rng(1).normal(scale=0.1, size=sc.positions.shape)
    paper = evaluate(sc, sc.positions, vel, derivatives=True, time_mode="paper")
    literal = evaluate(sc, sc.positions, vel, derivatives=True, time_mode="paper", neighbours_only=True)
    full = evaluate(sc, sc.positions, vel, derivatives=True, time_mode="full")
    none = evaluate(sc, sc.positions, vel, derivatives=True, time_mode="none")
    assert np.all(none.dmass_dt == 0) and np.all(none.dcost_dt == 0)
    assert not np.allclose(paper.dcentroid_dt, full.dcentroid_dt)
    assert not np.allclose(paper.dcentroid_dt, literal.dcentroid_dt)
    # position derivatives do not depend on the time mode
    np.testing.assert_array_equal(paper.dcost_dp, none.dcost_dp)


@pytest.mark.parametrize("mode, neighbours_only", [("paper", False), ("paper", True), ("full", False)])
def test_time_derivative_is_the_sum_over_pairwise_derivatives(mode, neighbours_only):
    """Without ``pairwise`` the time derivative is integrated in one pass (the velocities folded
    into the integrand); it must equal sum_{l != i} (d/dp_l) v_l built from the pairwise arrays.
    Both use the same quadrature points, so they agree to rounding (1e-10 of each scale)."""
    sc = CASES["paper2"]
    vel = np.random.default_rng(3).normal(scale=0.1, size=sc.positions.shape)
    kw = dict(derivatives=True, time_mode=mode, neighbours_only=neighbours_only)
    fast = evaluate(sc, sc.positions, vel, **kw)
    pairs = evaluate(sc, sc.positions, vel, pairwise=True, **kw)
    assert fast.dmass_dp_all is None and fast.dcentroid_dp_all is None
    for name in ("mass", "dmass_dp", "dcentroid_dp", "dcost_dp", "dmass_dt", "dcentroid_dt", "dcost_dt"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(pairs, name), err_msg=name)
    # "full": dm/dt = sum_{l != i} dm/dp_l v_l over the partition ("paper" is checked against
    # finite differences with the domain held fixed in test_time_derivatives_match_finite_differences)
    if mode == "full":
        sources = ~np.eye(sc.num_robots, dtype=bool)[None] & pairs.member[:, None, :]
        dm, dc = pairs.dmass_dp_all, pairs.dcentroid_dp_all
        expect_m = np.einsum("jilk,lk->ji", np.where(sources[..., None], dm, 0.0), vel)
        expect_c = np.einsum("jilab,lb->jia", np.where(sources[..., None, None], dc, 0.0), vel)
        scale_m = np.abs(dm).max(axis=(2, 3)) * 0.1 + 1e-300
        assert np.all(np.abs(fast.dmass_dt - expect_m) <= 1e-10 * scale_m)
        np.testing.assert_allclose(fast.dcentroid_dt, expect_c, rtol=0, atol=1e-10 * np.abs(dc).max())


def test_zero_velocity_gives_zero_time_derivative():
    sc = CASES["paper2"]
    cov = evaluate(sc, sc.positions, None, derivatives=True, time_mode="full")
    assert np.all(cov.dmass_dt == 0) and np.all(cov.dcentroid_dt == 0)


def test_hardware_arena_finite_and_huge_masses_are_real():
    """On a 9 m arena log phi spans hundreds of nats: no overflow, no 0/0."""
    sc = scenarios.hardware(1)
    cov = evaluate(sc, sc.positions, derivatives=True)
    for name in ("mass", "centroid", "cost", "dmass_dp", "dcentroid_dp", "dcost_dp"):
        assert np.all(np.isfinite(getattr(cov, name))), name
    assert cov.mass.max() > 1e40  # the robots start far from both demands: density is enormous there
    assert np.all(sc.contains(cov.centroid.reshape(-1, 2)))


def test_compiled_exp_matches_numpy():
    """The kernel loop's vectorisable exp (supply_env.maths._compiled.loops): ~3e-14 relative where the terms
    of a log-sum-exp matter (within 10 nats of the largest), far below the quadrature's error;
    looser but still < 1e-10 down to -80, below which it floors (terms < 2e-35 of the largest)."""
    from supply_env.maths._compiled import loops

    x = np.concatenate([-np.logspace(-12, 1, 2000), np.linspace(-80.0, -10.0, 2000)])
    approx = np.array([loops._exp_nonpositive(v) for v in x])
    rel = np.abs(approx - np.exp(x)) / np.exp(x)
    assert rel[np.abs(x) <= 10.0].max() < 5e-14
    assert rel.max() < 1e-10
    assert loops._exp_nonpositive(0.0) == 1.0
    assert 0.0 < loops._exp_nonpositive(-1e4) <= np.exp(-80.0) * (1 + 1e-10)


def test_pairwise_needs_derivatives():
    sc = CASES["paper1"]
    with pytest.raises(ValueError, match="pairwise=True needs derivatives=True"):
        evaluate(sc, sc.positions, pairwise=True)
    with pytest.raises(TypeError, match="pairwise must be a bool"):
        evaluate(sc, sc.positions, derivatives=True, pairwise="yes")


@pytest.mark.parametrize("name", ["paper1", "no_partition_single", "hardware"])
def test_log_mass_and_log_cost_are_the_logs(name):
    """log_mass, log_cost carry the same values in log space (-inf exactly where they are 0)."""
    sc = CASES[name]
    cov = evaluate(sc, sc.positions)
    live = cov.mass > 0
    np.testing.assert_allclose(cov.log_mass[live], np.log(cov.mass[live]), rtol=0, atol=1e-12)
    assert np.all(np.isneginf(cov.log_mass[~live]))
    positive = cov.cost > 0
    np.testing.assert_allclose(cov.log_cost[positive], np.log(cov.cost[positive]), rtol=0, atol=1e-12)
    assert np.all(np.isneginf(cov.log_cost[~positive]))


def test_evaluate_keeps_no_scenario_alive_beyond_a_bounded_cache():
    """`evaluate` packs a one-copy batch per scenario and reuses it; the cache must not keep
    every scenario ever evaluated (an env draws a new one at each reset)."""
    import gc
    import weakref

    from supply_env.maths import coverage as engine

    refs = []
    for seed in range(engine._ONE_COPY_SIZE + 10):
        sc = scenarios.paper(1, seed=seed)
        engine.evaluate(sc, sc.positions)
        refs.append(weakref.ref(sc))
    del sc
    gc.collect()
    alive = sum(r() is not None for r in refs)
    assert alive <= engine._ONE_COPY_SIZE
    assert refs[0]() is None  # the oldest is gone
