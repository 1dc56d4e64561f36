"""Compiled inner loops of `supply_env.maths.coverage` and `supply_env.maths.geometry` (numba).

Everything here works on one partition at a time, in coordinates relative to the region's
centre, on plain float64 / int64 arrays bundled in the NamedTuples below (numba passes them as
plain structs); the public modules validate input, hold the maths' documentation and assemble
the results. Compiled because every quadrature point needs the log-sum-exp of every robot's
kernel (eq. 7) over cells built by clipping half-planes. The driver's entry is `partition_integrals`.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from supply_env.maths._compiled import target as _numba_target

# Before anything here compiles: 512-bit vectors where the CPU has them (see that module).
_numba_target.prefer_512_bit_vectors()

# -- the bundles of partition_integrals ---------------------------------------------------


class Cells(NamedTuple):
    """The Voronoi cells of one partition's n robots, as `partition_setup` builds them."""

    vertices: np.ndarray  # (n, cap, 2) counter-clockwise, relative to the region's centre
    tags: np.ndarray  # (n, cap) global index of the robot across each edge, -1 on the boundary
    counts: np.ndarray  # (n,) vertices of each cell
    local: np.ndarray  # (N,) global robot index -> index in the partition (-1 outside it)
    adjacent: np.ndarray  # (n, n) bool, cells k and l share an edge
    degenerate: np.ndarray  # (n,) bool, the robot coincides with another (`voronoi`)


class Triangles(NamedTuple):
    """Fan triangles of a partition's cells (`fan_triangles`, or split by `supply_env.maths.presplit`)."""

    corners: np.ndarray  # (T, 3, 2)
    owner: np.ndarray  # (T,) the cell (local index) each belongs to
    bound: np.ndarray  # (T,) bound on |grad log phi| over it (`_piece_bound`)
    longest: np.ndarray  # (T,) its longest side


class PartitionDensity(NamedTuple):
    """The log-density of eqs. (6)-(8) on one partition (`supply_env.maths.density.affine_terms`)."""

    base: np.ndarray  # (3,) the demand's affine term
    kernels: np.ndarray  # (3, n) each robot's kernel exponent
    sites: np.ndarray  # (n, 2) the robots' positions (the density's, not the cells')
    reach: np.ndarray  # (n,) |mu - p_l|, for the local gradient bounds
    precision_norm: float  # ||A||_2
    two_a: np.ndarray  # (2, 2) 2 A


class Quadrature(NamedTuple):
    """The rules and piece sizes of the quadrature (`supply_env.maths.quadrature`)."""

    area_rule: np.ndarray  # (R, 3) u, v, weight (`quadrature.area_rule`)
    wide_rule: np.ndarray  # (R', 3) likewise (`quadrature.wide_rule`)
    edge_nodes: np.ndarray  # Gauss-Legendre nodes on [0, 1] of one edge sub-segment
    edge_weights: np.ndarray  # and their weights (`quadrature.segment_rule`)
    piece_nats: float  # nats of log phi per area-rule sub-triangle and per edge sub-segment
    wide_piece_nats: float  # nats of log phi per wide-rule sub-triangle
    relevance_nats: float  # kernels this far below the largest are skipped (`density.RELEVANCE_NATS`)


class Request(NamedTuple):
    """What `partition_integrals` computes besides masses and centroids."""

    derivatives: bool  # the position and time derivatives (docs/maths.md §5)
    time_mode: int  # 0 none, 1 "paper", 2 "full"
    neighbours_only: bool  # "paper" time derivative over Voronoi neighbours only
    pairwise: bool  # every cell's derivative with respect to every robot of the partition


class Integrals(NamedTuple):
    """What `partition_integrals` returns for the n cells of one partition. The derivatives are
    `assemble`'s outputs: zero-sized without ``Request.derivatives``, the pairwise ones
    (n, 0, ...) without ``Request.pairwise``."""

    mass: np.ndarray  # (n,) inf past float64's range
    log_mass: np.ndarray  # (n,) -inf when empty
    centroid: np.ndarray  # (n, 2) relative to the region's centre; the site when empty
    num_points: np.ndarray  # (n,) area quadrature points
    dmass_dp: np.ndarray  # (n, 2)
    dcentroid_dp: np.ndarray  # (n, 2, 2)
    dmass_dt: np.ndarray  # (n,)
    dcentroid_dt: np.ndarray  # (n, 2)
    dmass_dp_all: np.ndarray  # (n, n, 2)
    dcentroid_dp_all: np.ndarray  # (n, n, 2, 2)
    dlog_mass_dp: np.ndarray  # (n, 2) dmass_dp / mass, finite where the mass is not
    dlog_mass_dt: np.ndarray  # (n,) likewise


class AreaMoments(NamedTuple):
    """What `area_moments` accumulates per cell (its docstring says which sums)."""

    shift: np.ndarray  # (n,) the per-cell scale: every moment is scaled by exp(-shift)
    moments: np.ndarray  # (n, 3)
    self_moments: np.ndarray  # (n, 6), (n, 0) without derivatives
    time_moments: np.ndarray  # (n, 3), (n, 0) without derivatives
    pair_moments: np.ndarray  # (n, n, 6), (n, 0, 6) without pairwise
    num_points: np.ndarray  # (n,) int


