"""The compiled driver of `supply_env.maths.coverage.evaluate_batch`: many copies' partitions per call.

One work item is one partition ``j`` of one copy ``e``: `_integrate_item` gathers its robots
out of the padded `Copies`, integrates them with `loops` and scatters the results into
`Outputs`. No maths is implemented here. An item whose fan triangles span more than
``presplit_nats`` is only flagged in ``Outputs.needs_presplit``; the caller splits them in
numpy (`supply_env.maths.presplit`) and runs the driver again with `GivenTriangles`.

Only the three entry points are cached (``cache=True``): the helpers compile into them, so no
cached helper outlives a change to `loops` (`cache.drop_if_older_than` guards the entry points).
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from supply_env.maths._compiled import loops
from supply_env.maths._compiled.loops import PartitionDensity, Triangles


class Copies(NamedTuple):
    """The batch's inputs: E copies padded to M partitions, N robots, V region vertices."""

    positions: np.ndarray  # (E, N, 2) the robots (the density's sites)
    cell_positions: np.ndarray  # (E, N, 2) the generators of the Voronoi cells
    velocities: np.ndarray  # (E, N, 2) for the time derivatives
    origin: np.ndarray  # (E, 2) the region's centre: everything below is relative to it
    region: np.ndarray  # (E, V, 2) with num_vertices (E,) real rows
    num_vertices: np.ndarray
    member: np.ndarray  # (E, M, N) bool, active partitions only
    num_robots: np.ndarray  # (E,)
    base: np.ndarray  # (E, M, 3) and kernels (E, M, 3, N): `density.affine_terms`
    kernels: np.ndarray
    reach: np.ndarray  # (E, M, N) |mu_j - p_l|
    precision_norm: np.ndarray  # (E,) ||A||_2
    two_a: np.ndarray  # (E, 2, 2) 2 A
    tolerances: np.ndarray  # (E, 3) `geometry.voronoi_tolerances`


class Outputs(NamedTuple):
    """Written at ``[e, j, i]`` for the members i of each item; other entries are left as the
    caller initialised them. Fields not asked for are zero-sized."""

    mass: np.ndarray  # (E, M, N)
    log_mass: np.ndarray  # (E, M, N)
    centroid: np.ndarray  # (E, M, N, 2) absolute
    num_points: np.ndarray  # (E, M, N) int
    neighbours: np.ndarray  # (E, M, N, N) bool
    degenerate: np.ndarray  # (E, M, N) bool
    dmass_dp: np.ndarray  # (E, M, N, 2) with derivatives
    dcentroid_dp: np.ndarray  # (E, M, N, 2, 2)
    dmass_dt: np.ndarray  # (E, M, N)
    dcentroid_dt: np.ndarray  # (E, M, N, 2)
    dlog_mass_dp: np.ndarray  # (E, M, N, 2)
    dlog_mass_dt: np.ndarray  # (E, M, N)
    dmass_dp_all: np.ndarray  # (E, M, N, N, 2) with pairwise
    dcentroid_dp_all: np.ndarray  # (E, M, N, N, 2, 2)
    cell_vertices: np.ndarray  # (E, M, N, C, 2) absolute, with cells
    cell_counts: np.ndarray  # (E, M, N) int, with cells
    needs_presplit: np.ndarray  # (W,) bool: the item was left for the pre-split


class GivenTriangles(NamedTuple):
    """Fan triangles the caller split for some items: item w's are rows ``start[w]:start[w + 1]``
    of the fields of a `Triangles` (flat: numba's parallel loops take no nested tuples)."""

    given: np.ndarray  # (W,) bool: integrate these instead of the item's own
    start: np.ndarray  # (W + 1,) int
    corners: np.ndarray
    owner: np.ndarray
    bound: np.ndarray
    longest: np.ndarray


@nb.njit
def _partition(e, j, copies):
    """Partition j of copy e: its members' global indices, the global-to-local map, the cells'
    generators, the density, the velocities and the region, as contiguous arrays of its own."""
    n_all = copies.num_robots[e]
    n = 0
    for i in range(n_all):
        if copies.member[e, j, i]:
            n += 1
    ids = np.empty(n, dtype=np.int64)
    local = np.full(n_all, -1, dtype=np.int64)
    k = 0
    for i in range(n_all):
        if copies.member[e, j, i]:
            ids[k] = i
            local[i] = k
            k += 1
    ox, oy = copies.origin[e, 0], copies.origin[e, 1]
    sites, cell_sites, velocities = np.empty((n, 2)), np.empty((n, 2)), np.empty((n, 2))
    kernels, reach = np.empty((3, n)), np.empty(n)
    for k in range(n):
        i = ids[k]
        sites[k, 0], sites[k, 1] = copies.positions[e, i, 0] - ox, copies.positions[e, i, 1] - oy
        cell_sites[k, 0], cell_sites[k, 1] = copies.cell_positions[e, i, 0] - ox, copies.cell_positions[e, i, 1] - oy
        velocities[k, 0], velocities[k, 1] = copies.velocities[e, i, 0], copies.velocities[e, i, 1]
        for c in range(3):
            kernels[c, k] = copies.kernels[e, j, c, i]
        reach[k] = copies.reach[e, j, i]
    density = PartitionDensity(
        copies.base[e, j].copy(), kernels, sites, reach, copies.precision_norm[e], copies.two_a[e].copy()
    )
    region = copies.region[e, : copies.num_vertices[e]].copy()
    return ids, local, cell_sites, density, velocities, region


