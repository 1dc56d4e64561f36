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

Numerics: each cell's integrand is scaled by ``exp(-max log phi)`` over its quadrature points,
so no intermediate overflows or underflows; only the returned masses and costs carry the
scale (they are real: masses span ~1e-19 ... 1e7 on the paper's scenarios).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache

import numpy as np

from supply_env import _kernels, density, kernel_cache, quadrature
from supply_env.geometry import voronoi_tolerances
from supply_env.scenario import Scenario
from supply_env.validation import boolean, instance, one_of, optional_positive_number, planar_points

__all__ = ["Coverage", "evaluate", "TIME_MODES"]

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
        log_mass: (M, N) natural log of ``mass`` (-inf for non-members and empty cells), from
            the quadrature's own scale, so it stays finite where ``mass`` would underflow to 0.
        log_cost: (M, N) natural log of ``cost`` (-inf where the cost is 0), likewise.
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


def _prune(corners, owner, bound, longest, n_cells, base, kernels, precision_norm, mu, sites):
    """Split triangles over which log phi spans > _PRUNE_RANGE and drop negligible pieces.

    Each piece's log phi is within ``G * h_piece`` of its value at the centroid (G bounds the
    gradient on the piece), which gives a rigorous upper bound; the cell's peak is at least
    the largest centroid value. Pieces whose upper bound is _PRUNE_NATS below the peak are
    dropped. Takes and returns triangles as (T, 3, 2) corners, owner, bound, longest side.
    """
    big = bound * longest > _PRUNE_RANGE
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
        )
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
            sub-triangle's side (`quadrature.piece_nats`); smaller is more accurate (error
            ~ tau^21, points ~ 1/tau^2). None uses `quadrature.DEFAULT_TAU`.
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
    rule = _area_rule()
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
            corners, owner, bound, longest = _prune(
                corners, owner, bound, longest, n_cells, base, kernels, precision_norm, mu, sites
            )
        (cell_mass, cell_log_mass, c_rel, points, d_m, d_c, d_m_dt, d_c_dt, d_m_all, d_c_all, _, _) = (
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
                rule,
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
            if pairwise:
                dm_all[np.ix_(np.array([j]), idx, idx)] = d_m_all[None]
                dc_all[np.ix_(np.array([j]), idx, idx)] = d_c_all[None]

    # log m = log m_scaled + shift: past float64's range say so, rather than return inf
    # masses (and inf * 0 = NaN costs and derivatives)
    if np.max(log_mass, initial=-np.inf) > _LOG_FLOAT64_MAX:
        j, i = np.unravel_index(int(np.argmax(log_mass)), log_mass.shape)
        raise FloatingPointError(
            f"the cell mass of robot {int(i)} in partition {int(j)} is about 10^{log_mass[j, i] / np.log(10):.1f}, "
            f"which exceeds float64's range (1.8e308): the density of eqs. (6)-(8) grows like "
            f"exp(|q - p|^2 / sigma) away from the robots, too fast for this region (diameter "
            f"{scenario.diameter:.3g}, sigma = {scenario.sigma:.3g})"
        )
    offset = p[None, :, :] - centroid  # p_i - c_i^j
    sq = np.sum(offset * offset, axis=-1)
    cost = np.where(member, 0.5 * mass * sq, 0.0)
    with np.errstate(divide="ignore"):  # log 0 = -inf: a robot exactly at its centroid
        log_cost = np.where(member, np.log(0.5) + log_mass + np.log(sq), -np.inf)
    log_mass = np.where(member, log_mass, -np.inf)
    extra = {}
    if derivatives:
        # dJ/dp_i = m (p - c)^T (I - dc/dp_i) + 1/2 |p - c|^2 dm/dp_i
        dcost_dp = (
            mass[..., None] * (offset - np.einsum("mna,mnab->mnb", offset, dc_self)) + 0.5 * sq[..., None] * dm_self
        )
        dcost_dt = 0.5 * sq * dm_dt - mass * np.einsum("mna,mna->mn", offset, dc_dt)
        live = member & ~degenerate  # undefined at coincident robots: 0 (see Coverage.degenerate)
        extra = dict(
            dmass_dp=dm_self,
            dcentroid_dp=dc_self,
            dcost_dp=np.where(live[..., None], dcost_dp, 0.0),
            dmass_dt=dm_dt,
            dcentroid_dt=dc_dt,
            dcost_dt=np.where(live, dcost_dt, 0.0),
        )
        if pairwise:
            extra.update(dmass_dp_all=dm_all, dcentroid_dp_all=dc_all)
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
        log_mass=log_mass,
        log_cost=log_cost,
        **extra,
    )


@cache
def _area_rule_cached(order: int) -> np.ndarray:
    points, weights = quadrature.triangle_rule(order)
    return np.ascontiguousarray(np.column_stack([points, weights]))


def _area_rule() -> np.ndarray:
    """(R, 3) u, v, weight of the collapsed Gauss rule of order `quadrature.AREA_ORDER`."""
    return _area_rule_cached(quadrature.AREA_ORDER)