class EdgeMoments(NamedTuple):
    """The shared edges of a partition's cells and their moments (`edge_moments`)."""

    cell: np.ndarray  # (E,) the cell (local index) the edge belongs to
    neighbour: np.ndarray  # (E,) the robot (local index) across it
    dist: np.ndarray  # (E,) the distance between the two sites
    moments: np.ndarray  # (E, 6)


# -- exp -------------------------------------------------------------------------------------
# The kernel loop needs exp(x) for x <= 0 (log-sum-exp after subtracting the maximum). libm's
# exp cannot be vectorised by LLVM; this one is plain arithmetic, so it is: exp(x) =
# (e^(x/128))^128 with a degree-12 Taylor polynomial for e^r, |r| <= 0.7. Relative error
# <= 128 * 2 ulp ~ 3e-14 for x in [-10, 0] (where the terms that matter lie), growing to
# ~1e-11 at x = -80; arguments below -80 return e^-80 * (tiny), i.e. a term < 2e-35 of the
# largest one, which float64 sums cannot see anyway.
_EXP_FLOOR = -80.0


@nb.njit(cache=True, fastmath=True, inline="always")
def _exp_nonpositive(x):
    # one expression, squared seven times in line: inlined into the loops of the moment sums,
    # the same arithmetic written as Horner steps and a loop of squarings vectorised
    # those sums differently and changed their last bits
    r = max(x, _EXP_FLOOR) * 0.0078125
    p = 1.0 + r * (
        1.0
        + r
        * (
            0.5
            + r
            * (
                1.0 / 6.0
                + r
                * (
                    1.0 / 24.0
                    + r
                    * (
                        1.0 / 120.0
                        + r
                        * (
                            1.0 / 720.0
                            + r
                            * (
                                1.0 / 5040.0
                                + r
                                * (
                                    1.0 / 40320.0
                                    + r
                                    * (
                                        1.0 / 362880.0
                                        + r * (1.0 / 3628800.0 + r * (1.0 / 39916800.0 + r * (1.0 / 479001600.0)))
                                    )
                                )
                            )
                        )
                    )
                )
            )
        )
    )
    p *= p
    p *= p
    p *= p
    p *= p
    p *= p
    p *= p
    p *= p
    return p


# -- Voronoi cells ---------------------------------------------------------------------------


@nb.njit(cache=True)
def _clip(src, src_tags, n, dst, dst_tags, f, nx, ny, offset, tag, eps, dup):
    """Clip the convex polygon src[:n] to {q : nx qx + ny qy <= offset} into dst.

    ``src_tags[k]`` tags the edge src[k] -> src[k+1]; the new edge gets ``tag``. Returns the
    new vertex count, 0 when nothing is left, or -1 when nothing is cut (dst untouched).
    """
    f_max, f_min = -np.inf, np.inf
    for k in range(n):
        f[k] = nx * src[k, 0] + ny * src[k, 1] - offset
        f_max = max(f_max, f[k])
        f_min = min(f_min, f[k])
    if f_max <= eps:
        return -1
    if f_min > eps:
        return 0
    m = 0
    for k in range(n):
        k1 = k + 1 if k + 1 < n else 0
        fa, fb = f[k], f[k1]
        if fa <= eps:
            dst[m, 0], dst[m, 1] = src[k, 0], src[k, 1]
            dst_tags[m] = src_tags[k]
            m += 1
            if fb > eps:  # leaving: the edge a -> x keeps its tag, then the clip line starts at x
                t = fa / (fa - fb)
                dst[m, 0] = src[k, 0] + t * (src[k1, 0] - src[k, 0])
                dst[m, 1] = src[k, 1] + t * (src[k1, 1] - src[k, 1])
                dst_tags[m] = tag
                m += 1
        elif fb <= eps:  # entering: the part x -> b of edge k
            t = fa / (fa - fb)
            dst[m, 0] = src[k, 0] + t * (src[k1, 0] - src[k, 0])
            dst[m, 1] = src[k, 1] + t * (src[k1, 1] - src[k, 1])
            dst_tags[m] = src_tags[k]
            m += 1
    # Drop zero-length edges (a vertex on the clip line produces a duplicate point).
    k = 0
    while m > 2 and k < m:
        k1 = (k + 1) % m
        if abs(dst[k, 0] - dst[k1, 0]) <= dup and abs(dst[k, 1] - dst[k1, 1]) <= dup:
            for r in range(k, m - 1):
                dst[r, 0], dst[r, 1] = dst[r + 1, 0], dst[r + 1, 1]
                dst_tags[r] = dst_tags[r + 1]
            m -= 1
        else:
            k += 1
    return m if m >= 3 else 0


@nb.njit(cache=True)
def _stable_order(values, order):
    """``order[:] = np.argsort(values, kind="stable")``, without allocating: an insertion sort
    for the short rows of a partition (a dozen robots), numpy's merge sort beyond."""
    n = values.shape[0]
    if n > 32:
        order[:] = np.argsort(values, kind="mergesort")
        return
    for i in range(n):
        j = i
        while j > 0 and values[order[j - 1]] > values[i]:
            order[j] = order[j - 1]
            j -= 1
        order[j] = i


