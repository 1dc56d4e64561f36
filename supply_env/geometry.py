"""Exact Voronoi cells per partition, clipped to the convex region, with tagged edges.

Each cell V_i^j is built by clipping the region with the half-planes
``{q : |q - p_i| <= |q - p_l|}`` of the other robots l of the partition (eq. 1 / section III-A).
Every edge of the result is tagged with the robot on its other side, or `BOUNDARY` when it
lies on the region's boundary; the tags give the neighbour sets N_i^j and the edges e_il that
the derivatives (Reynolds transport) integrate over.

The clipping runs on Python floats: cells have a handful of vertices, and per-vertex numpy
calls would cost more than the arithmetic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["BOUNDARY", "Cell", "voronoi_cells", "polygon_area"]

#: Edge tag of an edge lying on the region's boundary.
BOUNDARY = -1

# Two robots closer than this (relative to the region's diameter) count as coincident.
_COINCIDENT_RTOL = 1e-12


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

    @property
    def neighbours(self) -> np.ndarray:
        """Global indices of the robots sharing an edge with this cell."""
        return np.unique(self.tags[self.tags != BOUNDARY])


def polygon_area(vertices: np.ndarray) -> float:
    """Signed area of a polygon (positive when counter-clockwise)."""
    if len(vertices) < 3:
        return 0.0
    rel = np.asarray(vertices, dtype=np.float64) - vertices[0]  # no cancellation far from 0
    x, y = rel[:, 0], rel[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _clip(poly: list, tags: list, nx: float, ny: float, offset: float, tag: int, eps: float, dup: float):
    """Clip a convex polygon to ``{q : nx*qx + ny*qy <= offset}``, tagging the new edge.

    ``poly`` is a list of (x, y); ``tags[k]`` belongs to the edge poly[k] -> poly[k+1].
    Returns the clipped (poly, tags), or the inputs themselves when nothing is cut.
    """
    f = [nx * x + ny * y - offset for x, y in poly]
    f_max, f_min = max(f), min(f)
    if f_max <= eps:
        return poly, tags
    if f_min > eps:
        return [], []
    out, out_tags = [], []
    n = len(poly)
    fb, b = f[0], poly[0]
    for k in range(n):
        a, fa = b, fb
        b = poly[k + 1] if k + 1 < n else poly[0]
        fb = f[k + 1] if k + 1 < n else f[0]
        if fa <= eps:
            out.append(a)
            out_tags.append(tags[k])
            if fb > eps:  # leaving: the edge a -> x keeps its tag, then the clip line starts at x
                t = fa / (fa - fb)
                out.append((a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])))
                out_tags.append(tag)
        elif fb <= eps:  # entering: the part x -> b of edge k
            t = fa / (fa - fb)
            out.append((a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])))
            out_tags.append(tags[k])
    # Drop zero-length edges (a vertex on the clip line produces a duplicate point).
    k = 0
    while len(out) > 2 and k < len(out):
        a, b = out[k], out[(k + 1) % len(out)]
        if abs(a[0] - b[0]) <= dup and abs(a[1] - b[1]) <= dup:
            del out[k]
            del out_tags[k]
        else:
            k += 1
    if len(out) < 3:
        return [], []
    return out, out_tags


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
    # Work relative to the region's centre: the bisector offsets (|p_b|^2 - |p_a|^2) / 2 lose
    # everything to cancellation far from the origin (4 % mass errors at 5e6 m, UTM northings).
    centre = np.asarray(region, dtype=np.float64).mean(axis=0)
    region_list = [(float(x), float(y)) for x, y in np.asarray(region, dtype=np.float64) - centre]
    diam = max(math.hypot(a[0] - b[0], a[1] - b[1]) for a in region_list for b in region_list)
    coincide = _COINCIDENT_RTOL * diam
    # Tolerance on the half-plane test: points this close to a bisector count as on it.
    eps = 1e-13 * diam
    dup = 1e-12 * diam  # vertices closer than this are merged
    sites = np.asarray(positions, dtype=np.float64)[members] - centre
    ids = [int(i) for i in members]
    pts = sites.tolist()
    # Nearest first, so each cell shrinks fast and far robots are skipped by the radius test.
    diff = sites[:, None, :] - sites[None, :, :]
    dist_all = np.sqrt(np.einsum("abk,abk->ab", diff, diff))
    orders = np.argsort(dist_all, axis=1, kind="stable").tolist()
    dist_all = dist_all.tolist()
    boundary_tags = [BOUNDARY] * len(region_list)
    cells = []
    for a, order in enumerate(orders):
        px, py = pts[a]
        dist_a = dist_all[a]
        poly, tags = region_list, boundary_tags
        radius = max(math.hypot(x - px, y - py) for x, y in poly)
        degenerate = False
        for b in order:
            if b == a:
                continue
            dist = dist_a[b]
            if dist > 2.0 * radius + coincide:
                break  # the bisector misses the disc that holds the cell; so do all farther ones
            qx, qy = pts[b]
            if dist <= coincide:
                degenerate = True
                angle = 1.0 + 0.5 * max(ids[a], ids[b])
                nx, ny = math.cos(angle), math.sin(angle)
                if ids[a] > ids[b]:
                    nx, ny = -nx, -ny
                offset = nx * px + ny * py
            else:
                # |q - p_a|^2 <= |q - p_b|^2  <=>  (p_b - p_a) . q <= (|p_b|^2 - |p_a|^2) / 2
                nx, ny = qx - px, qy - py
                offset = 0.5 * ((qx * qx + qy * qy) - (px * px + py * py))
            clipped, tags = _clip(poly, tags, nx, ny, offset, ids[b], eps * max(dist, 1.0), dup)
            if not clipped:
                poly = clipped
                break
            if clipped is not poly:
                poly = clipped
                radius = max(math.hypot(x - px, y - py) for x, y in poly)
        vertices = np.array(poly, dtype=np.float64).reshape(-1, 2) + centre
        cells.append(Cell(ids[a], vertices, np.array(tags, dtype=np.int64), degenerate))
    return cells
