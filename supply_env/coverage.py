"""Cell masses, centroids, costs and their derivatives: the quantities of eqs. (3), (9), (10).

`evaluate` is the one entry point: given a `Scenario` and robot positions it builds the
Voronoi cells of every partition (`supply_env.geometry`), integrates the log-space density
(`supply_env.density`) over them with adaptive quadrature (`supply_env.quadrature`), and
returns a `Coverage` of arrays indexed ``[j, i]`` (partition, robot).

Derivatives follow SPEC §3 (the corrected appendix). For a cell V = V_i^j with mass m and
centroid c, and e_il the edge shared with neighbour l at distance n_il = |p_l - p_i|::

    dm/dp_l = int_V dphi/dp_l + [l in N_i] (1/n_il) int_{e_il} phi (p_l - q)^T ds        (l != i)
    dm/dp_i = int_V dphi/dp_i + sum_{l in N_i} (1/n_il) int_{e_il} phi (q - p_i)^T ds
    dc/dp_l = (1/m) [int_V (q - c) dphi/dp_l + [l in N_i] (1/n_il) int_{e_il} phi (q - c)(p_l - q)^T ds]
    dc/dp_i = (1/m) [int_V (q - c) dphi/dp_i + sum_{l in N_i} (1/n_il) int_{e_il} phi (q - c)(q - p_i)^T ds]
    dJ/dp_i = m (p_i - c)^T (I - dc/dp_i) + 1/2 |p_i - c|^2 dm/dp_i
    dJ/dt   = 1/2 |p_i - c|^2 dm/dt - m (p_i - c)^T dc/dt

with ``dphi/dp_l = -2 phi r_l (q - p_l)^T A``. All the area integrals reduce to the moments
``int_V phi r_l [1, q, q q^T]`` and the edge integrals to ``int_e phi [1, q, q q^T] ds``.

Numerics: each cell's integrand is scaled by ``exp(-max log phi)`` over its quadrature points,
so no intermediate overflows or underflows; only the returned masses and costs carry the
scale (they are real: masses span ~1e-19 ... 1e7 on the paper's scenarios).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from supply_env import density, quadrature
from supply_env.geometry import BOUNDARY, voronoi_cells
from supply_env.scenario import Scenario

__all__ = ["Coverage", "evaluate", "TIME_MODES"]

#: Time-derivative modes (SPEC §3): "paper" (domain held fixed, all robots of the partition),
#: "full" (adds the moving shared edges), "none" (zero).
TIME_MODES = ("paper", "full", "none")


@dataclass(frozen=True, eq=False)
class Coverage:
    """Everything `evaluate` computes, as float64 arrays indexed ``[j, i]`` (partition, robot).

    Non-members (``member[j, i]`` False) have zero mass, cost and derivatives, and their
    centroid is their own position. The same holds for an empty cell (mass exactly 0).

    Attributes:
        member: (M, N) bool, eq. (5).
        mass: (M, N) m_i^j, eq. (3).
        centroid: (M, N, 2) c_i^j, eq. (3).
        cost: (M, N) J_i^j = 1/2 m |p_i - c|^2, eq. (9).
        total_cost: J, eq. (9): the sum of ``cost``.
        neighbours: (M, N, N) bool, robots i and l share a Voronoi edge in partition j.
        degenerate: (M, N) bool, the robot coincides with another robot of the partition; its
            cell is split by a fixed-direction bisector (`supply_env.geometry.voronoi_cells`).
            There the cells jump with the direction of any motion, so the derivatives are
            undefined: every derivative of such a cell (self, time, its ``[j, i]`` rows of the
            ``*_all`` arrays, and ``dcost_dp``, ``dcost_dt``) is set to 0, so partition j adds
            nothing to the QP controller's normal ``a_i`` (``a_i = 0``, hence ``u = 0``, if
            degenerate in all its partitions). Mass, centroid and cost are still the integrals
            over the split cell.
        cells: ``cells[j][i]`` the (V, 2) counter-clockwise cell polygon, or None.
        num_points: (M, N) int, area quadrature points used on each cell.
        dmass_dp, dcentroid_dp, dcost_dp: (M, N, 2), (M, N, 2, 2), (M, N, 2) self derivatives
            d/dp_i (``dcentroid_dp[j, i]`` rows are components of c, columns of p).
        dmass_dt, dcentroid_dt, dcost_dt: (M, N), (M, N, 2), (M, N) time derivatives given the
            other robots' velocities.
        dmass_dp_all, dcentroid_dp_all: (M, N, N, 2), (M, N, N, 2, 2): ``[j, i, l]`` is
            d(m_i^j)/dp_l and d(c_i^j)/dp_l for every robot l (the diagonal is the self term).
    """

    member: np.ndarray
    mass: np.ndarray
    centroid: np.ndarray
    cost: np.ndarray
    total_cost: float
    neighbours: np.ndarray
    degenerate: np.ndarray
    cells: tuple
    num_points: np.ndarray
    dmass_dp: np.ndarray | None = None
    dcentroid_dp: np.ndarray | None = None
    dcost_dp: np.ndarray | None = None
    dmass_dt: np.ndarray | None = None
    dcentroid_dt: np.ndarray | None = None
    dcost_dt: np.ndarray | None = None
    dmass_dp_all: np.ndarray | None = None
    dcentroid_dp_all: np.ndarray | None = None
    time_mode: str = field(default="paper")


def _check_points(name: str, value, n: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a numeric array of shape ({n}, 2), got {value!r}") from exc
    if arr.shape != (n, 2):
        raise ValueError(f"{name} must have shape ({n}, 2), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        k = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise ValueError(f"{name}[{k}] must be finite, got {arr[k].tolist()}")
    return arr


# Fan triangles across which log phi may change by more than this many nats are first
# split coarsely, and pieces whose density is below exp(-_PRUNE_NATS) times the cell's peak are
# dropped before the fine rule is applied (they hold < 1e-20 of the cell's mass). This keeps
# large arenas (log phi spanning hundreds of nats) cheap; on the paper's square it rarely acts.
_PRUNE_RANGE = 100.0
_PRUNE_NATS = 60.0
_PRUNE_STEP = 25.0  # nats per piece of the coarse split
# Most coarse pieces one partition may need (a 10 m arena with sigma = 0.12 needs ~4e4). A
# density far sharper than its region (e.g. Sigma = 1e-10 I) would need ~1e20 and hang.
_MAX_PIECES = 2e6
# log of the largest float64: a cell mass beyond exp(this) is not representable.
_LOG_FLOAT64_MAX = float(np.log(np.finfo(np.float64).max))


def _fan_triangles(cells):
    """Fan triangles of all cells: corners a, b, c (T, 2) each and owning cell (T,)."""
    a_list, b_list, c_list, owner = [], [], [], []
    for k, cell in enumerate(cells):
        v = cell.vertices
        if len(v) < 3:
            continue
        t = len(v) - 2
        a_list.append(np.broadcast_to(v[0], (t, 2)))
        b_list.append(v[1:-1])
        c_list.append(v[2:])
        owner.append(np.full(t, k))
    if not a_list:
        empty = np.empty((0, 2))
        return empty, empty, empty, np.empty(0, dtype=np.int64)
    return np.concatenate(a_list), np.concatenate(b_list), np.concatenate(c_list), np.concatenate(owner)


def _longest_side(a, b, c):
    return np.sqrt(np.max([np.sum((b - a) ** 2, 1), np.sum((c - a) ** 2, 1), np.sum((c - b) ** 2, 1)], axis=0))


class _PartitionDensity:
    """The density of one partition, in the absolute coordinates the cells use."""

    def __init__(self, origin, base, kernels, precision, demand_location, sites):
        self.origin, self.base, self.kernels = origin, base, kernels
        self.mu, self.sites = demand_location, sites
        self.precision_norm = float(np.linalg.norm(precision, 2))

    def log_phi(self, q: np.ndarray) -> np.ndarray:
        return density.log_density(q - self.origin, self.base, self.kernels)

    def gradient_bound(self, corners: np.ndarray) -> np.ndarray:
        """(T,) bound on |grad log phi| over each piece with (T, k, 2) corners."""
        return density.local_gradient_bound(corners - self.origin, self.kernels, self.precision_norm, self.mu, self.sites)


def _triangle_bound(dens: _PartitionDensity, a, b, c) -> np.ndarray:
    if len(a) == 0:
        return np.empty(0)
    return dens.gradient_bound(np.stack([a, b, c], axis=1))


def _prune(a, b, c, owner, n_cells, dens: _PartitionDensity):
    """Split triangles over which log phi spans > _PRUNE_RANGE and drop negligible pieces.

    Each piece's log phi is within ``G * h_piece`` of its value at the centroid (G bounds the
    gradient on the piece), which gives a rigorous upper bound; the cell's peak is at least
    the largest centroid value. Pieces whose upper bound is _PRUNE_NATS below the peak are
    dropped. Returns the triangles to integrate and their gradient bounds.
    """
    bound = _triangle_bound(dens, a, b, c)
    longest = _longest_side(a, b, c)
    big = bound * longest > _PRUNE_RANGE
    if not np.any(big):
        return a, b, c, owner, bound
    small = ~big
    n_float = np.ceil(bound[big] * longest[big] / _PRUNE_STEP)
    with np.errstate(over="ignore"):  # inf pieces are rejected just below
        pieces = float(np.sum(n_float * n_float))
    if not pieces <= _MAX_PIECES:  # (also catches inf and NaN)
        raise ValueError(
            f"the density of eqs. (6)-(8) is too sharp to integrate on this region: log phi may change "
            f"by {float(np.max(bound * longest)):.3g} nats across one cell (||Sigma^-1 / sigma||_2 = "
            f"{dens.precision_norm:.3g} per m^2); the quadrature would need {pieces:.3g} pieces (limit "
            f"{_MAX_PIECES:.0e}). Use a larger sigma or Sigma, or a smaller region."
        )
    n_coarse = n_float.astype(np.int64)
    ba, bb, bc, bo = a[big], b[big], c[big], owner[big]
    pieces = []
    for n in np.unique(n_coarse):
        sel = n_coarse == n
        ref = quadrature.subtriangles(int(n))  # (S, 3, 2)
        e1, e2 = bb[sel] - ba[sel], bc[sel] - ba[sel]
        corners = ba[sel][:, None, None, :] + ref[None, :, :, :1] * e1[:, None, None, :] + ref[None, :, :, 1:] * e2[:, None, None, :]
        pieces.append((corners.reshape(-1, 3, 2), np.repeat(bo[sel], len(ref))))
    corners = np.concatenate([pc for pc, _ in pieces])
    qa, qb, qc = corners[:, 0], corners[:, 1], corners[:, 2]
    qo = np.concatenate([po for _, po in pieces])
    q_bound = dens.gradient_bound(corners)
    slack = q_bound * _longest_side(qa, qb, qc)
    # peak estimate per cell from the centroids of the pieces and of the small triangles
    values = dens.log_phi(np.concatenate([corners.mean(axis=1), (a[small] + b[small] + c[small]) / 3.0]))
    peak = np.full(n_cells, -np.inf)
    np.maximum.at(peak, np.concatenate([qo, owner[small]]), values)
    keep = values[: len(qa)] + slack >= peak[qo] - _PRUNE_NATS
    return (
        np.concatenate([a[small], qa[keep]]),
        np.concatenate([b[small], qb[keep]]),
        np.concatenate([c[small], qc[keep]]),
        np.concatenate([owner[small], qo[keep]]),
        np.concatenate([bound[small], q_bound[keep]]),
    )


def _area_points(cells, tau: float, dens: _PartitionDensity):
    """All area quadrature points of a partition.

    Returns points (P, 2), weights (P,), owning cell (P,), and the blocks
    ``(start, triangles, points_per_triangle, owning cell of each triangle)``: triangles are
    grouped by their subdivision n, so each group is one broadcast over the cached reference
    rule and its points form a (triangles, points_per_triangle) block.
    """
    a, b, c, owner = _fan_triangles(cells)
    if len(a) == 0:
        return np.empty((0, 2)), np.empty(0), np.empty(0, dtype=np.int64), []
    a, b, c, owner, bound = _prune(a, b, c, owner, len(cells), dens)
    e1, e2 = b - a, c - a
    area2 = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    n = np.maximum(1, np.ceil(bound * _longest_side(a, b, c) / tau)).astype(np.int64)
    keep = area2 > 0.0
    xs, ys, wts, ids, blocks = [], [], [], [], []
    start = 0
    for n_sub in np.unique(n[keep]):
        sel = np.flatnonzero(keep & (n == n_sub))
        ref_pts, ref_w = quadrature.triangle_rule(int(n_sub), quadrature.AREA_ORDER)
        u, v = ref_pts[:, 0], ref_pts[:, 1]
        xs.append((a[sel, :1] + np.multiply.outer(e1[sel, 0], u) + np.multiply.outer(e2[sel, 0], v)).reshape(-1))
        ys.append((a[sel, 1:] + np.multiply.outer(e1[sel, 1], u) + np.multiply.outer(e2[sel, 1], v)).reshape(-1))
        wts.append(np.multiply.outer(area2[sel], ref_w).reshape(-1))
        ids.append(np.repeat(owner[sel], len(ref_w)))
        blocks.append((start, len(sel), len(ref_w), owner[sel]))
        start += len(sel) * len(ref_w)
    pts = np.stack([np.concatenate(xs), np.concatenate(ys)], axis=1)
    return pts, np.concatenate(wts), np.concatenate(ids), blocks


def _edge_points(starts: np.ndarray, ends: np.ndarray, tau: float, dens: _PartitionDensity):
    """Gauss-Legendre points on many segments: points (P, 2), arc weights (P,), segment id (P,)."""
    d = ends - starts
    length = np.hypot(d[:, 0], d[:, 1])
    bound = dens.gradient_bound(np.stack([starts, ends], axis=1))
    n = np.maximum(1, np.ceil(bound * length / tau)).astype(np.int64)
    seg = np.repeat(np.arange(len(n)), n)  # owner of each sub-segment
    first = np.repeat(np.cumsum(n) - n, n)
    k = np.arange(len(seg)) - first  # index of the sub-segment within its segment
    nodes, w = quadrature.segment_rule(1)
    t = (k[:, None] + nodes[None, :]) / n[seg][:, None]  # (S, order)
    pts = starts[seg][:, None, :] + t[..., None] * d[seg][:, None, :]
    wts = (w[None, :] * (length / n)[seg][:, None]).reshape(-1)
    return pts.reshape(-1, 2), wts, np.repeat(seg, len(nodes))


def _moment_basis(points: np.ndarray) -> np.ndarray:
    """[1, x, y, xx, xy, yy] per point: (P, 6)."""
    x, y = points[:, 0], points[:, 1]
    return np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=1)


def _split_moments(mom: np.ndarray):
    """(..., 6) moments -> zeroth (...), first (..., 2), second (..., 2, 2)."""
    m0 = mom[..., 0]
    m1 = mom[..., 1:3]
    m2 = np.stack([mom[..., 3], mom[..., 4], mom[..., 4], mom[..., 5]], axis=-1).reshape(mom.shape[:-1] + (2, 2))
    return m0, m1, m2


def evaluate(
    scenario: Scenario,
    positions,
    velocities=None,
    *,
    derivatives: bool = False,
    time_mode: str = "paper",
    tau: float | None = None,
    neighbours_only: bool = False,
    cell_positions=None,
) -> Coverage:
    """Masses, centroids and costs of every robot's cell in every partition (eqs. 3, 9).

    Args:
        scenario: the problem data (region, demands, supplies, sigma, Sigma).
        positions: (N, 2) robot positions (inside the region).
        velocities: (N, 2) the robots' velocities of the previous step, used only for the
            time derivatives (a robot's own velocity is never used). None means zero.
        derivatives: also compute the position and time derivatives of SPEC §3.
        time_mode: "paper" (appendix: domain held fixed, density change from every other
            robot of the partition), "full" (also the motion of the shared edges), or "none".
        tau: quadrature accuracy, the largest change of log-density across one
            sub-triangle; smaller is more accurate (error ~ tau^10, points ~ 1/tau^2).
            None uses `quadrature.DEFAULT_TAU`.
        neighbours_only: with time_mode "paper", sum the time derivative over Voronoi
            neighbours only, as the paper's appendix literally writes (SPEC §3 explains why
            the default sums over the whole partition).
        cell_positions: (N, 2) positions that generate the Voronoi cells, if not
            ``positions`` (the density always uses ``positions``). Holding the cells fixed
            while moving the density's robots is the domain-fixed variation that the "paper"
            time derivative describes; tests use it to check that derivative.

    Returns:
        A `Coverage`.

    Raises:
        TypeError, ValueError: invalid arguments (the message names the argument and value).
        ValueError: the density is too sharp to integrate on the region (the coarse split
            would need over 2e6 pieces: log phi changing by some 1e4 nats across a cell, e.g.
            ``Sigma = 1e-10 I``); it used to hang.
        FloatingPointError: a cell mass, cost or derivative exceeds float64's range (1.8e308),
            i.e. log phi > 709 somewhere, roughly ``|q - p|^2 / sigma > 709`` between a point q
            of the region near the demand and the robots nearest it. With ``sigma = 0.12``,
            ``Sigma = I``: all robots bunched in one corner of a 7 m square, the demand in the
            opposite corner (6.5 m still fits: 1.8e282); the 9 m x 3 m hardware arena peaks at
            ~2e305 with the whole team in one corner.
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a supply_env.Scenario, got {type(scenario).__name__}")
    n_robots, n_demands = scenario.num_robots, scenario.num_demands
    p = _check_points("positions", positions, n_robots)
    outside = ~scenario.contains(p)
    if np.any(outside):
        k = int(np.flatnonzero(outside)[0])
        raise ValueError(f"positions[{k}] = {p[k].tolist()} lies outside the region")
    cell_p = p if cell_positions is None else _check_points("cell_positions", cell_positions, n_robots)
    v = np.zeros((n_robots, 2)) if velocities is None else _check_points("velocities", velocities, n_robots)
    if time_mode not in TIME_MODES:
        raise ValueError(f"time_mode must be one of {TIME_MODES}, got {time_mode!r}")
    tau = quadrature.DEFAULT_TAU if tau is None else tau
    if isinstance(tau, bool) or not isinstance(tau, (int, float, np.floating, np.integer)) or not np.isfinite(tau) or tau <= 0:
        raise ValueError(f"tau must be a finite number > 0, got {tau!r}")
    tau = float(tau)

    member = scenario.membership
    total_demand = scenario.total_demand
    weights = scenario.kernel_weights
    precision = scenario.precision
    two_a = 2.0 * precision
    # Work relative to the region's centre: keeps the affine constants of `density` small.
    origin = scenario.region.mean(axis=0)
    p_rel = p - origin

    shape = (n_demands, n_robots)
    mass = np.zeros(shape)
    centroid = np.broadcast_to(p, (n_demands, n_robots, 2)).copy()
    neighbours = np.zeros((n_demands, n_robots, n_robots), dtype=bool)
    degenerate = np.zeros(shape, dtype=bool)
    num_points = np.zeros(shape, dtype=np.int64)
    cells_out = []
    if derivatives:
        dm_all = np.zeros((n_demands, n_robots, n_robots, 2))
        dc_all = np.zeros((n_demands, n_robots, n_robots, 2, 2))
        dm_dt = np.zeros(shape)
        dc_dt = np.zeros((n_demands, n_robots, 2))

    for j in range(n_demands):
        idx = np.flatnonzero(member[j])
        if idx.size == 0 or total_demand[j] <= 0.0:
            member[j] = False
            cells_out.append(tuple([None] * n_robots))
            continue
        cells = voronoi_cells(scenario.region, cell_p, idx)
        row = [None] * n_robots
        for cell in cells:
            row[cell.robot] = cell.vertices
        cells_out.append(tuple(row))
        sites = p_rel[idx]
        mu = scenario.demand_locations[j] - origin
        base, kernels = density.affine_terms(precision, mu, total_demand[j], sites, weights[j, idx])
        dens = _PartitionDensity(origin, base, kernels, precision, mu, sites)
        n_cells = len(idx)

        # --- area integrals ------------------------------------------------------------
        # (cell polygons are in absolute coordinates; the density works relative to origin)
        pts, wts, owner, blocks = _area_points(cells, tau, dens)
        pts -= origin
        if derivatives:
            log_phi, resp = density.log_density_and_responsibilities(pts, base, kernels)
        else:
            log_phi = density.log_density(pts, base, kernels)
        # per-cell scale: the largest log phi over the cell's points (from per-triangle maxima)
        shift = np.full(n_cells, -np.inf)
        for start, n_tri, per_tri, tri_owner in blocks:
            tri_max = log_phi[start : start + n_tri * per_tri].reshape(n_tri, per_tri).max(axis=1)
            np.maximum.at(shift, tri_owner, tri_max)
        shift[~np.isfinite(shift)] = 0.0  # empty cells
        omega = wts * np.exp(log_phi - shift[owner])
        m_scaled = np.bincount(owner, weights=omega, minlength=n_cells)
        first = np.stack(
            [np.bincount(owner, weights=omega * pts[:, k], minlength=n_cells) for k in (0, 1)], axis=1
        )
        has_mass = m_scaled > 0.0
        c_rel = np.where(has_mass[:, None], first / np.where(has_mass, m_scaled, 1.0)[:, None], sites)
        num_points[j, idx] = np.bincount(owner, minlength=n_cells)
        # log m = log m_scaled + shift: past float64's range say so, rather than return inf
        # masses (and inf * 0 = NaN costs and derivatives)
        log_mass = np.log(np.where(has_mass, m_scaled, 1.0)) + shift
        if np.max(log_mass) > _LOG_FLOAT64_MAX:
            k = int(np.argmax(log_mass))
            raise FloatingPointError(
                f"the cell mass of robot {int(idx[k])} in partition {j} is about 10^{log_mass[k] / np.log(10):.1f}, "
                f"which exceeds float64's range (1.8e308): the density of eqs. (6)-(8) grows like "
                f"exp(|q - p|^2 / sigma) away from the robots, too fast for this region (diameter "
                f"{scenario.diameter:.3g}, sigma = {scenario.sigma:.3g})"
            )
        mass[j, idx] = m_scaled * np.exp(shift)
        centroid[j, idx] = c_rel + origin
        for cell in cells:
            nb = cell.tags[cell.tags != BOUNDARY]
            neighbours[j, cell.robot, nb] = True
            degenerate[j, cell.robot] = cell.degenerate

        if not derivatives:
            continue

        # Moments int_V phi r_l [1, q, qq^T] for every (cell, l): per block of equal
        # triangles one batched product (triangles, l, points) @ (triangles, points, 6).
        basis = _moment_basis(pts) * omega[:, None]
        mom = np.zeros((n_cells, n_cells, 6))  # [cell, l, b]
        for start, n_tri, per_tri, tri_owner in blocks:
            stop = start + n_tri * per_tri
            r_blk = resp[:, start:stop].reshape(n_cells, n_tri, per_tri).transpose(1, 0, 2)
            np.add.at(mom, tri_owner, r_blk @ basis[start:stop].reshape(n_tri, per_tri, 6))
        m0, m1, m2 = _split_moments(mom)
        # interior parts, eq. for dphi/dp_l: int_V dphi/dp_l = -2 A int phi r_l (q - p_l)
        dm_int = -(m1 - m0[..., None] * sites[None, :, :]) @ two_a
        c_ = c_rel[:, None, :]
        k_mat = (
            m2
            - c_[..., :, None] * m1[..., None, :]
            - m1[..., :, None] * sites[None, :, None, :]
            + m0[..., None, None] * c_[..., :, None] * sites[None, :, None, :]
        )
        safe_m = np.where(has_mass, m_scaled, 1.0)
        dc_int = -(k_mat @ two_a) / safe_m[:, None, None, None]

        # --- edge integrals over the shared edges e_il -------------------------------------
        local = {int(g): k for k, g in enumerate(idx)}
        e_cell, e_nb, e_start, e_end = [], [], [], []
        for k, cell in enumerate(cells):
            nv = len(cell.vertices)
            for t, tag in enumerate(cell.tags):
                if tag == BOUNDARY:
                    continue
                e_cell.append(k)
                e_nb.append(local[int(tag)])
                e_start.append(cell.vertices[t])
                e_end.append(cell.vertices[(t + 1) % nv])
        dm_edge = np.zeros((n_cells, n_cells, 2))
        dc_edge = np.zeros((n_cells, n_cells, 2, 2))
        if e_cell:
            e_cell, e_nb = np.array(e_cell), np.array(e_nb)
            dist = np.hypot(*(sites[e_nb] - sites[e_cell]).T)
            ok = dist > 0.0  # coincident sites: the derivative is undefined (degenerate)
            e_cell, e_nb, dist = e_cell[ok], e_nb[ok], dist[ok]
            starts, ends = np.array(e_start)[ok], np.array(e_end)[ok]
            if len(e_cell):
                q, w_e, seg = _edge_points(starts, ends, tau, dens)
                q -= origin
                lp = density.log_density(q, base, kernels)
                om = w_e * np.exp(lp - shift[e_cell][seg])
                emom = np.stack(
                    [np.bincount(seg, weights=om * b, minlength=len(e_cell)) for b in _moment_basis(q).T], axis=1
                )
                e0, e1, e2 = _split_moments(emom)
                pi, pl, cc = sites[e_cell], sites[e_nb], c_rel[e_cell]
                inv = 1.0 / dist
                # self: (1/n) int phi (q - p_i)^T ; neighbour: (1/n) int phi (p_l - q)^T
                np.add.at(dm_edge, (e_cell, e_cell), (e1 - e0[:, None] * pi) * inv[:, None])
                np.add.at(dm_edge, (e_cell, e_nb), (e0[:, None] * pl - e1) * inv[:, None])
                # int phi (q - c) q^T = e2 - c e1^T
                qc_q = e2 - cc[:, :, None] * e1[:, None, :]
                qc = e1 - e0[:, None] * cc  # int phi (q - c)
                self_term = qc_q - qc[:, :, None] * pi[:, None, :]
                nb_term = qc[:, :, None] * pl[:, None, :] - qc_q
                scale = (inv / safe_m[e_cell])[:, None, None]
                np.add.at(dc_edge, (e_cell, e_cell), self_term * scale)
                np.add.at(dc_edge, (e_cell, e_nb), nb_term * scale)

        mass_scale = np.exp(shift)[:, None, None]
        dm_full = (dm_int + dm_edge) * mass_scale
        dc_full = dc_int + dc_edge
        dead = ~has_mass | np.array([cell.degenerate for cell in cells])
        dm_full[dead] = 0.0
        dc_full[dead] = 0.0
        dm_all[np.ix_([j], idx, idx)] = dm_full[None]
        dc_all[np.ix_([j], idx, idx)] = dc_full[None]

        # --- time derivatives from the other robots' previous velocities ------------------
        if time_mode != "none":
            vel = v[idx]
            others = ~np.eye(n_cells, dtype=bool)
            if time_mode == "paper":
                dm_src, dc_src = dm_int * mass_scale, dc_int
                if neighbours_only:
                    others &= neighbours[j][np.ix_(idx, idx)]
            else:
                dm_src, dc_src = dm_full, dc_full
            sel = others[:, :, None]
            dm_t = np.einsum("ilk,lk->i", np.where(sel, dm_src, 0.0), vel)
            dc_t = np.einsum("ilab,lb->ia", np.where(sel[..., None], dc_src, 0.0), vel)
            dm_t[dead] = 0.0
            dc_t[dead] = 0.0
            dm_dt[j, idx] = dm_t
            dc_dt[j, idx] = dc_t

    offset = p[None, :, :] - centroid  # p_i - c_i^j
    sq = np.sum(offset * offset, axis=-1)
    cost = np.where(member, 0.5 * mass * sq, 0.0)
    extra = {}
    if derivatives:
        diag = np.arange(n_robots)
        dm_self = dm_all[:, diag, diag]  # (M, N, 2)
        dc_self = dc_all[:, diag, diag]  # (M, N, 2, 2)
        # dJ/dp_i = m (p - c)^T (I - dc/dp_i) + 1/2 |p - c|^2 dm/dp_i
        dcost_dp = mass[..., None] * (offset - np.einsum("mna,mnab->mnb", offset, dc_self)) + 0.5 * sq[..., None] * dm_self
        dcost_dt = 0.5 * sq * dm_dt - mass * np.einsum("mna,mna->mn", offset, dc_dt)
        live = member & ~degenerate  # undefined at coincident robots: 0 (see Coverage.degenerate)
        extra = dict(
            dmass_dp=dm_self,
            dcentroid_dp=dc_self,
            dcost_dp=np.where(live[..., None], dcost_dp, 0.0),
            dmass_dt=dm_dt,
            dcentroid_dt=dc_dt,
            dcost_dt=np.where(live, dcost_dt, 0.0),
            dmass_dp_all=dm_all,
            dcentroid_dp_all=dc_all,
        )
    for name, value in (("cost", cost), *extra.items()):
        if not np.all(np.isfinite(value)):  # masses fit float64 but a product with them did not
            raise FloatingPointError(
                f"{name} is not finite (largest cell mass {float(mass.max()):.3g}, near float64's limit "
                f"1.8e308); the density of eqs. (6)-(8) is too large on this region"
            )
    return Coverage(
        member=member,
        mass=mass,
        centroid=centroid,
        cost=cost,
        total_cost=float(cost.sum()),
        neighbours=neighbours,
        degenerate=degenerate,
        cells=tuple(cells_out),
        num_points=num_points,
        time_mode=time_mode,
        **extra,
    )