@nb.njit(cache=True, inline="always")
def _radius(poly, m, px, py):
    """The largest distance from (px, py) to the vertices poly[:m] (one sqrt, not m hypots)."""
    r2 = 0.0
    for k in range(m):
        dx, dy = poly[k, 0] - px, poly[k, 1] - py
        r2 = max(r2, dx * dx + dy * dy)
    return np.sqrt(r2)


@nb.njit(cache=True)
def voronoi(region, sites, ids, coincide, eps, dup):
    """Voronoi cells of ``sites`` clipped to the convex ``region`` (both relative to its centre).

    Args:
        region: (V, 2) counter-clockwise polygon.
        sites: (n, 2) the partition's robots; ``ids`` (n,) their global indices (edge tags).
        coincide: sites closer than this are coincident (split by a fixed-direction line).
        eps: half-plane tolerance per unit distance; dup: vertices closer than this merge.

    Returns:
        vertices (n, cap, 2), tags (n, cap) (global index or -1 for the boundary), counts (n,),
        degenerate (n,) bool. See `supply_env.maths.geometry.voronoi_cells` for the conventions.
    """
    n_vert, n = region.shape[0], sites.shape[0]
    cap = n_vert + n + 2
    vertices = np.zeros((n, cap, 2))
    tags = np.full((n, cap), -1, dtype=np.int64)
    counts = np.zeros(n, dtype=np.int64)
    degenerate = np.zeros(n, dtype=np.bool_)
    dist = np.empty((n, n))
    for a in range(n):
        for b in range(n):
            dx, dy = sites[a, 0] - sites[b, 0], sites[a, 1] - sites[b, 1]
            dist[a, b] = np.sqrt(dx * dx + dy * dy)
    poly, poly_tags = np.empty((cap, 2)), np.empty(cap, dtype=np.int64)
    out, out_tags = np.empty((cap, 2)), np.empty(cap, dtype=np.int64)
    f = np.empty(cap)
    order = np.empty(n, dtype=np.int64)
    for a in range(n):
        px, py = sites[a, 0], sites[a, 1]
        m = n_vert
        poly[:m] = region
        poly_tags[:m] = -1
        radius = _radius(poly, m, px, py)
        # nearest first, so each cell shrinks fast and far robots are skipped by the radius test
        _stable_order(dist[a], order)
        for b in order:
            if b == a:
                continue
            d = dist[a, b]
            if d > 2.0 * radius + coincide:
                break  # the bisector misses the disc that holds the cell; so do all farther ones
            qx, qy = sites[b, 0], sites[b, 1]
            if d <= coincide:
                degenerate[a] = True
                angle = 1.0 + 0.5 * max(ids[a], ids[b])
                nx, ny = np.cos(angle), np.sin(angle)
                if ids[a] > ids[b]:
                    nx, ny = -nx, -ny
                offset = nx * px + ny * py
            else:
                # |q - p_a|^2 <= |q - p_b|^2  <=>  (p_b - p_a) . q <= (|p_b|^2 - |p_a|^2) / 2
                nx, ny = qx - px, qy - py
                offset = 0.5 * ((qx * qx + qy * qy) - (px * px + py * py))
            r = _clip(poly, poly_tags, m, out, out_tags, f, nx, ny, offset, ids[b], eps * max(d, 1.0), dup)
            if r == 0:
                m = 0
                break
            if r > 0:
                m = r
                poly[:m] = out[:m]
                poly_tags[:m] = out_tags[:m]
                radius = _radius(poly, m, px, py)
        counts[a] = m
        vertices[a, :m] = poly[:m]
        tags[a, :m] = poly_tags[:m]
    return vertices, tags, counts, degenerate


# -- quadrature ------------------------------------------------------------------------------


@nb.njit(cache=True, inline="always")
def _reference_kernel(xs, ys, kernels):
    """The robot whose kernel y_l is largest on average over the corners (xs, ys)."""
    best, ref = -np.inf, 0
    for l in range(kernels.shape[1]):
        s = 0.0
        for c in range(xs.shape[0]):
            s += kernels[0, l] * xs[c] + kernels[1, l] * ys[c] + kernels[2, l]
        if s > best:
            best, ref = s, l
    return ref


@nb.njit(cache=True, inline="always")
def _is_relevant(xs, ys, kernels, l, ref, relevance):
    """Robot l matters on the piece: y_l - y_ref >= -relevance at some corner (y affine, so
    the corners bound the hull)."""
    gap = -np.inf
    for c in range(xs.shape[0]):
        y_l = kernels[0, l] * xs[c] + kernels[1, l] * ys[c] + kernels[2, l]
        y_r = kernels[0, ref] * xs[c] + kernels[1, ref] * ys[c] + kernels[2, ref]
        gap = max(gap, y_l - y_r)
    return gap >= -relevance


@nb.njit(cache=True)
def _piece_bound(xs, ys, density, relevance):
    """Bound on |grad log phi| over the convex hull of the corners (xs, ys).

    Same rule as `density.local_gradient_bound`: grad log phi = 2 A (mu - sum_l r_l p_l);
    robot l is irrelevant on the piece when y_l - y_ref < -relevance at every corner.
    """
    kernels = density.kernels
    ref = _reference_kernel(xs, ys, kernels)
    bound = 0.0
    for l in range(kernels.shape[1]):
        if _is_relevant(xs, ys, kernels, l, ref, relevance):
            bound = max(bound, density.reach[l])
    return 2.0 * density.precision_norm * bound


