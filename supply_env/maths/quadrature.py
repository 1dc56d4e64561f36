"""Quadrature on convex cells and their edges, adaptive to the density (docs/maths.md §6).

Area integrals: each fan triangle of a cell is split into ``n^2`` congruent sub-triangles,
``n = ceil(B h / piece_nats(tau))`` (``h`` its longest side, ``B`` the larger of the local
gradient bound and the responsibilities' sharpness; `supply_env.maths._compiled.loops.subdivisions`),
each carrying `area_rule`, or fewer sub-triangles of `wide_rule` where that takes fewer points.
Edge integrals: `segment_rule` with ``EDGE_PIECES x EDGE_ORDER`` points on each sub-segment.
The compiled loops lay the points out; this module supplies the rules and sizes.

``tau`` is the one accuracy parameter: smaller is more accurate and slower (points grow like
``1 / tau^2``); docs/accuracy.md has the measured trade-off and the choice of each constant.
"""

from __future__ import annotations

from functools import cache, lru_cache

import numpy as np
from scipy.special import roots_jacobi, roots_legendre

from supply_env.maths._compiled import triangle_rule as _triangle_rule

__all__ = [
    "EVALUATE_TAU",
    "AREA_DEGREE",
    "WIDE_DEGREE",
    "PIECE_NATS_PER_TAU",
    "EDGE_ORDER",
    "EDGE_PIECES",
    "piece_nats",
    "wide_piece_nats",
    "WIDE_SPAN_FACTOR",
    "triangle_rule",
    "area_rule",
    "wide_rule",
    "collapsed_gauss_rule",
    "subtriangles",
    "segment_rule",
]

#: Default accuracy of `coverage.evaluate`: sub-triangles of ``piece_nats(12) = 18`` nats.
EVALUATE_TAU = 12.0

#: Polynomial degree of the area rule on each sub-triangle (`triangle_rule`, 120 points).
AREA_DEGREE = _triangle_rule.DEGREE

#: Polynomial degree of `wide_rule` (159 points).
WIDE_DEGREE = _triangle_rule.WIDE_DEGREE

#: How many times `piece_nats` one sub-triangle of `wide_rule` spans (docs/accuracy.md).
WIDE_SPAN_FACTOR = 1.25

#: Nats of log phi (or of the responsibilities' sharpness) per sub-triangle, per unit of tau.
PIECE_NATS_PER_TAU = 1.5

#: Gauss-Legendre points per edge piece (degree 23).
EDGE_ORDER = 12

#: Edge pieces per edge sub-segment of ``piece_nats(tau)`` nats.
EDGE_PIECES = 2


def wide_piece_nats(tau: float) -> float:
    """Nats of log phi (or of the sharpness) per sub-triangle of `wide_rule`: ``WIDE_SPAN_FACTOR`` x `piece_nats`."""
    return WIDE_SPAN_FACTOR * piece_nats(tau)


def piece_nats(tau: float) -> float:
    """Largest change (nats) of log phi, or of the responsibilities, across one sub-triangle
    (and edge sub-segment) at accuracy tau: ``PIECE_NATS_PER_TAU * tau``."""
    return PIECE_NATS_PER_TAU * float(tau)


@cache
def collapsed_gauss_rule(order: int) -> tuple[np.ndarray, np.ndarray]:
    """The collapsed (Duffy) Gauss rule of ``order^2`` points on the reference triangle (0, 0),
    (1, 0), (0, 1): read-only (points, weights), weights summing to 1/2 (for the comparisons of
    ``benchmarks/accuracy_study.py``).

    ``(u, v) = (s (1 - t), t)``; Gauss-Legendre in s, Gauss-Jacobi with weight (1 - t) in t
    (absorbing the Jacobian), so the rule is exact to total degree 2*order - 1.
    """
    xs, ws = roots_legendre(int(order))
    xt, wt = roots_jacobi(int(order), 1.0, 0.0)  # weight (1 - x) on [-1, 1]
    s, t = (xs + 1.0) / 2.0, (xt + 1.0) / 2.0
    w_s, w_t = ws / 2.0, wt / 4.0  # int_0^1 f(t) (1 - t) dt = 1/4 sum wt f
    S, T = np.meshgrid(s, t, indexing="ij")
    W = np.outer(w_s, w_t)
    points, weights = np.stack([S * (1.0 - T), T], axis=-1).reshape(-1, 2), W.reshape(-1)
    points.setflags(write=False)
    weights.setflags(write=False)
    return points, weights


def triangle_rule() -> tuple[np.ndarray, np.ndarray]:
    """The area rule of one sub-triangle, on the reference triangle (0, 0), (1, 0), (0, 1).

    Xiao-Gimbutas, degree `AREA_DEGREE` = 25: read-only (points (120, 2), weights (120,)),
    weights positive and summing to 1/2 (the area). The sub-triangles themselves are laid
    out by `loops.area_moments` (and `subtriangles`).
    """
    return _triangle_rule.RULE[:, :2], _triangle_rule.RULE[:, 2]


def area_rule() -> np.ndarray:
    """`triangle_rule` as the (R, 3) rows u, v, weight that `loops.area_moments` takes."""
    return _triangle_rule.RULE


def wide_rule() -> np.ndarray:
    """The degree-29 rule (`WIDE_DEGREE`, 159 points), as `area_rule`: the rule of the fan
    triangles it carries more cheaply than ``n >= 2`` sub-triangles per side of `area_rule`
    (one sub-triangle of it spans `wide_piece_nats`; `loops.subdivisions`)."""
    return _triangle_rule.WIDE_RULE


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
