"""The compiled driver of `supply_env.batch_coverage`: many scenarios' partitions in one call.

One work item is one partition ``j`` of one copy ``e``. `evaluate_items` runs the work items in
parallel (numba ``prange``) and, for each, exactly the sequence of compiled calls that
`supply_env.coverage.evaluate` makes for that partition (`_kernels.partition_setup`, then
`_kernels.partition_integrals`) on the same float64 inputs, so every copy's results are the
bit-identical numbers `evaluate` returns for it alone. No maths is re-implemented here: this
module only gathers each partition's robots out of the padded batch arrays and scatters the
results back.

The one step of `evaluate` that is not compiled, the coarse pre-split of fan triangles on
large arenas (`coverage._prune`, numpy), is not run here: an item that would need it is
flagged in ``needs_prune`` and left untouched, and the caller evaluates that copy with
`coverage.evaluate` instead (on the paper's square it does not happen).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from supply_env import _kernels, kernel_cache


@nb.njit(cache=True, parallel=True)
def evaluate_items(
    item_copy,
    item_partition,
    positions,
    velocities,
    origin,
    region,
    num_vertices,
    member,
    num_robots,
    base,
    kernels,
    reach,
    precision_norm,
    two_a,
    tolerances,
    tau,
    wide_tau,
    rule,
    wide_rule,
    nodes,
    node_weights,
    relevance,
    prune_range,
    derivatives,
    time_mode,
    neighbours_only,
    mass,
    log_mass,
    centroid,
    num_points,
    neighbours,
    degenerate,
    dm_self,
    dc_self,
    dm_dt,
    dc_dt,
    needs_prune,
):
    """Evaluate every work item (``item_copy[w]``, ``item_partition[w]``) into the outputs.

    Inputs (E copies, padded to M partitions, N robots, V region vertices):
        positions, velocities (E, N, 2); origin (E, 2) the region's centre; region (E, V, 2)
        relative to it with ``num_vertices`` (E,) real rows; member (E, M, N) bool (active
        partitions only); num_robots (E,); base (E, M, 3) and kernels (E, M, 3, N) the
        density's affine terms (`density.affine_terms`), reach (E, M, N) = |mu_j - p_l|;
        precision_norm (E,), two_a (E, 2, 2), tolerances (E, 3) as `coverage.evaluate` makes
        them; tau, wide_tau, rule, wide_rule, nodes, node_weights, relevance, derivatives, time_mode (0, 1, 2),
        neighbours_only as `_kernels.partition_integrals` takes them; prune_range as
        `coverage._PRUNE_RANGE`.

    Outputs, written at ``[e, j, i]`` for the members i of each item (other entries are left
    as the caller initialised them): mass, log_mass, centroid (absolute), num_points,
    neighbours (E, M, N, N), degenerate, and with ``derivatives`` dm_self (E, M, N, 2),
    dc_self (E, M, N, 2, 2), dm_dt (E, M, N), dc_dt (E, M, N, 2). ``needs_prune[w]`` is set
    for items left to the caller.
    """
    for w in nb.prange(item_copy.shape[0]):
        e, j = item_copy[w], item_partition[w]
        n_all = num_robots[e]
        n = 0
        for i in range(n_all):
            if member[e, j, i]:
                n += 1
        idx = np.empty(n, dtype=np.int64)
        local = np.full(n_all, -1, dtype=np.int64)
        k = 0
        for i in range(n_all):
            if member[e, j, i]:
                idx[k] = i
                local[i] = k
                k += 1
        # the partition's own contiguous arrays, as evaluate builds them
        sites = np.empty((n, 2))
        vel = np.empty((n, 2))
        kern = np.empty((3, n))
        rch = np.empty(n)
        for k in range(n):
            i = idx[k]
            sites[k, 0] = positions[e, i, 0] - origin[e, 0]
            sites[k, 1] = positions[e, i, 1] - origin[e, 1]
            vel[k, 0], vel[k, 1] = velocities[e, i, 0], velocities[e, i, 1]
            kern[0, k], kern[1, k], kern[2, k] = kernels[e, j, 0, i], kernels[e, j, 1, i], kernels[e, j, 2, i]
            rch[k] = reach[e, j, i]
        reg = region[e, : num_vertices[e]].copy()
        b = base[e, j].copy()
        ta = two_a[e].copy()
        vertices, tags, counts, degen, adjacent, corners, owner, bound, longest = _kernels.partition_setup(
            reg,
            sites,
            idx,
            local,
            tolerances[e, 0],
            tolerances[e, 1],
            tolerances[e, 2],
            kern,
            rch,
            precision_norm[e],
            relevance,
        )
        prune = False
        for t in range(bound.shape[0]):
            if bound[t] * longest[t] > prune_range:
                prune = True
        if prune:
            needs_prune[w] = True
            continue
        cell_mass, cell_log_mass, c_rel, points, d_m, d_c, d_m_dt, d_c_dt, _, _, _, _ = _kernels.partition_integrals(
            vertices,
            counts,
            tags,
            local,
            corners,
            owner,
            bound,
            longest,
            tau,
            wide_tau,
            rule,
            wide_rule,
            nodes,
            node_weights,
            b,
            kern,
            rch,
            sites,
            precision_norm[e],
            relevance,
            ta,
            vel,
            adjacent,
            degen,
            derivatives,
            time_mode,
            neighbours_only,
            False,
        )
        for k in range(n):
            i = idx[k]
            mass[e, j, i] = cell_mass[k]
            log_mass[e, j, i] = cell_log_mass[k]
            centroid[e, j, i, 0] = c_rel[k, 0] + origin[e, 0]
            centroid[e, j, i, 1] = c_rel[k, 1] + origin[e, 1]
            num_points[e, j, i] = points[k]
            degenerate[e, j, i] = degen[k]
            for k2 in range(n):
                neighbours[e, j, i, idx[k2]] = adjacent[k, k2]
            if derivatives:
                dm_self[e, j, i, 0], dm_self[e, j, i, 1] = d_m[k, 0], d_m[k, 1]
                for a in range(2):
                    dc_dt[e, j, i, a] = d_c_dt[k, a]
                    for c in range(2):
                        dc_self[e, j, i, a, c] = d_c[k, a, c]
                dm_dt[e, j, i] = d_m_dt[k]


# numba does not see that evaluate_items holds compiled copies of _kernels' functions: drop its
# cached copy when _kernels.py is newer (kernel_cache.drop_if_older_than).
kernel_cache.drop_if_older_than(evaluate_items, _kernels.__file__)