@nb.njit(cache=True)
def _piece_sharpness(xs, ys, kernels, relevance):
    """The responsibilities' sharpness on the convex hull of (xs, ys): ``max_l |grad (y_l - y_ref)|``
    over the robots l relevant on the piece (as in `_piece_bound`; docs/maths.md §6)."""
    ref = _reference_kernel(xs, ys, kernels)
    top, dx, dy = 0.0, 0.0, 0.0
    for l in range(kernels.shape[1]):
        if _is_relevant(xs, ys, kernels, l, ref, relevance):
            ex, ey = kernels[0, l] - kernels[0, ref], kernels[1, l] - kernels[1, ref]
            if ex * ex + ey * ey > top:  # one hypot, for the largest (hypot is slow)
                top, dx, dy = ex * ex + ey * ey, ex, ey
    return np.hypot(dx, dy)


@nb.njit(cache=True)
def fan_triangles(vertices, counts, density, relevance):
    """The `Triangles` of every cell's fan, with their gradient bounds over ``density``."""
    n_tri = 0
    for k in range(counts.shape[0]):
        n_tri += max(counts[k] - 2, 0)
    corners = np.empty((n_tri, 3, 2))
    owner = np.empty(n_tri, dtype=np.int64)
    bound = np.empty(n_tri)
    longest = np.empty(n_tri)
    xs, ys = np.empty(3), np.empty(3)
    t = 0
    for k in range(counts.shape[0]):
        for v in range(1, counts[k] - 1):
            for c, w in enumerate((0, v, v + 1)):
                corners[t, c, 0] = xs[c] = vertices[k, w, 0]
                corners[t, c, 1] = ys[c] = vertices[k, w, 1]
            owner[t] = k
            bound[t] = _piece_bound(xs, ys, density, relevance)
            side = 0.0
            for c in range(3):
                c1 = (c + 1) % 3
                side = max(side, np.hypot(xs[c1] - xs[c], ys[c1] - ys[c]))
            longest[t] = side
            t += 1
    return Triangles(corners, owner, bound, longest)


@nb.njit(cache=True)
def partition_setup(region, cell_sites, ids, local, tolerances, density, relevance):
    """The `Cells` of ``cell_sites`` (`voronoi`, with ``tolerances`` its (coincide, eps, dup))
    and their fan `Triangles` over the `PartitionDensity` (`fan_triangles`)."""
    vertices, tags, counts, degenerate = voronoi(region, cell_sites, ids, tolerances[0], tolerances[1], tolerances[2])
    n = cell_sites.shape[0]
    adjacent = np.zeros((n, n), dtype=np.bool_)
    for k in range(n):
        for t in range(counts[k]):
            if tags[k, t] >= 0:
                adjacent[k, local[tags[k, t]]] = True
    cells = Cells(vertices, tags, counts, local, adjacent, degenerate)
    return cells, fan_triangles(vertices, counts, density, relevance)


@nb.njit(cache=True)
def subdivisions(triangles, kernels, quadrature):
    """How each fan triangle is integrated: ``n_sub[t]^2`` sub-triangles, of the wide rule if ``wide[t]``.

    ``n = ceil(B h / piece_nats)`` per side of the area rule or ``m = ceil(B h / wide_piece_nats)``
    of the wide rule (``B = max(bound[t], _piece_sharpness)``, ``h = longest[t]``), whichever has
    fewer points; the area rule on ties and whenever ``n = 1``.
    """
    corners, bound, longest = triangles.corners, triangles.bound, triangles.longest
    span, wide_span = quadrature.piece_nats, quadrature.wide_piece_nats
    narrow_points, wide_points = quadrature.area_rule.shape[0], quadrature.wide_rule.shape[0]
    n_sub = np.empty(bound.shape[0], dtype=np.int64)
    wide = np.zeros(bound.shape[0], dtype=np.bool_)
    xs, ys = np.empty(3), np.empty(3)
    for t in range(bound.shape[0]):
        for c in range(3):
            xs[c], ys[c] = corners[t, c, 0], corners[t, c, 1]
        nats = max(bound[t], _piece_sharpness(xs, ys, kernels, quadrature.relevance_nats)) * longest[t]
        n = max(1, int(np.ceil(nats / span)))
        m = max(1, int(np.ceil(nats / wide_span)))
        if n > 1 and wide_points * m * m < narrow_points * n * n:
            n_sub[t], wide[t] = m, True
        else:
            n_sub[t] = n
    return n_sub, wide


@nb.njit(cache=True, fastmath=True)
def _kernel_block(px, py, kernels, base, resp, total, log_bound):
    """The kernels at the points (px, py): resp[l] = exp(y_l - max_l y_l), total = sum_l resp[l],
    and log_bound = b - max_l y_l, so that log phi = log_bound - log(total) <= log_bound."""
    n_k = kernels.shape[1]
    n_pts = px.shape[0]
    for p in range(n_pts):
        log_bound[p] = -1e300  # max_l y_l, for now
        total[p] = 0.0
    for l in range(n_k):
        k0, k1, k2 = kernels[2, l], kernels[0, l], kernels[1, l]
        for p in range(n_pts):
            y = k0 + k1 * px[p] + k2 * py[p]
            resp[l, p] = y
            log_bound[p] = max(log_bound[p], y)
    for l in range(n_k):
        for p in range(n_pts):
            e = _exp_nonpositive(resp[l, p] - log_bound[p])
            resp[l, p] = e
            total[p] += e
    for p in range(n_pts):
        log_bound[p] = base[2] + base[0] * px[p] + base[1] * py[p] - log_bound[p]


