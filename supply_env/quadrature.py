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
    return points, W.reshape(-1)


@lru_cache(maxsize=256)
def triangle_rule(n: int, order: int = AREA_ORDER) -> tuple[np.ndarray, np.ndarray]:
    """Composite rule on the reference triangle split into n^2 sub-triangles.

    Returns (points (n^2 order^2, 2), weights) with weights summing to 1/2 (the area).
    """
    base_pts, base_w = _duffy_rule(order)
    c = subtriangles(n)
    v0, e1, e2 = c[:, 0], c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
    pts = v0[:, None, :] + base_pts[None, :, :1] * e1[:, None, :] + base_pts[None, :, 1:] * e2[:, None, :]
    w = np.broadcast_to(base_w / (n * n), (len(c), len(base_w)))
    pts = pts.reshape(-1, 2)
    w = np.ascontiguousarray(w).reshape(-1)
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