@nb.njit(cache=True)
def partition_triangles(e, j, copies, relevance_nats):
    """The density and fan triangles of partition j of copy e, for the pre-split in numpy."""
    ids, local, cell_sites, density, _, region = _partition(e, j, copies)
    _, triangles = loops.partition_setup(region, cell_sites, ids, local, copies.tolerances[e], density, relevance_nats)
    return density, triangles


@nb.njit
def _scatter(e, j, ids, cells, result, origin, request, out):
    """Write one item's `loops.Integrals` (and its cells, if asked) at ``[e, j, ids]``."""
    n = ids.shape[0]
    with_cells = out.cell_counts.shape[0] > 0
    for k in range(n):
        i = ids[k]
        out.mass[e, j, i] = result.mass[k]
        out.log_mass[e, j, i] = result.log_mass[k]
        for a in range(2):
            out.centroid[e, j, i, a] = result.centroid[k, a] + origin[e, a]
        out.num_points[e, j, i] = result.num_points[k]
        out.degenerate[e, j, i] = cells.degenerate[k]
        for k2 in range(n):
            out.neighbours[e, j, i, ids[k2]] = cells.adjacent[k, k2]
        if request.derivatives:
            out.dmass_dt[e, j, i] = result.dmass_dt[k]
            out.dlog_mass_dt[e, j, i] = result.dlog_mass_dt[k]
            for a in range(2):
                out.dmass_dp[e, j, i, a] = result.dmass_dp[k, a]
                out.dlog_mass_dp[e, j, i, a] = result.dlog_mass_dp[k, a]
                out.dcentroid_dt[e, j, i, a] = result.dcentroid_dt[k, a]
                for b in range(2):
                    out.dcentroid_dp[e, j, i, a, b] = result.dcentroid_dp[k, a, b]
            if request.pairwise:
                for k2 in range(n):
                    l = ids[k2]
                    for a in range(2):
                        out.dmass_dp_all[e, j, i, l, a] = result.dmass_dp_all[k, k2, a]
                        for b in range(2):
                            out.dcentroid_dp_all[e, j, i, l, a, b] = result.dcentroid_dp_all[k, k2, a, b]
        if with_cells:
            count = cells.counts[k]
            out.cell_counts[e, j, i] = count
            for t in range(count):
                for a in range(2):
                    out.cell_vertices[e, j, i, t, a] = cells.vertices[k, t, a] + origin[e, a]


@nb.njit
def _integrate_item(w, e, j, copies, quadrature, request, presplit_nats, given, out):
    """Item w (partition j of copy e): cells, triangles, integrals, scattered into ``out``."""
    ids, local, cell_sites, density, velocities, region = _partition(e, j, copies)
    cells, triangles = loops.partition_setup(
        region, cell_sites, ids, local, copies.tolerances[e], density, quadrature.relevance_nats
    )
    if given.given[w]:
        a, b = given.start[w], given.start[w + 1]
        triangles = Triangles(
            given.corners[a:b].copy(), given.owner[a:b].copy(), given.bound[a:b].copy(), given.longest[a:b].copy()
        )
    else:
        for t in range(triangles.bound.shape[0]):
            if triangles.bound[t] * triangles.longest[t] > presplit_nats:
                out.needs_presplit[w] = True
                return
    result = loops.partition_integrals(cells, triangles, density, quadrature, request, velocities)
    _scatter(e, j, ids, cells, result, copies.origin, request, out)


@nb.njit(cache=True, parallel=True)
def integrate_items(item_copy, item_partition, copies, quadrature, request, presplit_nats, given, out):
    """`_integrate_item` of every item (``item_copy[w]``, ``item_partition[w]``), in parallel."""
    for w in nb.prange(item_copy.shape[0]):
        _integrate_item(w, item_copy[w], item_partition[w], copies, quadrature, request, presplit_nats, given, out)


@nb.njit(cache=True)
def integrate_items_serially(item_copy, item_partition, copies, quadrature, request, presplit_nats, given, out):
    """`integrate_items` in this thread, one item after the other (numba's threads untouched)."""
    for w in range(item_copy.shape[0]):
        _integrate_item(w, item_copy[w], item_partition[w], copies, quadrature, request, presplit_nats, given, out)