@nb.njit(cache=True)
def _point_buffers(n_rule, n_k):
    """Scratch arrays of one rule's points: px, py, weight, resp (n_k, R), total, log_bound, omega."""
    return (
        np.empty(n_rule),
        np.empty(n_rule),
        np.empty(n_rule),
        np.empty((n_k, n_rule)),
        np.empty(n_rule),
        np.empty(n_rule),
        np.empty(n_rule),
    )


@nb.njit(cache=True, fastmath=True, error_model="numpy")  # no zero-division branch: the loops vectorise
def area_moments(
    corners,
    owner,
    n_sub,
    wide,
    n_cells,
    rule,
    wide_rule,
    base,
    kernels,
    sites,
    time_velocity,
    time_sources,
    derivatives,
    pairwise,
):
    """Quadrature moments of phi over every cell of one partition.

    Each triangle ``corners[t]`` (cell ``owner[t]``) is split into ``n_sub[t]^2`` congruent
    sub-triangles carrying ``wide_rule`` if ``wide[t]``, else ``rule`` (each (R, 3): u, v,
    weight; weights sum to 1/2; `quadrature.area_rule`, `quadrature.wide_rule`; the plan
    comes from `subdivisions`). With omega = weight * phi * exp(-shift[cell]), it accumulates
    per cell:

    - ``moments[k]``    = sum omega [1, x, y]
    - ``self_moments[k]`` = sum omega r_k [1, x, y, xx, xy, yy]          (derivatives)
    - ``time_moments[k]`` = sum omega s_k [1, x, y], with
      s_k(q) = sum_{l in time_sources[k]} r_l (q - p_l)^T time_velocity[l]    (derivatives)
    - ``pair_moments[k, l]`` = sum omega r_l [1, x, y, xx, xy, yy]          (pairwise)

    ``shift[k]`` is an upper bound on log phi over the cell's points, within log(n) of the
    largest value; it is raised on the fly (the accumulators are rescaled), so nothing
    overflows or underflows. Cells without points get shift 0.

    Returns shift, moments, self_moments, time_moments, pair_moments, points per cell.
    """
    n_k = kernels.shape[1]
    shift = np.zeros(n_cells)
    started = np.zeros(n_cells, dtype=np.bool_)
    moments = np.zeros((n_cells, 3))
    self_moments = np.zeros((n_cells, 6 if derivatives else 0))
    time_moments = np.zeros((n_cells, 3 if derivatives else 0))
    pair_moments = np.zeros((n_cells, n_k if pairwise else 0, 6))
    num_points = np.zeros(n_cells, dtype=np.int64)
    # one set of point buffers per rule (a view of a larger one would not be contiguous)
    narrow_buffers = _point_buffers(rule.shape[0], n_k)
    wide_buffers = _point_buffers(wide_rule.shape[0], n_k)
    # s_k(q) = sum_l r_l (q . v_l - p_l . v_l): per robot the constant p_l . v_l
    pv = np.empty(n_k)
    for l in range(n_k):
        pv[l] = sites[l, 0] * time_velocity[l, 0] + sites[l, 1] * time_velocity[l, 1]
    basis = np.empty(6)
    for t in range(corners.shape[0]):
        k = owner[t]
        ax, ay = corners[t, 0, 0], corners[t, 0, 1]
        e1x, e1y = corners[t, 1, 0] - ax, corners[t, 1, 1] - ay
        e2x, e2y = corners[t, 2, 0] - ax, corners[t, 2, 1] - ay
        area2 = e1x * e2y - e1y * e2x
        if not area2 > 0.0:
            continue
        n = n_sub[t]
        if wide[t]:
            use = wide_rule
            px, py, weight, resp, total, log_bound, omega = wide_buffers
        else:
            use = rule
            px, py, weight, resp, total, log_bound, omega = narrow_buffers
        n_rule = use.shape[0]
        h = 1.0 / n
        w_scale = area2 * h * h
        for a in range(n):
            for b in range(n - a):
                for down in range(2):
                    if down == 1 and a + b > n - 2:
                        continue
                    # sub-triangle origin and edges in the reference triangle
                    if down == 0:
                        ou, ov, d1u, d1v, d2u, d2v = a * h, b * h, h, 0.0, 0.0, h
                    else:
                        ou, ov, d1u, d1v, d2u, d2v = (a + 1) * h, b * h, 0.0, h, -h, h
                    qx0, qy0 = ax + ou * e1x + ov * e2x, ay + ou * e1y + ov * e2y
                    f1x, f1y = d1u * e1x + d1v * e2x, d1u * e1y + d1v * e2y
                    f2x, f2y = d2u * e1x + d2v * e2x, d2u * e1y + d2v * e2y
                    for p in range(n_rule):
                        px[p] = qx0 + use[p, 0] * f1x + use[p, 1] * f2x
                        py[p] = qy0 + use[p, 0] * f1y + use[p, 1] * f2y
                        weight[p] = use[p, 2] * w_scale
                    _kernel_block(px, py, kernels, base, resp, total, log_bound)
                    block_max = -1e300
                    for p in range(n_rule):
                        block_max = max(block_max, log_bound[p])
                    if not started[k]:
                        started[k] = True
                        shift[k] = block_max
                    elif block_max > shift[k]:
                        scale = np.exp(shift[k] - block_max)
                        shift[k] = block_max
                        moments[k] *= scale
                        if derivatives:
                            self_moments[k] *= scale
                            time_moments[k] *= scale
                        if pairwise:
                            pair_moments[k] *= scale
                    num_points[k] += n_rule
                    m0, m1, m2 = 0.0, 0.0, 0.0
                    for p in range(n_rule):
                        # phi exp(-shift) = exp(log_bound - shift) / total, the exponent <= 0
                        omega[p] = weight[p] * _exp_nonpositive(log_bound[p] - shift[k]) / total[p]
                        m0 += omega[p]
                        m1 += omega[p] * px[p]
                        m2 += omega[p] * py[p]
                    moments[k, 0] += m0
                    moments[k, 1] += m1
                    moments[k, 2] += m2
                    if not derivatives:
                        continue
                    for p in range(n_rule):
                        x, y, w = px[p], py[p], omega[p]
                        inv_total = 1.0 / total[p]
                        basis[0], basis[1], basis[2] = w, w * x, w * y
                        basis[3], basis[4], basis[5] = w * x * x, w * x * y, w * y * y
                        r_self = resp[k, p] * inv_total
                        for c in range(6):
                            self_moments[k, c] += r_self * basis[c]
                        s = 0.0
                        for l in range(n_k):
                            if time_sources[k, l]:
                                s += resp[l, p] * (x * time_velocity[l, 0] + y * time_velocity[l, 1] - pv[l])
                        s *= inv_total
                        for c in range(3):
                            time_moments[k, c] += s * basis[c]
                        if pairwise:
                            for l in range(n_k):
                                r_l = resp[l, p] * inv_total
                                for c in range(6):
                                    pair_moments[k, l, c] += r_l * basis[c]
    return shift, moments, self_moments, time_moments, pair_moments, num_points


