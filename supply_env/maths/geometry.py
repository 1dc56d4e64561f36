"""Exact Voronoi cells per partition, clipped to the convex region, with tagged edges (eq. 1).

Every edge is tagged with the robot on its other side, or `BOUNDARY` on the region's boundary;
the tags give the neighbour sets N_i^j and the shared edges e_il that the derivatives
(Reynolds transport) integrate over. The clipping is compiled
(`supply_env.maths._compiled.loops.voronoi`, which the engine calls directly); `voronoi_cells`
wraps its output in `Cell` objects.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from supply_env.maths._compiled import loops

__all__ = ["BOUNDARY", "Cell", "voronoi_cells", "voronoi_tolerances", "polygon_area"]

#: Edge tag of an edge lying on the region's boundary.
BOUNDARY = -1

# Two robots closer than this (relative to the region's diameter) count as coincident.
_COINCIDENT_RTOL = 1e-12
# Points this close to a bisector (relative to the diameter, per unit distance between the
# robots once that exceeds 1) count as on it; vertices this close are merged.
_HALF_PLANE_RTOL = 1e-13
_DUPLICATE_RTOL = 1e-12


@dataclass(frozen=True)
class Cell:
    """The Voronoi cell of one robot in one partition.

    Attributes:
        robot: global index of the robot (the cell's site).
        vertices: (V, 2) counter-clockwise polygon; V = 0 for an empty cell.
        tags: (V,) int; edge k runs from vertex k to vertex k+1 and borders robot
            ``tags[k]`` (a global index), or the region boundary when ``tags[k] == BOUNDARY``.
        degenerate: True when the site coincides with another robot of its partition; the
            tie is broken by a bisector in a fixed direction (see `voronoi_cells`) and the
            position derivatives are undefined.
    """

    robot: int
    vertices: np.ndarray
    tags: np.ndarray
    degenerate: bool = False


def polygon_area(vertices: np.ndarray) -> float:
    """Signed area of a polygon (positive when counter-clockwise)."""
    if len(vertices) < 3:
        return 0.0
    rel = np.asarray(vertices, dtype=np.float64) - vertices[0]  # no cancellation far from 0
    x, y = rel[:, 0], rel[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def voronoi_tolerances(diameter: float) -> tuple[float, float, float]:
    """(coincide, eps, dup) of `loops.voronoi` for a region of this diameter (see there)."""
    return _COINCIDENT_RTOL * diameter, _HALF_PLANE_RTOL * diameter, _DUPLICATE_RTOL * diameter


def voronoi_cells(region: np.ndarray, positions: np.ndarray, members: np.ndarray) -> list[Cell]:
    """The Voronoi cells of the robots ``members`` (global indices) clipped to ``region``.

    Args:
        region: (V, 2) convex polygon, counter-clockwise.
        positions: (N, 2) positions of all robots.
        members: (n,) global indices of the robots of one partition.

    Returns:
        One `Cell` per member, in the order of ``members``. The cells tile the region.

    Coincident robots (closer than 1e-12 x the region's diameter) are separated by the line
    through their common position with normal ``(cos a, sin a)``, ``a = 1 + 0.5 * (index of
    the later robot)`` radians, the lower index taking the negative side: the limit of nudging
    the later robot by an infinitesimal step along that normal. Both cells are marked
    ``degenerate``.
    """
    # relative to the region's centre: far from the origin the bisector offsets cancel
    region = np.asarray(region, dtype=np.float64)
    centre = region.mean(axis=0)
    diff = region[:, None, :] - region[None, :, :]
    diameter = float(np.sqrt(np.max(np.sum(diff * diff, axis=-1))))
    members = np.asarray(members, dtype=np.int64)
    sites = np.asarray(positions, dtype=np.float64)[members] - centre
    vertices, tags, counts, degenerate = loops.voronoi(
        np.ascontiguousarray(region - centre), np.ascontiguousarray(sites), members, *voronoi_tolerances(diameter)
    )
    return [
        Cell(int(i), vertices[k, : counts[k]] + centre, tags[k, : counts[k]].copy(), bool(degenerate[k]))
        for k, i in enumerate(members)
    ]
