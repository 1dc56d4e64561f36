"""Quadrature on convex cells and their edges, adaptive to the density's gradient (docs/maths.md §6).

Area integrals: each convex cell is triangulated as a fan, and each triangle is split into
``n^2`` congruent sub-triangles with ``n = ceil(G * diam / piece_nats(tau))``, where ``G``
bounds ``|grad log phi|`` on that triangle (`density.local_gradient_bound`; so log phi changes
by at most ``piece_nats(tau) = tau * AREA_ORDER / TAU_ORDER`` across one sub-triangle); the
points themselves are laid out on the fly by the compiled loop
`supply_env._kernels.area_moments` (this module supplies the rules). Each sub-triangle gets a
collapsed (Duffy) Gauss rule of ``order^2`` points, exact for polynomials of degree
``2 * order - 1``.

``tau`` counts nats of log phi per ``TAU_ORDER = 8`` nodes along a sub-triangle's side, so the
points per unit of log phi -- the cost -- depend on ``tau`` alone, whatever the order: the
order-10 rule spans 1.25 tau nats per sub-triangle with as many points per nat as the order-8
rule on tau nats. For an integrand like ``exp(c x)`` across ``c`` nats the Gauss remainder
falls like ``c^(2 order + 1) (order!)^4 / ((2 order + 1) ((2 order)!)^3)``, so at equal points
the higher order wins (order 8 on 10 nats: ~2e-6; order 10 on 12.5 nats: ~6e-8); the
derivatives need it (their interior and edge terms cancel up to 20-fold, docs/accuracy.md).

Edge integrals: Gauss-Legendre with ``EDGE_PIECES x EDGE_ORDER`` points on each of
``ceil(G * len / piece_nats(tau))`` sub-segments. The edges carry only the derivatives (Reynolds transport, docs/maths.md §5), yet they
set their accuracy: the shared-edge terms and the interior terms of ``dm/dp_i`` cancel to a
few percent, so the edges need a far smaller relative error than the masses. With
``order`` points a sub-segment across which log phi changes by ``c`` nats has relative
error ~ ``(order!)^4 / ((2 order + 1) ((2 order)!)^3) c^(2 order + 1)``: 2e-3 for 6 points
on 10 nats (what the derivatives showed before), 1e-13 for 12 points on 10 nats. Edge points
are ~1-2 % of the area points, so the higher order is nearly free.

``tau`` is the one accuracy parameter: smaller is more accurate and slower (points grow like
``1 / tau^2``). See `DEFAULT_TAU` for the measured trade-off.
"""

from __future__ import annotations

from functools import cache, lru_cache

import numpy as np
from scipy.special import roots_jacobi, roots_legendre

__all__ = [
    "DEFAULT_TAU",
    "AREA_ORDER",
    "TAU_ORDER",
    "EDGE_ORDER",
    "EDGE_PIECES",
    "piece_nats",
    "triangle_rule",
    "subtriangles",
    "segment_rule",
]

#: Default accuracy: nats of log-density per TAU_ORDER nodes along a sub-triangle's side.
#: Measured by ``benchmarks/accuracy_study.py`` and ``bench_coverage.py`` (docs/accuracy.md).
DEFAULT_TAU = 10.0

#: Collapsed Gauss order on each sub-triangle (order^2 points, degree 2*order - 1); 10 since the
#: derivative study (docs/accuracy.md), 8 before.
AREA_ORDER = 10

#: The order ``tau`` is counted in: a sub-triangle spans ``tau * AREA_ORDER / TAU_ORDER`` nats.
TAU_ORDER = 8

#: Gauss-Legendre points per edge piece (degree 23; see the module docstring and
#: ``benchmarks/accuracy_study.py``).
EDGE_ORDER = 12

#: Edge pieces per edge sub-segment of ``piece_nats(tau)`` nats.
EDGE_PIECES = 2


def piece_nats(tau: float, order: int | None = None) -> float:
    """Largest change of log phi across one sub-triangle (and edge sub-segment) at accuracy tau.

    ``tau * order / TAU_ORDER`` with ``order = AREA_ORDER`` by default: as many points per nat
    of log phi as ``TAU_ORDER`` nodes per ``tau`` nats (module docstring).
    """
    return float(tau) * (AREA_ORDER if order is None else order) / TAU_ORDER


@cache
def _duffy_rule(order: int) -> tuple[np.ndarray, np.ndarray]:
    """Collapsed Gauss rule on the reference triangle (0,0), (1,0), (0,1): (points, weights).

    ``(u, v) = (s (1 - t), t)``; Gauss-Legendre in s, Gauss-Jacobi with weight (1 - t) in t
    (absorbing the Jacobian), so the rule is exact to total degree 2*order - 1. Weights sum to 1/2.
    """
    xs, ws = roots_legendre(order)
    xt, wt = roots_jacobi(order, 1.0, 0.0)  # weight (1 - x) on [-1, 1]
    s, t = (xs + 1.0) / 2.0, (xt + 1.0) / 2.0
    w_s, w_t = ws / 2.0, wt / 4.0  # int_0^1 f(t) (1 - t) dt = 1/4 sum wt f
    S, T = np.meshgrid(s, t, indexing="ij")
    W = np.outer(w_s, w_t)
    points = np.stack([S * (1.0 - T), T], axis=-1).reshape(-1, 2)
    return points, W.reshape(-1)


@lru_cache(maxsize=256)
def triangle_rule(order: int = AREA_ORDER) -> tuple[np.ndarray, np.ndarray]:
    """The collapsed Gauss rule of one sub-triangle, on the reference triangle.

    Returns read-only (points (order^2, 2), weights) with weights summing to 1/2 (the area).
    The sub-triangles themselves are laid out by `_kernels.area_moments` (and `subtriangles`).
    """
    base_pts, base_w = _duffy_rule(order)
    pts, w = np.array(base_pts, dtype=np.float64), np.array(base_w, dtype=np.float64)
    pts.setflags(write=False)
    w.setflags(write=False)
    return pts, w


@lru_cache(maxsize=64)
def subtriangles(n: int) -> np.ndarray:
    """The n^2 congruent sub-triangles of the reference triangle: (n^2, 3, 2) corners (CCW)."""
    corners = []
    for a in range(n):
        for b in range(n - a):
            corners.append(((a, b), (a + 1, b), (a, b + 1)))  # upward
            if a + b <= n - 2:
                corners.append(((a + 1, b), (a + 1, b + 1), (a, b + 1)))  # downward
    c = np.array(corners, dtype=np.float64) / n
    c.setflags(write=False)
    return c


@lru_cache(maxsize=256)
def segment_rule(n: int, order: int = EDGE_ORDER) -> tuple[np.ndarray, np.ndarray]:
    """Composite Gauss-Legendre rule on [0, 1] with n sub-segments: (nodes, weights)."""
    x, w = roots_legendre(order)
    nodes = ((np.arange(n)[:, None] + (x[None, :] + 1.0) / 2.0) / n).reshape(-1)
    weights = np.broadcast_to(w / (2.0 * n), (n, order)).reshape(-1).copy()
    nodes.setflags(write=False)
    weights.setflags(write=False)
    return nodes, weights