@nb.njit(cache=True, fastmath=True, error_model="numpy")  # no zero-division branch: the loops vectorise
def edge_moments(cells, density, quadrature, shift):
    """Moments sum omega [1, x, y, xx, xy, yy] over every shared edge of every one of the `Cells`.

    Edge ``e`` is an edge of cell ``cell[e]`` bordering the partition's robot ``neighbour[e]``
    (local indices), at site distance ``dist[e] > 0`` (edges to a coincident robot are
    skipped). Each edge gets ``ceil(G len / piece_nats)`` sub-segments of the `Quadrature`'s
    Gauss-Legendre rule, omega = arc weight * phi * exp(-shift[cell]). Returns `EdgeMoments`.
    """
    vertices, counts, tags, local = cells.vertices, cells.counts, cells.tags, cells.local
    base, kernels, sites = density.base, density.kernels, density.sites
    nodes, weights, piece_nats = quadrature.edge_nodes, quadrature.edge_weights, quadrature.piece_nats
    n_cells = counts.shape[0]
    n_edges = 0
    for k in range(n_cells):
        for t in range(counts[k]):
            if tags[k, t] >= 0:
                n_edges += 1
    cell = np.empty(n_edges, dtype=np.int64)
    neighbour = np.empty(n_edges, dtype=np.int64)
    dist = np.empty(n_edges)
    moments = np.zeros((n_edges, 6))
    n_k = kernels.shape[1]
    n_nodes = nodes.shape[0]
    xs, ys = np.empty(2), np.empty(2)
    px, py = np.empty(n_nodes), np.empty(n_nodes)
    resp = np.empty((n_k, n_nodes))
    total, log_bound = np.empty(n_nodes), np.empty(n_nodes)
    e = 0
    for k in range(n_cells):
        m = counts[k]
        for t in range(m):
            if tags[k, t] < 0:
                continue
            l = local[tags[k, t]]
            d = np.hypot(sites[l, 0] - sites[k, 0], sites[l, 1] - sites[k, 1])
            if not d > 0.0:  # coincident sites: the derivative is undefined (degenerate)
                continue
            t1 = t + 1 if t + 1 < m else 0
            xs[0], ys[0] = vertices[k, t, 0], vertices[k, t, 1]
            xs[1], ys[1] = vertices[k, t1, 0], vertices[k, t1, 1]
            dx, dy = xs[1] - xs[0], ys[1] - ys[0]
            length = np.hypot(dx, dy)
            bound = _piece_bound(xs, ys, density, quadrature.relevance_nats)
            n = max(1, int(np.ceil(bound * length / piece_nats)))
            cell[e], neighbour[e], dist[e] = k, l, d
            for sub in range(n):
                for p in range(n_nodes):
                    s = (sub + nodes[p]) / n
                    px[p], py[p] = xs[0] + s * dx, ys[0] + s * dy
                _kernel_block(px, py, kernels, base, resp, total, log_bound)
                for p in range(n_nodes):
                    omega = weights[p] * length / n * np.exp(log_bound[p] - shift[k]) / total[p]
                    x, y = px[p], py[p]
                    moments[e, 0] += omega
                    moments[e, 1] += omega * x
                    moments[e, 2] += omega * y
                    moments[e, 3] += omega * x * x
                    moments[e, 4] += omega * x * y
                    moments[e, 5] += omega * y * y
            e += 1
    return EdgeMoments(cell[:e], neighbour[:e], dist[:e], moments[:e])


