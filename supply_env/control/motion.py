"""Single-integrator motion inside a convex region (eq. 4): the step every simulator and env takes."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from supply_env.problem.scenario import Scenario, outward_normals
from supply_env.utils.validation import planar_points

__all__ = [
    "BOUNDARY_MARGIN",
    "keep_inside",
    "keep_inside_batch",
    "project_to_region",
    "step_positions",
    "step_positions_batch",
]


#: Robots are kept this far inside the region (relative to its diameter) when a step is
#: projected back, so no robot sits exactly on the boundary, where its cell's edges along the
#: wall degenerate (docs/maths.md §4, §9).
BOUNDARY_MARGIN = 1e-6


def _inset_polygon(region: np.ndarray, margin: float) -> np.ndarray:
    """Vertices of the CCW convex ``region`` with every edge moved inwards by ``margin``."""
    inward = -outward_normals(region)
    # Vertex k moves to the intersection of shifted edges k-1 and k: the offset d with
    # d . n_{k-1} = d . n_k = margin is margin (n_{k-1} + n_k) / (1 + n_{k-1} . n_k), exact
    # also for parallel edges (a vertex in the middle of a straight side).
    prev = np.roll(inward, 1, axis=0)
    cos_turn = np.einsum("vk,vk->v", prev, inward)  # > -1 for a convex polygon
    return region + margin * (prev + inward) / (1.0 + cos_turn)[:, None]


def project_to_region(region: np.ndarray, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Euclidean projection of (P, 2) points onto a CCW convex polygon shrunk by ``margin``.

    Points already inside are returned unchanged (bit for bit); the others move to the
    closest point of the (shrunk) polygon's boundary.
    """
    points = np.asarray(points, dtype=np.float64)
    poly = _inset_polygon(region, margin) if margin > 0 else np.asarray(region, dtype=np.float64)
    inside, rel, edges = _inside(poly, points, strict=False)
    if np.all(inside):
        return points.copy()
    # closest point on each edge segment, then the nearest of them
    t = np.clip(np.einsum("pvk,vk->pv", rel, edges) / np.einsum("vk,vk->v", edges, edges), 0.0, 1.0)
    closest = poly[None] + t[..., None] * edges[None]
    dist = np.einsum("pvk,pvk->pv", closest - points[:, None], closest - points[:, None])
    nearest = closest[np.arange(len(points)), np.argmin(dist, axis=1)]
    return np.where(inside[:, None], points, nearest)


def step_positions(scenario: Scenario, positions, velocities) -> np.ndarray:
    """One single-integrator step (eq. 4): ``p + dt u``, kept inside the region.

    A robot whose new point ``p + dt u`` is not strictly inside the region is projected onto
    the region shrunk by ``BOUNDARY_MARGIN * diameter`` (the closest admissible point, so it
    slides along the wall instead of stopping). All other robots move exactly to ``p + dt u``.
    To reproduce `simulate` bit for bit, feed ``(new - old) / scenario.dt`` back as the previous
    velocities.

    Args:
        scenario: supplies the region and ``dt``.
        positions: (N, 2) current positions.
        velocities: (N, 2) commanded velocities.

    Returns:
        (N, 2) new positions.
    """
    positions = planar_points("positions", positions, scenario.num_robots)
    velocities = planar_points("velocities", velocities, scenario.num_robots)
    return keep_inside(scenario, positions + scenario.dt * velocities)


def step_positions_batch(
    regions: Sequence[Scenario], positions: np.ndarray, velocities: np.ndarray, dt: np.ndarray, present: np.ndarray
) -> np.ndarray:
    """`step_positions` of every copy, bit for bit: ``p + dt u`` for positions and velocities
    (E, N, 2) and steps ``dt`` (E,), kept inside copy e's region (``regions`` and the (E, N)
    mask ``present`` as for `keep_inside_batch`); absent slots 0."""
    return keep_inside_batch(regions, positions + dt[:, None, None] * velocities, present)


def keep_inside_batch(regions: Sequence[Scenario], proposed: np.ndarray, present: np.ndarray) -> np.ndarray:
    """`keep_inside` of every copy's present points (E, N, 2), absent slots 0: one call per distinct
    `Scenario` object of ``regions`` (copy e's region), so pass one object per distinct region."""
    moved = proposed.copy()
    moved[~present] = 0.0
    keys = np.array([id(sc) for sc in regions])
    for first in np.unique(keys, return_index=True)[1]:
        rows = present & (keys == keys[first])[:, None]
        moved[rows] = keep_inside(regions[first], proposed[rows])
    return moved


def keep_inside(scenario: Scenario, proposed: np.ndarray) -> np.ndarray:
    """``proposed`` (N, 2) with every point not strictly inside moved onto the inset region."""
    margin = BOUNDARY_MARGIN * scenario.diameter
    outside = ~_inside(scenario.region, proposed, strict=True)[0]
    if not np.any(outside):
        return proposed
    moved = proposed.copy()
    moved[outside] = project_to_region(scenario.region, proposed[outside], margin)
    return moved


def _inside(region: np.ndarray, points: np.ndarray, *, strict: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P,) points left of every edge of the CCW ``region`` (strictly, or on an edge too), with
    the points relative to each vertex (P, V, 2) and the edges (V, 2)."""
    edges = np.roll(region, -1, axis=0) - region
    rel = points[:, None, :] - region[None]
    cross = edges[None, :, 0] * rel[..., 1] - edges[None, :, 1] * rel[..., 0]
    return np.all(cross > 0.0 if strict else cross >= 0.0, axis=1), rel, edges
