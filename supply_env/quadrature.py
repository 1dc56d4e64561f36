"""Quadrature on convex cells and their edges, adaptive to the density's gradient (docs/maths.md §6).

Area integrals: each convex cell is triangulated as a fan, and each triangle is split into
``n^2`` congruent sub-triangles with ``n = ceil(G * diam / tau)``, where ``G`` bounds
``|grad log phi|`` on that triangle (`density.local_gradient_bound`; so log phi changes by at
most ``tau`` across one sub-triangle); the points themselves are laid out on the fly by
the compiled loop `supply_env._kernels.area_moments` (this module supplies the rules). Each
sub-triangle gets a collapsed (Duffy) Gauss rule of ``order^2`` points, exact for polynomials
of degree ``2 * order - 1``.

Edge integrals: Gauss-Legendre with ``EDGE_ORDER`` points on each of ``ceil(G * len / tau)``
sub-segments.

``tau`` is the one accuracy parameter: smaller is more accurate and slower (points grow like
``1 / tau^2``). See `DEFAULT_TAU` for the measured trade-off.
"""

from __future__ import annotations

from functools import cache, lru_cache

import numpy as np
from scipy.special import roots_jacobi, roots_legendre

__all__ = ["DEFAULT_TAU", "AREA_ORDER", "EDGE_ORDER", "triangle_rule", "subtriangles", "segment_rule"]

#: Default accuracy: largest change of log-density across one quadrature sub-triangle.
#: Measured by ``benchmarks/bench_coverage.py`` on the paper's scenarios (docs/accuracy.md).
DEFAULT_TAU = 10.0

#: Collapsed Gauss order on each sub-triangle (order^2 points, degree 2*order - 1).
AREA_ORDER = 8

#: Gauss-Legendre points per edge sub-segment.
EDGE_ORDER = 6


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
    weights = W.reshape(-1)
    points.setflags(write=False)
    weights.setflags(write=False)
    return points, weights


def triangle_rule(order: int = AREA_ORDER) -> tuple[np.ndarray, np.ndarray]:
    """The collapsed Gauss rule on the reference triangle (0,0), (1,0), (0,1), read-only.

    Returns (points (order^2, 2), weights) with weights summing to 1/2 (the area). The
    compiled loop (`supply_env._kernels.area_moments`) maps it onto every sub-triangle of
    `subtriangles` itself.
    """
    return _duffy_rule(order)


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


@cache
def segment_rule(order: int = EDGE_ORDER) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre rule on [0, 1]: (nodes, weights), read-only; weights sum to 1. The
    compiled loop (`supply_env._kernels.edge_moments`) maps it onto every sub-segment."""
    x, w = roots_legendre(order)
    nodes = (x + 1.0) / 2.0
    weights = w / 2.0
    nodes.setflags(write=False)
    weights.setflags(write=False)
    return nodes, weights