# -- derivative assembly (docs/maths.md §5) ----------------------------------------------


@nb.njit(cache=True)
def _interior(mom, c, p, m, two_a, dm_out, dc_out):
    """int_V dphi/dp_l and (1/m) int_V (q - c) dphi/dp_l from mom = int phi r_l [1, q, qq^T].

    dm = -(M1 - M0 p_l)^T 2A;  dc = -(M2 - c M1^T - M1 p_l^T + M0 c p_l^T) 2A / m.
    """
    r0, r1 = mom[1] - mom[0] * p[0], mom[2] - mom[0] * p[1]
    dm_out[0] = -(r0 * two_a[0, 0] + r1 * two_a[1, 0])
    dm_out[1] = -(r0 * two_a[0, 1] + r1 * two_a[1, 1])
    m2 = ((mom[3], mom[4]), (mom[4], mom[5]))
    m1 = (mom[1], mom[2])
    for a in range(2):
        k0 = m2[a][0] - c[a] * m1[0] - m1[a] * p[0] + mom[0] * c[a] * p[0]
        k1 = m2[a][1] - c[a] * m1[1] - m1[a] * p[1] + mom[0] * c[a] * p[1]
        dc_out[a, 0] = -(k0 * two_a[0, 0] + k1 * two_a[1, 0]) / m
        dc_out[a, 1] = -(k0 * two_a[0, 1] + k1 * two_a[1, 1]) / m


@nb.njit(cache=True)
def assemble(area, edges, density, velocities, dead, full_time, pairwise):
    """Position and time derivatives of every cell's mass and centroid (docs/maths.md §5).

    From the `AreaMoments` and `EdgeMoments` (scaled by exp(-shift)); the mass derivatives come
    back in true units, the centroid's scale-free. ``full_time`` adds the moving shared edges
    to the time derivative (time_mode "full"). ``dead`` cells (no mass, or degenerate) get zeros.

    Returns dm_self (n, 2), dc_self (n, 2, 2), dm_dt (n,), dc_dt (n, 2), with ``pairwise``
    dm_all (n, n, 2), dc_all (n, n, 2, 2) (``[k, l]`` = d/dp_l of cell k), then dlog_self
    (n, 2) and dlog_dt (n,): dm_self / m and dm_dt / m, taken before the scale is applied,
    so they are finite even where exp(shift) is not (zero for dead cells).
    """
    moments, self_moments, time_moments, shift = area.moments, area.self_moments, area.time_moments, area.shift
    pair_moments = area.pair_moments
    e_cell, e_nb, e_dist, e_moments = edges.cell, edges.neighbour, edges.dist, edges.moments
    sites, two_a = density.sites, density.two_a
    n = moments.shape[0]
    dm_self, dc_self = np.zeros((n, 2)), np.zeros((n, 2, 2))
    dm_dt, dc_dt = np.zeros(n), np.zeros((n, 2))
    n_pair = n if pairwise else 0
    dm_all, dc_all = np.zeros((n, n_pair, 2)), np.zeros((n, n_pair, 2, 2))
    mass = moments[:, 0]
    c = np.empty((n, 2))
    for k in range(n):
        if mass[k] > 0.0:
            c[k, 0], c[k, 1] = moments[k, 1] / mass[k], moments[k, 2] / mass[k]
        else:
            c[k, 0], c[k, 1] = sites[k, 0], sites[k, 1]
    dm_tmp, dc_tmp = np.empty(2), np.empty((2, 2))
    for k in range(n):
        if dead[k]:
            continue
        _interior(self_moments[k], c[k], sites[k], mass[k], two_a, dm_self[k], dc_self[k])
        dm_dt[k] = -time_moments[k, 0]
        dc_dt[k, 0] = -(time_moments[k, 1] - c[k, 0] * time_moments[k, 0]) / mass[k]
        dc_dt[k, 1] = -(time_moments[k, 2] - c[k, 1] * time_moments[k, 0]) / mass[k]
        if pairwise:
            for l in range(n):
                _interior(pair_moments[k, l], c[k], sites[l], mass[k], two_a, dm_all[k, l], dc_all[k, l])
    for e in range(e_cell.shape[0]):
        k, l = e_cell[e], e_nb[e]
        if dead[k]:
            continue
        inv = 1.0 / e_dist[e]
        mom = e_moments[e]
        m_k = mass[k]
        e1 = (mom[1], mom[2])
        e2 = ((mom[3], mom[4]), (mom[4], mom[5]))
        qc = (e1[0] - mom[0] * c[k, 0], e1[1] - mom[0] * c[k, 1])  # int phi (q - c)
        for a in range(2):
            # self: (1/n) int phi (q - p_k)^T ; neighbour: (1/n) int phi (p_l - q)^T
            self_m = (e1[a] - mom[0] * sites[k, a]) * inv
            nb_m = (mom[0] * sites[l, a] - e1[a]) * inv
            dm_self[k, a] += self_m
            dm_tmp[a] = nb_m
            for b in range(2):
                qc_q = e2[a][b] - c[k, a] * e1[b]  # int phi (q - c) q^T
                self_c = (qc_q - qc[a] * sites[k, b]) * inv / m_k
                nb_c = (qc[a] * sites[l, b] - qc_q) * inv / m_k
                dc_self[k, a, b] += self_c
                dc_tmp[a, b] = nb_c
                if pairwise:
                    dc_all[k, k, a, b] += self_c
                    dc_all[k, l, a, b] += nb_c
            if pairwise:
                dm_all[k, k, a] += self_m
                dm_all[k, l, a] += nb_m
        if full_time:
            dm_dt[k] += dm_tmp[0] * velocities[l, 0] + dm_tmp[1] * velocities[l, 1]
            for a in range(2):
                dc_dt[k, a] += dc_tmp[a, 0] * velocities[l, 0] + dc_tmp[a, 1] * velocities[l, 1]
    # the mass derivatives relative to the mass (d log m), free of the scale exp(shift)
    dlog_self, dlog_dt = np.zeros((n, 2)), np.zeros(n)
    for k in range(n):
        if not dead[k]:
            dlog_self[k, 0], dlog_self[k, 1] = dm_self[k, 0] / mass[k], dm_self[k, 1] / mass[k]
            dlog_dt[k] = dm_dt[k] / mass[k]
    for k in range(n):
        scale = np.exp(shift[k])
        dm_self[k] *= scale
        dm_dt[k] *= scale
        if pairwise:
            dm_all[k] *= scale
    return dm_self, dc_self, dm_dt, dc_dt, dm_all, dc_all, dlog_self, dlog_dt


