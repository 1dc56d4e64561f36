"""Cell masses, centroids, costs and their derivatives: the quantities of eqs. (3), (9), (10).

`evaluate` is the one entry point: given a `Scenario` and robot positions it builds the
Voronoi cells of every partition (`supply_env.geometry`), integrates the log-space density
(`supply_env.density`) over them with adaptive quadrature (`supply_env.quadrature`), and
returns a `Coverage` of arrays indexed ``[j, i]`` (partition, robot).

Derivatives follow docs/maths.md §5 (the corrected appendix). For a cell V = V_i^j with mass m and
centroid c, and e_il the edge shared with neighbour l at distance n_il = |p_l - p_i|::

    dm/dp_l = int_V dphi/dp_l + [l in N_i] (1/n_il) int_{e_il} phi (p_l - q)^T ds        (l != i)
    dm/dp_i = int_V dphi/dp_i + sum_{l in N_i} (1/n_il) int_{e_il} phi (q - p_i)^T ds
    dc/dp_l = (1/m) [int_V (q - c) dphi/dp_l + [l in N_i] (1/n_il) int_{e_il} phi (q - c)(p_l - q)^T ds]
    dc/dp_i = (1/m) [int_V (q - c) dphi/dp_i + sum_{l in N_i} (1/n_il) int_{e_il} phi (q - c)(q - p_i)^T ds]
    dJ/dp_i = m (p_i - c)^T (I - dc/dp_i) + 1/2 |p_i - c|^2 dm/dp_i
    dJ/dt   = 1/2 |p_i - c|^2 dm/dt - m (p_i - c)^T dc/dt

with ``dphi/dp_l = -2 phi r_l (q - p_l)^T A``. All the area integrals reduce to the moments
``int_V phi r_l [1, q, q q^T]`` and the edge integrals to ``int_e phi [1, q, q q^T] ds``.
The time derivatives need only ``sum_l (d/dp_l) v_l``, so the velocities are folded into the
integrand: with ``s(q) = sum_{l != i} r_l (q - p_l)^T 2A v_l``, the interior part of dm/dt is
``-int_V phi s`` and of dc/dt ``-(1/m) int_V (q - c) phi s`` -- one pass, no (N, N) moments.
The loops themselves are compiled (`supply_env._kernels`).

Numerics (docs/maths.md §11): each cell's integrand is scaled by ``exp(-max log phi)`` over its
quadrature points, so no intermediate overflows or underflows. The scale is returned as
``log_mass``, with the mass derivatives relative to the mass (``dlog_mass_*``) and the cost
derivatives per unit mass (``dcost_*_over_mass``): these are finite on any arena. The
plain-unit fields carry the scale (masses span ~1e-19 ... 1e7 on the paper's scenarios,
beyond 1e308 on arenas from ~7 m with sigma 0.12; see `Coverage`). On large arenas the fan
triangles are first halved recursively and pruned (`_refine`), then split uniformly
(`_prune`), so the work near each cell's density peak grows like the log of log phi's range.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from supply_env import _kernels, density, kernel_cache, quadrature
from supply_env.geometry import voronoi_tolerances
from supply_env.scenario import Scenario
from supply_env.validation import boolean, instance, one_of, optional_positive_number, planar_points

__all__ = ["Coverage", "evaluate", "mass_weights", "TIME_MODES", "LOG_SAFE_RANGE"]

#: Time-derivative modes (docs/maths.md §5.2): "paper" (domain held fixed, all robots of the partition),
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
            d(m_i^j)/dp_l and d(c_i^j)/dp_l for every robot l (the diagonal is the self term);
            None unless `evaluate` was called with ``pairwise=True``.
        log_mass: (M, N) natural log of m_i^j (-inf for non-members and empty cells), from
            the quadrature's own per-cell scale: finite on any arena, where ``mass`` is inf
            (m > 1.8e308) or 0 (m < 4.9e-324).
        log_cost: (M, N) natural log of J_i^j (-inf where the cost is 0), likewise.
        log_total_cost: log J, the log-sum-exp of ``log_cost`` (-inf if J = 0).
        dlog_mass_dp, dlog_mass_dt: (M, N, 2), (M, N): ``dmass_dp / mass`` and
            ``dmass_dt / mass`` (the derivatives of ``log_mass``), computed before the scale
            is applied, so finite on any arena; 0 where ``dmass_*`` is 0 (non-members, empty
            and degenerate cells).
        dcost_dp_over_mass, dcost_dt_over_mass: (M, N, 2), (M, N): ``dcost_dp / mass`` and
            ``dcost_dt / mass``, likewise (``(p - c)^T (I - dc/dp) + 1/2 |p - c|^2 dlog m/dp``).
            The QP controller builds eq. (10) from these and ``log_mass`` (docs/maths.md §11).

    Plain-unit fields past float64: for a cell with ``|log_mass| > LOG_SAFE_RANGE`` (600 nats,
    a mass beyond 1e+-260) ``mass``, ``cost``, ``dmass_*`` and ``dcost_*`` are computed as
    ``exp(log_mass)`` times the per-mass fields: float64's nearest value of the exact
    quantity, i.e. +-inf past 1.8e308 and 0 or subnormal below 2.2e-308, and exactly 0 where
    the per-mass value is 0 (never NaN). ``total_cost`` is their sum (inf if any is). The log
    and per-mass fields are authoritative there. Every other cell (every cell of the paper's
    2 m square) gets the plain-unit arithmetic bit for bit as before the log fields existed.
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
    log_mass: np.ndarray | None = None
    log_cost: np.ndarray | None = None
    log_total_cost: float = -np.inf
    dlog_mass_dp: np.ndarray | None = None
    dlog_mass_dt: np.ndarray | None = None
    dcost_dp_over_mass: np.ndarray | None = None
    dcost_dt_over_mass: np.ndarray | None = None


# Fan triangles across which log phi may change by more than this many nats are first
# split coarsely, and pieces whose density is below exp(-_PRUNE_NATS) times the cell's peak are
# dropped before the fine rule is applied (they hold < 1e-20 of the cell's mass). This keeps
# large arenas (log phi spanning hundreds of nats) cheap; on the paper's square it rarely acts.
_PRUNE_RANGE = 100.0
_PRUNE_NATS = 60.0
_PRUNE_STEP = 25.0  # nats per piece of the coarse split
# Most coarse pieces one partition may need from the uniform split. Its inputs span at most
# _REFINE_RANGE nats each (see `_refine`), so this holds ~300 of them near the cells' peaks.
_MAX_PIECES = 2e6
# Fan triangles across which log phi may change by more than this are first halved
# recursively (`_refine`), dropping the halves that hold nothing, before the uniform split of
# `_prune`: on large arenas (log phi spanning up to ~3e5 nats on a 100 m square with sigma
# 0.12) the uniform split alone needs ~(range / _PRUNE_STEP)^2 pieces per triangle, 1e8 and
# more. Below this range `_refine` leaves the triangles alone, so the paper's 2 m square
# (ranges < 150 nats) and the 9 m x 3 m hardware arena (< 1600) get exactly the pieces they
# always did.
_REFINE_RANGE = 2000.0
# Largest change of log phi across one cell that `evaluate` integrates (a 100 m square with
# sigma = 0.12 has ~3.3e5). Beyond it the shared edges alone would need more than 1e6 / 12.5
# = 8e4 Gauss sub-segments each; e.g. Sigma = 1e-10 I on the 2 m square would need ~1e10.
_MAX_NATS = 1e6
# log of the largest float64: a cell mass beyond exp(this) is not representable.
_LOG_FLOAT64_MAX = float(np.log(np.finfo(np.float64).max))
#: Cells with ``|log_mass| > LOG_SAFE_RANGE`` (mass beyond 1e+-260) get their plain-unit fields
#: (mass, cost and their derivatives) from the log fields; the margin to float64's 1e+-308
#: leaves room for the derivatives' factors (|p - c|, |grad log phi|, ... up to ~1e40).
LOG_SAFE_RANGE = 600.0


def _times(scale: np.ndarray, value: np.ndarray) -> np.ndarray:
    """``scale * value`` with 0 where ``value`` is 0 (never inf * 0 = NaN): float64's nearest
    to the exact product when ``scale = exp(log m)`` overflows to inf."""
    with np.errstate(over="ignore", invalid="ignore"):
        return np.where(value == 0.0, 0.0, scale * value)


def _check_sharpness(bound, longest, precision_norm, span):
    """ValueError if log phi may change by more than _MAX_NATS across one fan triangle."""
    with np.errstate(over="ignore", invalid="ignore"):
        worst = float(np.max(bound * longest, initial=0.0))
    if not worst <= _MAX_NATS:  # (also catches inf and NaN)
        raise ValueError(
            f"the density of eqs. (6)-(8) is too sharp to integrate on this region: log phi may change "
            f"by {worst:.3g} nats across one cell (||Sigma^-1 / sigma||_2 = {precision_norm:.3g} per m^2); "
            f"the quadrature would need {worst / span:.3g} pieces along one cell edge (limit "
            f"{_MAX_NATS / span:.3g}). Use a larger sigma or Sigma, or a smaller region."
        )


def _refine(corners, owner, bound, longest, n_cells, base, kernels, precision_norm, mu, sites):
    """Halve triangles over which log phi spans > _REFINE_RANGE until none does, dropping the
    pieces that cannot matter.

    Each level splits every active triangle into its 4 midpoint children. A child's log phi
    is at most its value at the centroid plus ``G * h`` (G its local gradient bound, h its
    longest side, `density.local_gradient_bound`); the cell's peak is at least the largest
    centroid value seen. Children whose bound is _PRUNE_NATS below that peak are dropped (they
    hold < exp(-_PRUNE_NATS) of the peak density on their area), the others stay active until
    they span at most _PRUNE_STEP nats, the piece size of `_prune`'s uniform split (which
    then leaves them alone). Only the pieces near each cell's peak survive, so the work grows
    like the number of levels, log2(range / _PRUNE_STEP), not like the range squared.
    Triangles spanning at most _REFINE_RANGE are returned unchanged (and never dropped here).
    Takes and returns triangles as (T, 3, 2) corners, owner, bound, longest side, like `_prune`.
    """
    big = bound * longest > _REFINE_RANGE
    if not np.any(big):
        return corners, owner, bound, longest
    peak = np.full(n_cells, -np.inf)
    np.maximum.at(peak, owner, density.log_density(corners.mean(axis=1), base, kernels))
    out = [(corners[~big], owner[~big], bound[~big], longest[~big], np.full(int(np.sum(~big)), np.inf))]
    active = (corners[big], owner[big])
    while len(active[0]):
        tri, tri_owner = active
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        ab, bc, ca = 0.5 * (a + b), 0.5 * (b + c), 0.5 * (c + a)
        children = np.concatenate([np.stack(t, axis=1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (bc, ca, ab))])
        child_owner = np.repeat(tri_owner[None], 4, axis=0).reshape(-1)
        child_bound = density.local_gradient_bound(children, kernels, precision_norm, mu, sites)
        side = np.max(np.linalg.norm(children - np.roll(children, 1, axis=1), axis=-1), axis=1)
        value = density.log_density(children.mean(axis=1), base, kernels)
        np.maximum.at(peak, child_owner, value)
        upper = value + child_bound * side
        keep = upper >= peak[child_owner] - _PRUNE_NATS
        # once refining, go on down to the uniform split's piece size: that is where it would end
        done = keep & (child_bound * side <= _PRUNE_STEP)
        out.append((children[done], child_owner[done], child_bound[done], side[done], upper[done]))
        more = keep & ~done
        if np.sum(more) > _MAX_PIECES:
            raise ValueError(
                f"the density of eqs. (6)-(8) is too sharp to integrate on this region: the quadrature "
                f"would need {float(np.sum(more)):.3g} pieces near the cells' peaks (limit {_MAX_PIECES:.0e})"
            )
        active = (children[more], child_owner[more])
    corners, owner, bound, longest, upper = (np.concatenate(parts) for parts in zip(*out))
    # the peak only grew: drop what the final estimate shows to be negligible
    keep = upper >= peak[owner] - _PRUNE_NATS
    return corners[keep], owner[keep], bound[keep], longest[keep]


def _prune(corners, owner, bound, longest, n_cells, base, kernels, precision_norm, mu, sites):
    """Split triangles over which log phi spans > _PRUNE_RANGE and drop negligible pieces.

    Each piece's log phi is within ``G * h_piece`` of its value at the centroid (G bounds the
    gradient on the piece), which gives a rigorous upper bound; the cell's peak is at least
    the largest centroid value. Pieces whose upper bound is _PRUNE_NATS below the peak are
    dropped. Takes and returns triangles as (T, 3, 2) corners, owner, bound, longest side.
    """
    big = bound * longest > _PRUNE_RANGE
    if not np.any(big):  # `_refine` may have left nothing to split
        return corners, owner, bound, longest
    small = ~big
    n_float = np.ceil(bound[big] * longest[big] / _PRUNE_STEP)
    with np.errstate(over="ignore"):  # inf pieces are rejected just below
        pieces = float(np.sum(n_float * n_float))
    if not pieces <= _MAX_PIECES:  # (also catches inf and NaN)
        raise ValueError(
            f"the density of eqs. (6)-(8) is too sharp to integrate on this region: log phi may change "
            f"by {float(np.max(bound * longest)):.3g} nats across one cell (||Sigma^-1 / sigma||_2 = "
            f"{precision_norm:.3g} per m^2); the quadrature would need {pieces:.3g} pieces (limit "
            f"{_MAX_PIECES:.0e}). Use a larger sigma or Sigma, or a smaller region."
        )  # (after `_refine` its inputs span <= _REFINE_RANGE nats: ~300 triangles near the peaks)
    n_coarse = n_float.astype(np.int64)
    big_corners, big_owner = corners[big], owner[big]
    parts, part_owner = [], []
    for n in np.unique(n_coarse):
        sel = n_coarse == n
        ref = quadrature.subtriangles(int(n))  # (S, 3, 2)
        a = big_corners[sel, 0]
        e1, e2 = big_corners[sel, 1] - a, big_corners[sel, 2] - a
        sub = (
            a[:, None, None, :]
            + ref[None, :, :, :1] * e1[:, None, None, :]
            + ref[None, :, :, 1:] * e2[:, None, None, :]
        )
        parts.append(sub.reshape(-1, 3, 2))
        part_owner.append(np.repeat(big_owner[sel], len(ref)))
    pieces = np.concatenate(parts)
    piece_owner = np.concatenate(part_owner)
    piece_bound = density.local_gradient_bound(pieces, kernels, precision_norm, mu, sites)
    side = np.max(np.linalg.norm(pieces - np.roll(pieces, 1, axis=1), axis=-1), axis=1)
    slack = piece_bound * side
    # peak estimate per cell from the centroids of the pieces and of the small triangles
    values = density.log_density(np.concatenate([pieces.mean(axis=1), corners[small].mean(axis=1)]), base, kernels)
    peak = np.full(n_cells, -np.inf)
    np.maximum.at(peak, np.concatenate([piece_owner, owner[small]]), values)
    keep = values[: len(pieces)] + slack >= peak[piece_owner] - _PRUNE_NATS
    return (
        np.concatenate([corners[small], pieces[keep]]),
        np.concatenate([owner[small], piece_owner[keep]]),
        np.concatenate([bound[small], piece_bound[keep]]),
        np.concatenate([longest[small], side[keep]]),
    )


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
    pairwise: bool = False,
) -> Coverage:
    """Masses, centroids and costs of every robot's cell in every partition (eqs. 3, 9).

    Args:
        scenario: the problem data (region, demands, supplies, sigma, Sigma).
        positions: (N, 2) robot positions (inside the region).
        velocities: (N, 2) the robots' velocities of the previous step, used only for the
            time derivatives (a robot's own velocity is never used). None means zero.
        derivatives: also compute the position and time derivatives of docs/maths.md §5.
        time_mode: "paper" (appendix: domain held fixed, density change from every other
            robot of the partition), "full" (also the motion of the shared edges), or "none".
        tau: quadrature accuracy, nats of log-density per 8 quadrature nodes along a
            sub-triangle over 1.5 (`quadrature.piece_nats`); smaller is more accurate and
            slower (points ~ 1/tau^2). None uses `quadrature.DEFAULT_TAU`.
        neighbours_only: with time_mode "paper", sum the time derivative over Voronoi
            neighbours only, as the paper's appendix literally writes (docs/maths.md §5.2 explains why
            the default sums over the whole partition).
        cell_positions: (N, 2) positions that generate the Voronoi cells, if not
            ``positions`` (the density always uses ``positions``). Holding the cells fixed
            while moving the density's robots is the domain-fixed variation that the "paper"
            time derivative describes; tests use it to check that derivative.
        pairwise: with ``derivatives``, also return ``dmass_dp_all`` and ``dcentroid_dp_all``
            (every cell's derivative with respect to every robot of its partition). Off by
            default: they cost ~6 moments per robot at every point, and neither the
            controller nor the time derivatives need them (see the module docstring).

    Returns:
        A `Coverage`.

    Raises:
        TypeError, ValueError: invalid arguments (the message names the argument and value).
        ValueError: the density is too sharp to integrate on the region (log phi changing by
            over 1e6 nats across a cell, e.g. ``Sigma = 1e-10 I`` on the 2 m square: the edge
            integrals alone would need 8e4 Gauss pieces per edge); it used to hang.
        ValueError: ``pairwise=True`` where a pairwise mass derivative exceeds float64 (cell
            masses near 1e300 and beyond: the pairwise arrays exist in plain units only).

    Masses beyond float64 (log phi > 709 somewhere, e.g. ``sigma = 0.12`` on arenas from
    ~7 m): nothing raises. ``log_mass``, ``log_cost``, ``log_total_cost``, ``centroid``,
    ``dcentroid_*``, ``dlog_mass_*`` and ``dcost_*_over_mass`` are finite and authoritative;
    the plain-unit ``mass``, ``cost``, ``total_cost``, ``dmass_*``, ``dcost_*`` hold float64's
    nearest value of the exact quantity: +-inf past 1.8e308, 0 (or a subnormal) below
    2.2e-308 (docs/large_arenas.md).
    """
    instance("scenario", scenario, Scenario, "a supply_env.Scenario", show_type=True)
    kernel_cache.notice_if_cold()
    n_robots, n_demands = scenario.num_robots, scenario.num_demands
    p = planar_points("positions", positions, n_robots)
    outside = ~scenario.contains(p)
    if np.any(outside):
        k = int(np.flatnonzero(outside)[0])
        raise ValueError(f"positions[{k}] = {p[k].tolist()} lies outside the region")
    cell_p = p if cell_positions is None else planar_points("cell_positions", cell_positions, n_robots)
    v = np.zeros((n_robots, 2)) if velocities is None else planar_points("velocities", velocities, n_robots)
    one_of("time_mode", time_mode, TIME_MODES)
    tau = optional_positive_number("tau", tau)
    tau = quadrature.DEFAULT_TAU if tau is None else tau
    for name, flag in (("derivatives", derivatives), ("neighbours_only", neighbours_only), ("pairwise", pairwise)):
        boolean(name, flag)
    if pairwise and not derivatives:
        raise ValueError("pairwise=True needs derivatives=True (the pairwise arrays are derivatives)")

    member = scenario.membership.copy()
    total_demand = scenario.total_demand
    weights = scenario.kernel_weights
    precision = scenario.precision
    # ||A||_2 of the symmetric 2x2 A: its larger eigenvalue (np.linalg.norm(A, 2) runs an SVD)
    a00, a01, a11 = precision[0, 0], precision[0, 1], precision[1, 1]
    precision_norm = float(0.5 * (a00 + a11) + np.hypot(0.5 * (a00 - a11), a01))
    two_a = 2.0 * precision
    diameter = scenario.diameter
    # Work relative to the region's centre: keeps the affine constants of `density` small
    # (and the bisector offsets of the Voronoi cells free of cancellation).
    origin = scenario.region.mean(axis=0)
    region = scenario.region - origin
    p_rel = p - origin
    cell_rel = p_rel if cell_positions is None else cell_p - origin
    rule, wide_rule = _area_rules()
    tolerances = voronoi_tolerances(diameter)
    nodes, node_weights = quadrature.segment_rule(quadrature.EDGE_PIECES, quadrature.EDGE_ORDER)
    span = quadrature.piece_nats(tau)  # nats per sub-triangle and per edge sub-segment
    pairwise = bool(pairwise)
    time_code = {"none": 0, "paper": 1, "full": 2}[time_mode]  # as `_kernels.partition_integrals` takes it

    shape = (n_demands, n_robots)
    mass = np.zeros(shape)
    log_mass = np.full(shape, -np.inf)
    centroid = np.broadcast_to(p, (n_demands, n_robots, 2)).copy()
    neighbours = np.zeros((n_demands, n_robots, n_robots), dtype=bool)
    degenerate = np.zeros(shape, dtype=bool)
    num_points = np.zeros(shape, dtype=np.int64)
    cells_out = []
    if derivatives:
        dm_self = np.zeros((n_demands, n_robots, 2))
        dc_self = np.zeros((n_demands, n_robots, 2, 2))
        dm_dt = np.zeros(shape)
        dc_dt = np.zeros((n_demands, n_robots, 2))
        dlog_m = np.zeros((n_demands, n_robots, 2))
        dlog_m_dt = np.zeros(shape)
        if pairwise:
            dm_all = np.zeros((n_demands, n_robots, n_robots, 2))
            dc_all = np.zeros((n_demands, n_robots, n_robots, 2, 2))
    local = np.full(n_robots, -1, dtype=np.int64)  # global robot index -> index in the partition

    for j in range(n_demands):
        idx = np.flatnonzero(member[j])
        if idx.size == 0 or total_demand[j] <= 0.0:
            member[j] = False
            cells_out.append((None,) * n_robots)
            continue
        n_cells = len(idx)
        local[:] = -1
        local[idx] = np.arange(n_cells)
        sites = np.ascontiguousarray(p_rel[idx])
        mu = scenario.demand_locations[j] - origin
        base, kernels = density.affine_terms(precision, mu, total_demand[j], sites, weights[j, idx])
        reach = np.hypot(*(sites - mu).T)  # |mu - p_l|, for the local gradient bounds
        vertices, tags, counts, degen, adjacent, corners, owner, bound, longest = _kernels.partition_setup(
            region,
            np.ascontiguousarray(cell_rel[idx]),
            idx,
            local,
            *tolerances,
            kernels,
            reach,
            precision_norm,
            density.RELEVANCE_NATS,
        )
        absolute = vertices + origin
        absolute.flags.writeable = False
        row = [None] * n_robots
        for k, i in enumerate(idx):
            row[i] = absolute[k, : counts[k]]
        cells_out.append(tuple(row))
        neighbours[j][np.ix_(idx, idx)] = adjacent
        degenerate[j, idx] = degen

        # --- area integrals (eq. 3) ------------------------------------------------------
        if np.any(bound * longest > _PRUNE_RANGE):  # large arenas only
            _check_sharpness(bound, longest, precision_norm, span)
            corners, owner, bound, longest = _refine(
                corners, owner, bound, longest, n_cells, base, kernels, precision_norm, mu, sites
            )
            corners, owner, bound, longest = _prune(
                corners, owner, bound, longest, n_cells, base, kernels, precision_norm, mu, sites
            )
        (cell_mass, cell_log_mass, c_rel, points, d_m, d_c, d_m_dt, d_c_dt, d_m_all, d_c_all, d_log_m, d_log_m_dt) = (
            _kernels.partition_integrals(
                vertices,
                counts,
                tags,
                local,
                corners,
                owner,
                bound,
                longest,
                span,
                quadrature.wide_piece_nats(tau),
                rule,
                wide_rule,
                nodes,
                node_weights,
                base,
                kernels,
                reach,
                sites,
                precision_norm,
                density.RELEVANCE_NATS,
                two_a,
                np.ascontiguousarray(v[idx]),
                adjacent,
                degen,
                derivatives,
                time_code,
                neighbours_only,
                pairwise,
            )
        )
        mass[j, idx] = cell_mass
        log_mass[j, idx] = cell_log_mass
        centroid[j, idx] = c_rel + origin
        num_points[j, idx] = points
        if derivatives:
            dm_self[j, idx], dc_self[j, idx] = d_m, d_c
            dm_dt[j, idx], dc_dt[j, idx] = d_m_dt, d_c_dt
            dlog_m[j, idx], dlog_m_dt[j, idx] = d_log_m, d_log_m_dt
            if pairwise:
                dm_all[np.ix_(np.array([j]), idx, idx)] = d_m_all[None]
                dc_all[np.ix_(np.array([j]), idx, idx)] = d_c_all[None]

    log_mass = np.where(member, log_mass, -np.inf)
    # Cells whose mass lies far outside float64's comfortable range (docs/maths.md §11): their
    # plain-unit fields are rebuilt from the log and per-mass fields below, so nothing comes
    # back as inf * 0 = NaN or as a subnormal with a few digits left; all other cells keep the
    # kernels' plain-unit arithmetic bit for bit (on the paper's 2 m square: every cell).
    extreme = np.isfinite(log_mass) & (np.abs(log_mass) > LOG_SAFE_RANGE)
    offset = p[None, :, :] - centroid  # p_i - c_i^j
    sq = np.sum(offset * offset, axis=-1)
    with np.errstate(divide="ignore"):  # log 0 = -inf: a robot exactly at its centroid
        log_cost = np.where(member, np.log(0.5) + log_mass + np.log(sq), -np.inf)
    with np.errstate(over="ignore"):  # exp of a huge log mass: inf, which is the float64 answer
        scale = np.where(extreme, np.exp(np.where(extreme, log_mass, 0.0)), 1.0)
    mass = np.where(extreme, scale, mass)
    cost = np.where(member, np.where(extreme, _times(scale, 0.5 * sq), 0.5 * mass * sq), 0.0)
    extra = {}
    if derivatives:
        live = member & ~degenerate  # undefined at coincident robots: 0 (see Coverage.degenerate)
        # dJ/dp_i / m = (p - c)^T (I - dc/dp_i) + 1/2 |p - c|^2 dlog m/dp_i (and likewise d/dt)
        dcost_dp_over_mass = offset - np.einsum("mna,mnab->mnb", offset, dc_self) + 0.5 * sq[..., None] * dlog_m
        dcost_dt_over_mass = 0.5 * sq * dlog_m_dt - np.einsum("mna,mna->mn", offset, dc_dt)
        dcost_dp_over_mass = np.where(live[..., None], dcost_dp_over_mass, 0.0)
        dcost_dt_over_mass = np.where(live, dcost_dt_over_mass, 0.0)
        with np.errstate(over="ignore", invalid="ignore"):  # the extreme cells are replaced below
            # dJ/dp_i = m (p - c)^T (I - dc/dp_i) + 1/2 |p - c|^2 dm/dp_i
            dcost_dp = (
                mass[..., None] * (offset - np.einsum("mna,mnab->mnb", offset, dc_self)) + 0.5 * sq[..., None] * dm_self
            )
            dcost_dt = 0.5 * sq * dm_dt - mass * np.einsum("mna,mna->mn", offset, dc_dt)
        wide = extreme[..., None]
        extra = dict(
            dmass_dp=np.where(wide, _times(scale[..., None], dlog_m), dm_self),
            dcentroid_dp=dc_self,
            dcost_dp=np.where(
                wide, _times(scale[..., None], dcost_dp_over_mass), np.where(live[..., None], dcost_dp, 0.0)
            ),
            dmass_dt=np.where(extreme, _times(scale, dlog_m_dt), dm_dt),
            dcentroid_dt=dc_dt,
            dcost_dt=np.where(extreme, _times(scale, dcost_dt_over_mass), np.where(live, dcost_dt, 0.0)),
            dlog_mass_dp=dlog_m,
            dlog_mass_dt=dlog_m_dt,
            dcost_dp_over_mass=dcost_dp_over_mass,
            dcost_dt_over_mass=dcost_dt_over_mass,
        )
        if pairwise:
            bad = ~np.all(np.isfinite(dm_all), axis=(2, 3))
            if np.any(bad):  # the kernels return these in plain units only
                j, i = np.argwhere(bad)[0]
                raise ValueError(
                    f"pairwise=True needs the pairwise mass derivatives to fit float64, but robot {int(i)}'s "
                    f"cell mass in partition {int(j)} is exp({float(log_mass[j, i]):.6g}) (the self derivatives "
                    f"dlog_mass_dp and dcost_dp_over_mass have no such limit)"
                )
            extra.update(dmass_dp_all=dm_all, dcentroid_dp_all=dc_all)
    for name, value in (("mass", mass), ("cost", cost), *extra.items()):
        if np.any(np.isnan(value)):  # a bug, not a property of the scenario: say so loudly
            raise FloatingPointError(f"{name} holds NaN (largest log mass {float(log_mass.max()):.6g})")
    finite = log_cost[np.isfinite(log_cost)]
    log_total = float(np.logaddexp.reduce(finite)) if finite.size else -np.inf
    return Coverage(
        member=member,
        mass=mass,
        centroid=centroid,
        cost=cost,
        total_cost=float(cost.sum()),
        log_total_cost=log_total,
        neighbours=neighbours,
        degenerate=degenerate,
        cells=tuple(cells_out),
        num_points=num_points,
        time_mode=time_mode,
        log_mass=log_mass,
        log_cost=log_cost,
        **extra,
    )


def mass_weights(member: np.ndarray, mass: np.ndarray, log_mass: np.ndarray) -> np.ndarray:
    """Each robot's cell masses over its partitions, up to a positive per-robot factor.

    For weighted means over a robot's partitions (the Lloyd target ``sum_j m c / sum_j m``):
    arrays (..., M, N) as `Coverage` (or `BatchCoverage`) holds them, partitions on axis -2.
    A robot with every cell mass within ``exp(+-LOG_SAFE_RANGE)`` gets ``mass`` itself (the
    plain arithmetic, bit for bit); any other robot ``exp(log_mass - max_j log_mass)``, so its
    weights are finite and the largest is 1 where ``mass`` would be inf or 0. Non-members: 0.
    """
    extreme = np.isfinite(log_mass) & (np.abs(log_mass) > LOG_SAFE_RANGE)
    wide = np.any(extreme, axis=-2, keepdims=True)
    plain = np.where(member, mass, 0.0)
    if not np.any(wide):
        return plain
    top = np.max(np.where(member, log_mass, -np.inf), axis=-2, keepdims=True)
    scaled = np.where(member, np.exp(log_mass - np.where(np.isfinite(top), top, 0.0)), 0.0)
    return np.where(wide, scaled, plain)


def _area_rules() -> tuple[np.ndarray, np.ndarray]:
    """(R, 3) u, v, weight of the two area rules (`quadrature.area_rule`, `quadrature.wide_rule`)."""
    return quadrature.area_rule(), quadrature.wide_rule()
