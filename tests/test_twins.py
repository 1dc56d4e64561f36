"""Numpy and compiled twins agree: each formula that exists twice is pinned here.

`supply_env.maths.coverage` uses numpy versions of three pieces of maths to prune and split large
arenas, and the compiled loops of `supply_env.maths._compiled.loops` use their own copies at every
quadrature point:

* the log-density of eqs. (6)-(8), `density.log_density` vs `loops._kernel_block`
  (which also gives the responsibilities ``r_l``);
* the local bound on ``|grad log phi|``, `density.local_gradient_bound` vs
  `loops._piece_bound`;
* the layout of a triangle's ``n^2`` sub-triangles, `quadrature.subtriangles` (with the rule of
  `quadrature.triangle_rule`) vs the loop inside `loops.area_moments`.

Each pair is compared on seeded random inputs (densities from smooth to sharp, regions of 2 to
8 m); the tolerances come from the arithmetic (see each test), so a changed formula or layout
in either copy fails here.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import softmax

from supply_env.maths import density, quadrature
from supply_env.maths._compiled import loops

EPS = np.finfo(np.float64).eps
DRAWS = 60


def _random_density(rng: np.random.Generator, half_width: float):
    """A random partition: A = Sigma^-1 / sigma (SPD), mu, sites, weights, and `affine_terms`."""
    sigma = rng.uniform(0.05, 1.0)
    rotation = rng.uniform(0, np.pi)
    c, s = np.cos(rotation), np.sin(rotation)
    basis = np.array([[c, -s], [s, c]])
    cov = basis @ np.diag(rng.uniform(0.3, 3.0, 2)) @ basis.T
    precision = np.linalg.inv(cov) / sigma
    n = int(rng.integers(1, 12))
    mu = rng.uniform(-half_width, half_width, 2)
    sites = rng.uniform(-half_width, half_width, (n, 2))
    weights = rng.uniform(0.1, 50.0, n)
    base, kernels = density.affine_terms(precision, mu, rng.uniform(1.0, 200.0), sites, weights)
    return precision, mu, sites, base, kernels


def _scale(points, base, kernels):
    """Magnitude of the affine terms summed at each point (sets the rounding error)."""
    x, y = np.abs(points[:, 0]), np.abs(points[:, 1])
    b = np.abs(base[0]) * x + np.abs(base[1]) * y + np.abs(base[2])
    k = np.abs(kernels[0])[:, None] * x + np.abs(kernels[1])[:, None] * y + np.abs(kernels[2])[:, None]
    return b + k.max(axis=0)


@pytest.mark.parametrize("half_width", [1.0, 4.0])
def test_log_density_and_responsibilities_agree_with_the_kernel_block(half_width):
    """Both compute ``b(q) - max_l y_l - log sum_l exp(y_l - max)``. They differ by the rounding
    of the affine terms (a few ulp of their magnitude; numba may reorder them under fastmath)
    and by the compiled exp (relative error < 6e-14 where a term matters, see
    test_coverage.py::test_compiled_exp_matches_numpy), which moves ``log total`` by < 1e-13."""
    rng = np.random.default_rng(20260)
    for _ in range(DRAWS):
        _, _, _, base, kernels = _random_density(rng, half_width)
        points = rng.uniform(-half_width, half_width, (257, 2))
        n_k, n_p = kernels.shape[1], len(points)
        resp, total, log_bound = np.empty((n_k, n_p)), np.empty(n_p), np.empty(n_p)
        loops._kernel_block(points[:, 0].copy(), points[:, 1].copy(), kernels, base, resp, total, log_bound)
        compiled = log_bound - np.log(total)
        tolerance = 1e-13 + 16 * EPS * _scale(points, base, kernels)
        np.testing.assert_array_less(np.abs(compiled - density.log_density(points, base, kernels)), tolerance)
        # r_l = softmax_l y_l(q), computed independently; |dr| <= r |d(y - logsumexp)| <= 2 tolerance
        y = kernels[0][:, None] * points[:, 0] + kernels[1][:, None] * points[:, 1] + kernels[2][:, None]
        error = np.abs(resp / total - softmax(y, axis=0))
        np.testing.assert_array_less(error, np.broadcast_to(2 * tolerance + 1e-15, error.shape))


@pytest.mark.parametrize("half_width", [1.0, 8.0])
def test_local_gradient_bound_agrees_with_the_compiled_piece_bound(half_width):
    """Same rule in both: the reference robot is the best at the corners' mean, robot l counts
    when ``max_corners (y_l - y_ref) >= -RELEVANCE_NATS``, the bound is ``2 ||A|| max |mu - p_l|``
    over the robots that count. Both sum the same terms in the same order, so only a gap within
    rounding of the threshold could differ; random inputs never hit one."""
    rng = np.random.default_rng(20261)
    for _ in range(DRAWS):
        precision, mu, sites, _, kernels = _random_density(rng, half_width)
        norm = float(np.linalg.norm(precision, 2))
        for k in (2, 3):  # segments (edges) and triangles
            corners = rng.uniform(-half_width, half_width, (40, k, 2))
            numpy_bound = density.local_gradient_bound(corners, kernels, norm, mu, sites)
            reach = np.hypot(*(sites - mu).T)
            part = loops.PartitionDensity(np.zeros(3), kernels, sites, reach, norm, 2.0 * precision)
            compiled = [
                loops._piece_bound(c[:, 0].copy(), c[:, 1].copy(), part, density.RELEVANCE_NATS) for c in corners
            ]
            np.testing.assert_allclose(compiled, numpy_bound, rtol=1e-14, atol=0)
            # and the bound is one: |grad log phi| = |2 A (mu - sum_l r_l p_l)| at the corners
            for c, bound in zip(corners, numpy_bound):
                y = kernels[0][:, None] * c[:, 0] + kernels[1][:, None] * c[:, 1] + kernels[2][:, None]
                mean_site = softmax(y, axis=0).T @ sites  # (k, 2)
                grad = 2.0 * (mu - mean_site) @ precision
                assert np.all(np.hypot(*grad.T) <= bound * (1 + 1e-9) + 1e-12)


def _numpy_moments(triangle, n, rule, base, kernels, shift):
    """sum w phi exp(-shift) [1, x, y] over the n^2 sub-triangles of `quadrature.subtriangles`,
    each carrying ``rule`` (u, v, weight), mapped onto ``triangle`` (3, 2)."""
    sub = quadrature.subtriangles(n)  # (n^2, 3, 2) in reference coordinates
    uv = (
        sub[:, :1, :] + rule[None, :, :1] * (sub[:, 1:2] - sub[:, :1]) + rule[None, :, 1:2] * (sub[:, 2:3] - sub[:, :1])
    )
    uv = uv.reshape(-1, 2)
    a, e1, e2 = triangle[0], triangle[1] - triangle[0], triangle[2] - triangle[0]
    points = a + uv[:, :1] * e1 + uv[:, 1:] * e2
    area2 = e1[0] * e2[1] - e1[1] * e2[0]
    weights = np.tile(rule[:, 2], len(sub)) * area2 / (n * n)
    omega = weights * np.exp(density.log_density(points, base, kernels) - shift)
    return np.array([omega.sum(), omega @ points[:, 0], omega @ points[:, 1]]), len(points)


def test_area_moments_lay_out_the_same_sub_triangles_as_quadrature():
    """`loops.area_moments` places its sub-triangles in the loop; the numpy layout
    (`quadrature.subtriangles`) is what the pruning of large arenas splits with. The same points
    and weights give moments that agree to summation rounding and the compiled exp (1e-11
    relative here). The triangles are sized as `coverage` sizes them at the environment's
    ``tau = 16`` (``n = ceil(G h / tau)``), where the quadrature error is ~1e-7: any other
    layout of the same rule would differ by that much, so the test sees a wrong layout. The
    area rule is symmetric (any vertex order of a sub-triangle gives the same points), so the
    check that a wrong layout shows uses the asymmetric collapsed Gauss rule and its mirror
    image ``u <-> v``; both rules go through the same loop."""
    rng = np.random.default_rng(20262)
    collapsed = np.column_stack(quadrature.collapsed_gauss_rule(10))
    rules = (collapsed, np.column_stack(quadrature.triangle_rule()))  # even draws, odd draws
    mirrored = collapsed[:, [1, 0, 2]]
    unused = quadrature.wide_rule()
    layout_gap = 0.0
    for draw in range(DRAWS // 2):
        rule = rules[draw % 2]
        precision, mu, sites, base, kernels = _random_density(rng, 2.0)
        triangle = rng.uniform(-2.0, 2.0, (3, 2))
        e1, e2 = triangle[1] - triangle[0], triangle[2] - triangle[0]
        if e1[0] * e2[1] - e1[1] * e2[0] < 0:  # the loop skips clockwise triangles; coverage makes none
            triangle = triangle[[0, 2, 1]]
        bound = density.local_gradient_bound(triangle[None], kernels, float(np.linalg.norm(precision, 2)), mu, sites)
        longest = np.max(np.hypot(*(triangle - np.roll(triangle, 1, axis=0)).T))
        n = int(min(np.ceil(bound[0] * longest / 16.0), 40))
        n_k = kernels.shape[1]
        wide = draw % 4 >= 2  # every other pair of draws goes through the wide rule's branch
        shift, moments, *_, num_points = loops.area_moments(
            triangle[None],
            np.zeros(1, np.int64),
            np.array([n], np.int64),
            np.array([wide]),
            1,
            unused if wide else rule,
            rule if wide else unused,
            base,
            kernels,
            np.zeros((n_k, 2)),
            np.zeros((n_k, 2)),
            np.zeros((1, n_k), np.bool_),
            False,
            False,
        )
        reference, count = _numpy_moments(triangle, n, rule, base, kernels, shift[0])
        assert num_points[0] == count
        np.testing.assert_allclose(moments[0], reference, rtol=1e-11, atol=1e-11 * abs(reference[0]))
        if draw % 2:
            continue  # the symmetric rule: its mirror image is itself
        other, _ = _numpy_moments(triangle, n, mirrored, base, kernels, shift[0])
        layout_gap = max(layout_gap, np.max(np.abs(other - reference)) / abs(reference[0]))
    assert layout_gap > 1e-9