@nb.njit(cache=True)
def _area_moments(triangles, n_sub, wide, quadrature, density, time_velocity, sources, derivatives, pairwise):
    """`area_moments` of one partition as `AreaMoments`."""
    # plain arguments: the moment sums are fastmath reductions, whose last bits follow how LLVM
    # vectorises this exact loop
    shift, moments, self_moments, time_moments, pair_moments, points = area_moments(
        triangles.corners,
        triangles.owner,
        n_sub,
        wide,
        density.sites.shape[0],
        quadrature.area_rule,
        quadrature.wide_rule,
        density.base,
        density.kernels,
        density.sites,
        time_velocity,
        sources,
        derivatives,
        pairwise,
    )
    return AreaMoments(shift, moments, self_moments, time_moments, pair_moments, points)


@nb.njit(cache=True)
def partition_integrals(cells, triangles, density, quadrature, request, velocities):
    """`subdivisions`, `area_moments`, `edge_moments` and `assemble` for one partition: its
    `Integrals`, from its `Cells`, `Triangles`, `PartitionDensity` and (n, 2) velocities.

    Masses past float64's range come back as inf (and their derivatives inf or NaN); the
    caller works from ``log_mass`` and the scale-free ``dlog_mass_*`` there.
    """
    sites, two_a = density.sites, density.two_a
    derivatives, time_mode, pairwise = request.derivatives, request.time_mode, request.pairwise
    n = sites.shape[0]
    n_sub, wide = subdivisions(triangles, density.kernels, quadrature)
    time_velocity = np.zeros((n, 2))
    sources = np.zeros((n, n), dtype=np.bool_)
    if derivatives and time_mode != 0:
        time_velocity = velocities @ two_a  # 2 A v_l (A symmetric)
        for k in range(n):
            for l in range(n):
                sources[k, l] = l != k and (cells.adjacent[k, l] or not (request.neighbours_only and time_mode == 1))
    # A literal False compiles area_moments without its pairwise branches (the env's case).
    if pairwise:
        area = _area_moments(triangles, n_sub, wide, quadrature, density, time_velocity, sources, derivatives, pairwise)
    else:
        area = _area_moments(triangles, n_sub, wide, quadrature, density, time_velocity, sources, derivatives, False)
    shift, moments, points = area.shift, area.moments, area.num_points
    mass, log_mass, centroid = np.empty(n), np.empty(n), np.empty((n, 2))
    dead = cells.degenerate.copy()
    for k in range(n):
        m = moments[k, 0]
        if m > 0.0:
            mass[k] = m * np.exp(shift[k])
            log_mass[k] = np.log(m) + shift[k]
            centroid[k, 0], centroid[k, 1] = moments[k, 1] / m, moments[k, 2] / m
        else:
            mass[k], log_mass[k] = 0.0, -np.inf
            centroid[k, 0], centroid[k, 1] = sites[k, 0], sites[k, 1]
            dead[k] = True
    if not derivatives:
        e1, e2, e3 = np.zeros(0), np.zeros((0, 2)), np.zeros((0, 2, 2))
        pair_m, pair_c = np.zeros((0, 0, 2)), np.zeros((0, 0, 2, 2))
        return Integrals(mass, log_mass, centroid, points, e2, e3, e1, e2, pair_m, pair_c, e2, e1)
    edges = edge_moments(cells, density, quadrature, shift)
    dm_self, dc_self, dm_dt, dc_dt, dm_all, dc_all, dlog_self, dlog_dt = assemble(
        area, edges, density, velocities, dead, time_mode == 2, pairwise
    )
    return Integrals(
        mass, log_mass, centroid, points, dm_self, dc_self, dm_dt, dc_dt, dm_all, dc_all, dlog_self, dlog_dt
    )
