"""Cell masses, centroids, costs and their derivatives: the quantities of eqs. (3), (9), (10).

One engine, `evaluate_batch`: given a `ScenarioBatch` of E scenarios ("copies", padded to
common sizes) and robot positions (E, N, 2) it returns a `BatchCoverage` of arrays indexed
``[e, j, i]`` (copy, partition, robot). `evaluate` is that engine run on a batch of one copy.
The work items are the (copy, partition) pairs, each integrated by the same compiled code
(`supply_env.maths._compiled.driver`), so an item's results depend only on its own copy.

The derivative formulas are docs/maths.md §5 (the corrected appendix); the log-space
numerics and the large-arena pre-split (`supply_env.maths.presplit`) are §11.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numba
import numpy as np

from supply_env.maths import density, presplit, quadrature
from supply_env.maths._compiled import cache as compiled_cache
from supply_env.maths._compiled import driver, loops
from supply_env.maths.geometry import voronoi_tolerances
from supply_env.maths.threads import MAX_THREADS
from supply_env.problem.scenario import INSIDE_RTOL, Scenario
from supply_env.utils.validation import boolean, instance, one_of, optional_positive_number, planar_points

# before the compiled entry points' first call loads their cached copies: numba keys a cached
# function by its own file only (`compiled_cache.drop_if_older_than`)
for _dispatcher in (driver.integrate_items, driver.integrate_items_serially, driver.partition_triangles):
    compiled_cache.drop_if_older_than(_dispatcher, loops.__file__)

__all__ = [
    "Coverage",
    "BatchCoverage",
    "ScenarioBatch",
    "evaluate",
    "evaluate_batch",
    "mass_weights",
    "TIME_MODES",
    "LOG_SAFE_RANGE",
]

#: Time-derivative modes (docs/maths.md §5.2): "paper" (domain held fixed, all robots of the partition),
#: "full" (adds the moving shared edges), "none" (zero).
TIME_MODES = ("paper", "full", "none")
_TIME_CODES = {"none": 0, "paper": 1, "full": 2}  # as `loops.Request.time_mode` takes them

#: Cells with ``|log_mass| > LOG_SAFE_RANGE`` (mass beyond 1e+-260) get their plain-unit fields
#: (mass, cost and their derivatives) from the log fields; the margin to float64's 1e+-308
#: leaves room for the derivatives' factors (|p - c|, |grad log phi|, ... up to ~1e40).
LOG_SAFE_RANGE = 600.0


@dataclass(frozen=True, eq=False, kw_only=True)
class _Fields:
    """The fields `Coverage` and `BatchCoverage` share (documented in `Coverage`)."""

    member: np.ndarray
    mass: np.ndarray
    centroid: np.ndarray
    cost: np.ndarray
    neighbours: np.ndarray
    degenerate: np.ndarray
    num_points: np.ndarray
    time_mode: str = "paper"
    log_mass: np.ndarray | None = None
    log_cost: np.ndarray | None = None
    dmass_dp: np.ndarray | None = None
    dcentroid_dp: np.ndarray | None = None
    dcost_dp: np.ndarray | None = None
    dmass_dt: np.ndarray | None = None
    dcentroid_dt: np.ndarray | None = None
    dcost_dt: np.ndarray | None = None
    dmass_dp_all: np.ndarray | None = None
    dcentroid_dp_all: np.ndarray | None = None
    dlog_mass_dp: np.ndarray | None = None
    dlog_mass_dt: np.ndarray | None = None
    dcost_dp_over_mass: np.ndarray | None = None
    dcost_dt_over_mass: np.ndarray | None = None


@dataclass(frozen=True, eq=False, kw_only=True)
class Coverage(_Fields):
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
            cell is split by a fixed-direction bisector (`supply_env.maths.geometry.voronoi_cells`).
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
    2 m square) gets the plain-unit arithmetic of the compiled loops.
    """

    total_cost: float
    cells: tuple
    log_total_cost: float = -np.inf


class ScenarioBatch:
    """E scenarios packed into padded arrays for `evaluate_batch`.

    Args:
        scenarios: the E scenarios (copy e is ``scenarios[e]``).
        max_robots: padding size N (default: the largest given); a later `set` must fit it,
            and ``max_demands`` (M) likewise.
        max_vertices: padding of the region polygons (default: the largest given, at least 8).

    Attributes (read them, do not write them; `set` keeps them consistent):
        scenarios: list of the E scenarios.
        num_robots, num_demands: (E,) int.
        member: (E, M, N) bool, eq. (5), False for partitions the engine skips (no member or
            no demand) and for padding.
        origin: (E, 2) the region's centre (the engine works relative to it: it keeps the
            density's affine constants small and the Voronoi bisectors free of cancellation).
        region: (E, V, 2) the region relative to ``origin``; ``num_vertices`` (E,) real rows.
        base: (E, M, 3) the demand part of `density.affine_terms`; log_weights (E, M, N).
        precision: (E, 2, 2); precision_norm (E,); tolerances (E, 3) (`voronoi_tolerances`).
    """

    def __init__(
        self,
        scenarios: Sequence[Scenario],
        *,
        max_robots: int | None = None,
        max_demands: int | None = None,
        max_vertices: int | None = None,
    ) -> None:
        scenarios = list(scenarios)
        if not scenarios:
            raise ValueError("scenarios must hold at least one Scenario, got an empty sequence")
        for e, sc in enumerate(scenarios):
            if not isinstance(sc, Scenario):
                raise TypeError(f"scenarios[{e}] must be a supply_env.Scenario, got {type(sc).__name__}")
        e_count = len(scenarios)
        self.max_robots = max_robots or max(sc.num_robots for sc in scenarios)
        self.max_demands = max_demands or max(sc.num_demands for sc in scenarios)
        self.max_vertices = max_vertices or max(8, *(len(sc.region) for sc in scenarios))
        n, m, v = self.max_robots, self.max_demands, self.max_vertices
        self.scenarios: list[Scenario] = [None] * e_count  # type: ignore[list-item]
        self.num_robots = np.zeros(e_count, dtype=np.int64)
        self.num_demands = np.zeros(e_count, dtype=np.int64)
        self.member = np.zeros((e_count, m, n), dtype=bool)
        self.origin = np.zeros((e_count, 2))
        self.region = np.zeros((e_count, v, 2))
        self.num_vertices = np.zeros(e_count, dtype=np.int64)
        self.demand_locations = np.zeros((e_count, m, 2))  # relative to origin
        self.base = np.zeros((e_count, m, 3))
        self.log_weights = np.zeros((e_count, m, n))
        self.precision = np.zeros((e_count, 2, 2))
        self.precision_norm = np.zeros(e_count)
        self.tolerances = np.zeros((e_count, 3))
        # for the inside test of `Scenario.contains`
        self.region_absolute = np.zeros((e_count, v, 2))
        self.edge_normals = np.zeros((e_count, v, 2))
        self.vertex_present = np.zeros((e_count, v), dtype=bool)
        self.inside_tolerance = np.zeros(e_count)
        for e, sc in enumerate(scenarios):
            self.set(e, sc)

    @property
    def num_copies(self) -> int:
        """E."""
        return len(self.scenarios)

    def take(self, indices) -> ScenarioBatch:
        """A new batch of the copies ``indices`` (in that order), sharing nothing with this one."""
        indices = np.asarray(indices, dtype=np.int64)
        out = object.__new__(ScenarioBatch)
        for name, value in vars(self).items():
            if isinstance(value, np.ndarray):
                setattr(out, name, value[indices].copy())
            elif name == "scenarios":
                setattr(out, name, [value[i] for i in indices])
            else:
                setattr(out, name, value)
        return out

    def set(self, index: int, scenario: Scenario) -> None:
        """Make copy ``index`` hold ``scenario`` (e.g. at that copy's reset)."""
        if not isinstance(scenario, Scenario):
            raise TypeError(f"scenario must be a supply_env.Scenario, got {type(scenario).__name__}")
        if scenario.num_robots > self.max_robots:
            raise ValueError(f"scenario has {scenario.num_robots} robots, the batch is padded for {self.max_robots}")
        if scenario.num_demands > self.max_demands:
            raise ValueError(f"scenario has {scenario.num_demands} demands, the batch is padded for {self.max_demands}")
        if len(scenario.region) > self.max_vertices:
            raise ValueError(
                f"scenario's region has {len(scenario.region)} vertices, the batch is padded for {self.max_vertices}"
            )
        e = index
        v = self.max_vertices
        n, m = scenario.num_robots, scenario.num_demands
        self.scenarios[e] = scenario
        self.num_robots[e], self.num_demands[e] = n, m
        origin = scenario.region.mean(axis=0)
        precision = scenario.precision
        a00, a01, a11 = precision[0, 0], precision[0, 1], precision[1, 1]
        self.precision_norm[e] = float(0.5 * (a00 + a11) + np.hypot(0.5 * (a00 - a11), a01))
        self.precision[e] = precision
        self.origin[e] = origin
        self.region[e] = 0.0
        self.region[e, : len(scenario.region)] = scenario.region - origin
        self.num_vertices[e] = len(scenario.region)
        self.tolerances[e] = voronoi_tolerances(scenario.diameter)
        nv = len(scenario.region)
        self.region_absolute[e] = 0.0
        self.region_absolute[e, :nv] = scenario.region
        self.edge_normals[e] = 0.0
        self.edge_normals[e, :nv] = scenario.edge_normals
        self.vertex_present[e] = np.arange(v) < nv
        self.inside_tolerance[e] = INSIDE_RTOL * scenario.diameter
        self.member[e] = False
        self.base[e] = 0.0
        self.log_weights[e] = 0.0
        self.demand_locations[e] = 0.0
        weights, total_demand = scenario.kernel_weights, scenario.total_demand
        for j in range(m):
            idx = np.flatnonzero(scenario.membership[j])
            mu = scenario.demand_locations[j] - origin
            self.demand_locations[e, j] = mu
            if idx.size == 0 or total_demand[j] <= 0.0:
                continue  # skipped: no member or no demand
            self.member[e, j, idx] = True
            self.base[e, j] = density.affine_terms(precision, mu, total_demand[j], np.zeros((0, 2)), np.ones(0))[0]
            self.log_weights[e, j, idx] = np.log(weights[j, idx])


@dataclass(frozen=True, eq=False, kw_only=True)
class BatchCoverage(_Fields):
    """What `evaluate_batch` computes, as float64 arrays indexed ``[e, j, i]``.

    The fields mean what `Coverage`'s do, with a leading copy axis and padding (non-members:
    zero mass, cost and derivatives, centroid at the robot's position); copy e's block
    ``[e, :M_e, :N_e]`` is what `evaluate` returns for that copy alone. ``total_cost`` and
    ``log_total_cost`` are (E,). ``cells`` (with ``cells=True``) is ``cells[e][j][i]``, copy
    e's `Coverage.cells`; the pairwise derivatives come with ``pairwise=True``.
    """

    total_cost: np.ndarray
    log_total_cost: np.ndarray | None = None
    cells: tuple | None = None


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
            slower (points ~ 1/tau^2). None uses `quadrature.EVALUATE_TAU`.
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
            controller nor the time derivatives need them (docs/maths.md §5.2).

    Returns:
        A `Coverage`.

    Raises:
        TypeError, ValueError: invalid arguments (the message names the argument and value).
        ValueError: the density is too sharp to integrate on the region (log phi changing by
            over 1e6 nats across a cell, e.g. ``Sigma = 1e-10 I`` on the 2 m square: the edge
            integrals alone would need 8e4 Gauss pieces per edge).
        ValueError: ``pairwise=True`` where a pairwise mass derivative exceeds float64 (cell
            masses near 1e300 and beyond: the pairwise arrays exist in plain units only).

    Masses beyond float64 (log phi > 709 somewhere, e.g. ``sigma = 0.12`` on arenas from
    ~7 m): nothing raises; the log and per-mass fields are authoritative (see `Coverage`,
    docs/large_arenas.md).
    """
    instance("scenario", scenario, Scenario, "a supply_env.Scenario", show_type=True)
    n_robots = scenario.num_robots
    p = planar_points("positions", positions, n_robots)
    outside = ~scenario.contains(p)
    if np.any(outside):
        k = int(np.flatnonzero(outside)[0])
        raise ValueError(f"positions[{k}] = {p[k].tolist()} lies outside the region")
    cell_p = None if cell_positions is None else planar_points("cell_positions", cell_positions, n_robots)[None]
    v = np.zeros((n_robots, 2)) if velocities is None else planar_points("velocities", velocities, n_robots)
    options = _options(derivatives, time_mode, tau, neighbours_only, pairwise, cells=True)
    fields = _engine(_batch_of_one(scenario), p[None], v[None], cell_p, options, parallel=False, num_threads=None)
    copy0: dict[str, Any] = {}  # the batch of one's copy 0
    for name, value in fields.items():
        copy0[name] = value if name == "time_mode" or value is None else value[0]
    copy0["total_cost"] = float(copy0["total_cost"])
    copy0["log_total_cost"] = float(copy0["log_total_cost"])
    return Coverage(**copy0)


class _Options(NamedTuple):
    """The validated options of `evaluate` and `evaluate_batch`."""

    derivatives: bool
    time_mode: str
    tau: float
    neighbours_only: bool
    pairwise: bool
    cells: bool


def _options(derivatives, time_mode, tau, neighbours_only, pairwise, cells) -> _Options:
    """The options checked as `evaluate` documents them (`tau` None: `quadrature.EVALUATE_TAU`)."""
    one_of("time_mode", time_mode, TIME_MODES)
    tau = optional_positive_number("tau", tau)
    flags = {"derivatives": derivatives, "neighbours_only": neighbours_only, "pairwise": pairwise, "cells": cells}
    for name, flag in flags.items():
        boolean(name, flag)
    if pairwise and not derivatives:
        raise ValueError("pairwise=True needs derivatives=True (the pairwise arrays are derivatives)")
    tau = quadrature.EVALUATE_TAU if tau is None else tau
    return _Options(bool(derivatives), time_mode, tau, bool(neighbours_only), bool(pairwise), bool(cells))


# The batches of one copy of the scenarios `evaluate` was called with last: a Scenario is
# immutable, and packing it costs about as much as integrating a paper scenario. Bounded, since a
# batch holds its scenario (a weak-keyed cache would keep every scenario ever evaluated alive).
_ONE_COPY: OrderedDict[int, ScenarioBatch] = OrderedDict()
_ONE_COPY_SIZE = 16


def _batch_of_one(scenario: Scenario) -> ScenarioBatch:
    """``ScenarioBatch([scenario])``, packed once while the scenario is among the last evaluated
    (never modified: `_engine` reads it)."""
    key = id(scenario)
    batch = _ONE_COPY.get(key)
    if batch is not None and batch.scenarios[0] is scenario:  # the same object, not a reused id
        _ONE_COPY.move_to_end(key)
        return batch
    batch = _ONE_COPY[key] = ScenarioBatch([scenario])
    _ONE_COPY.move_to_end(key)
    if len(_ONE_COPY) > _ONE_COPY_SIZE:
        _ONE_COPY.popitem(last=False)
    return batch


def evaluate_batch(
    batch: ScenarioBatch,
    positions,
    velocities=None,
    *,
    derivatives: bool = False,
    time_mode: str = "paper",
    tau: float | None = None,
    neighbours_only: bool = False,
    num_threads: int | None = None,
    pairwise: bool = False,
    cell_positions=None,
    cells: bool = False,
) -> BatchCoverage:
    """`evaluate` of every copy of a `ScenarioBatch`, the items run in parallel on numba's threads.

    ``positions``, ``velocities`` and ``cell_positions`` are (E, N, 2), rows ``i >= num_robots[e]``
    ignored; the other arguments are `evaluate`'s, plus ``num_threads`` (default: numba's,
    ``NUMBA_NUM_THREADS`` or the number of cores) and ``cells`` (also return the cell polygons).

    Returns a `BatchCoverage`: copy e's ``[e, :M_e, :N_e]`` is `evaluate` of ``batch.scenarios[e]``
    at ``positions[e, :N_e]``, bit for bit, whatever the other copies. Raises as `evaluate` does.
    """
    if not isinstance(batch, ScenarioBatch):
        raise TypeError(f"batch must be a supply_env.maths.coverage.ScenarioBatch, got {type(batch).__name__}")
    p = _check_batch_points("positions", positions, batch)
    v = np.zeros_like(p) if velocities is None else _check_batch_points("velocities", velocities, batch)
    cell_p = None if cell_positions is None else _check_batch_points("cell_positions", cell_positions, batch)
    options = _options(derivatives, time_mode, tau, neighbours_only, pairwise, cells)
    if num_threads is not None:
        if isinstance(num_threads, bool) or not isinstance(num_threads, (int, np.integer)):
            raise TypeError(f"num_threads must be an int or None, got {num_threads!r}")
        if not 1 <= num_threads <= MAX_THREADS:
            raise ValueError(f"num_threads must be in 1..{MAX_THREADS} (NUMBA_NUM_THREADS), got {num_threads!r}")
        num_threads = int(num_threads)
    _check_inside(batch, p)
    return BatchCoverage(**_engine(batch, p, v, cell_p, options, parallel=True, num_threads=num_threads))


def _engine(batch, p, v, cell_p, options: _Options, parallel: bool, num_threads: int | None) -> dict[str, Any]:
    """The fields of a `BatchCoverage` at validated (E, N, 2) ``p``, ``v``, ``cell_p`` (None: the
    cells of ``p``). ``parallel`` False runs the items in this thread, numba's pool untouched."""
    derivatives, time_mode, tau, neighbours_only, pairwise, cells = options
    compiled_cache.notice_if_cold(parallel)
    p = np.array(p, dtype=np.float64)  # own writeable C arrays: the compiled driver's one signature
    v = np.array(v, dtype=np.float64)
    p_rel = p - batch.origin[:, None, :]
    diff = p_rel[:, None, :, :] - batch.demand_locations[:, :, None, :]
    copies = driver.Copies(
        positions=p,
        cell_positions=p if cell_p is None else np.array(cell_p, dtype=np.float64),
        velocities=v,
        origin=batch.origin,
        region=batch.region,
        num_vertices=batch.num_vertices,
        member=batch.member,
        num_robots=batch.num_robots,
        base=batch.base,
        # the density's affine terms of every (copy, partition, robot), `density.affine_terms`'s
        kernels=density.kernel_terms(batch.precision[:, None], p_rel[:, None], batch.log_weights),  # (E, M, 3, N)
        reach=np.hypot(diff[..., 0], diff[..., 1]),
        precision_norm=batch.precision_norm,
        two_a=2.0 * batch.precision,
        tolerances=batch.tolerances,
    )
    nodes, node_weights = quadrature.segment_rule(quadrature.EDGE_PIECES, quadrature.EDGE_ORDER)
    rules = loops.Quadrature(
        area_rule=quadrature.area_rule(),
        wide_rule=quadrature.wide_rule(),
        edge_nodes=nodes,
        edge_weights=node_weights,
        piece_nats=quadrature.piece_nats(tau),
        wide_piece_nats=quadrature.wide_piece_nats(tau),
        relevance_nats=float(density.RELEVANCE_NATS),
    )
    request = loops.Request(derivatives, _TIME_CODES[time_mode], neighbours_only, pairwise)
    item_copy, item_partition = (np.ascontiguousarray(a, dtype=np.int64) for a in np.nonzero(batch.member.any(axis=2)))
    out = _outputs(batch, p, len(item_copy), derivatives, pairwise, cells)
    _integrate(batch, item_copy, item_partition, copies, rules, request, out, parallel, num_threads)
    fields = _assemble(batch, p, out, derivatives, pairwise)
    if cells:
        fields["cells"] = _cell_polygons(batch, out)
    fields["time_mode"] = time_mode
    return fields


def _outputs(batch: ScenarioBatch, p: np.ndarray, n_items: int, derivatives, pairwise, cells) -> driver.Outputs:
    """The driver's output arrays, initialised as non-members read them (zero-sized if not asked)."""
    e_count, m, n = batch.num_copies, batch.max_demands, batch.max_robots
    d = (e_count, m, n) if derivatives else (0, 0, 0)
    pair = (e_count, m, n, n) if pairwise else (0, 0, 0, 0)
    c = (e_count, m, n) if cells else (0, 0, 0)
    cap = batch.max_vertices + batch.max_robots + 2  # `loops.voronoi`'s vertices per cell
    return driver.Outputs(
        mass=np.zeros((e_count, m, n)),
        log_mass=np.full((e_count, m, n), -np.inf),
        centroid=np.broadcast_to(p[:, None], (e_count, m, n, 2)).copy(),
        num_points=np.zeros((e_count, m, n), dtype=np.int64),
        neighbours=np.zeros((e_count, m, n, n), dtype=bool),
        degenerate=np.zeros((e_count, m, n), dtype=bool),
        dmass_dp=np.zeros((*d, 2)),
        dcentroid_dp=np.zeros((*d, 2, 2)),
        dmass_dt=np.zeros(d),
        dcentroid_dt=np.zeros((*d, 2)),
        dlog_mass_dp=np.zeros((*d, 2)),
        dlog_mass_dt=np.zeros(d),
        dmass_dp_all=np.zeros((*pair, 2)),
        dcentroid_dp_all=np.zeros((*pair, 2, 2)),
        cell_vertices=np.zeros((*c, cap if cells else 0, 2)),
        cell_counts=np.zeros(c, dtype=np.int64),
        needs_presplit=np.zeros(n_items, dtype=bool),
    )


def _integrate(batch, item_copy, item_partition, copies, rules, request, out, parallel, num_threads) -> None:
    """Run the compiled driver on every item, then once more on the items that needed the
    large-arena pre-split, with their triangles split and pruned here (`presplit.split`)."""
    run = driver.integrate_items if parallel else driver.integrate_items_serially
    previous = None
    try:
        if parallel and num_threads is not None:
            previous = numba.get_num_threads()
            numba.set_num_threads(num_threads)
        run(item_copy, item_partition, copies, rules, request, presplit.PRESPLIT_NATS, _none_given(len(item_copy)), out)
        flagged = np.flatnonzero(out.needs_presplit)
        if flagged.size:
            given = _given(
                [_presplit(batch, int(item_copy[w]), int(item_partition[w]), copies, rules) for w in flagged]
            )
            again = out._replace(needs_presplit=np.zeros(flagged.size, dtype=bool))
            run(
                item_copy[flagged],
                item_partition[flagged],
                copies,
                rules,
                request,
                presplit.PRESPLIT_NATS,
                given,
                again,
            )
    finally:
        if previous is not None:
            numba.set_num_threads(previous)


def _presplit(batch, e: int, j: int, copies, rules) -> loops.Triangles:
    """Partition j of copy e's fan triangles, split and pruned (`presplit.split`). Called in
    item order, so a too-sharp density names the first partition that has it."""
    part, triangles = driver.partition_triangles(e, j, copies, rules.relevance_nats)
    return presplit.split(triangles, len(part.sites), part, batch.demand_locations[e, j], rules.piece_nats)


def _none_given(n_items: int) -> driver.GivenTriangles:
    """The driver's `GivenTriangles` when every item uses its own fan triangles."""
    empty = loops.Triangles(np.zeros((0, 3, 2)), np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0))
    return driver.GivenTriangles(np.zeros(n_items, dtype=bool), np.zeros(n_items + 1, dtype=np.int64), *empty)


def _given(pieces: list) -> driver.GivenTriangles:
    """``pieces[w]`` (`loops.Triangles`) as the driver's `GivenTriangles` for items w = 0, 1, ..."""
    start = np.concatenate([[0], np.cumsum([len(t.owner) for t in pieces])]).astype(np.int64)
    joined = (np.ascontiguousarray(np.concatenate(parts)) for parts in zip(*pieces))
    return driver.GivenTriangles(np.ones(len(pieces), dtype=bool), start, *joined)


def _assemble(batch: ScenarioBatch, p: np.ndarray, out: driver.Outputs, derivatives, pairwise) -> dict[str, Any]:
    """The copies' fields from the items' integrals: costs, derivative assembly, the plain-unit
    fields of extreme cells rebuilt from the log fields, team totals (docs/maths.md §5, §11)."""
    member = batch.member.copy()
    log_mass = np.where(member, out.log_mass, -np.inf)
    # Cells past LOG_SAFE_RANGE get their plain-unit fields from the log and per-mass fields, so
    # nothing comes back as inf * 0 = NaN or as a subnormal with a few digits left.
    extreme = np.isfinite(log_mass) & (np.abs(log_mass) > LOG_SAFE_RANGE)
    any_extreme = bool(np.any(extreme))
    offset = p[:, None, :, :] - out.centroid  # p_i - c_i^j
    sq = np.sum(offset * offset, axis=-1)
    with np.errstate(divide="ignore"):  # log 0 = -inf: a robot exactly at its centroid
        log_cost = np.where(member, np.log(0.5) + log_mass + np.log(sq), -np.inf)
    mass = out.mass
    if any_extreme:
        with np.errstate(over="ignore"):  # exp of a huge log mass: inf, which is the float64 answer
            scale = np.where(extreme, np.exp(np.where(extreme, log_mass, 0.0)), 1.0)
        mass = np.where(extreme, scale, mass)
        cost = np.where(member, np.where(extreme, _times(scale, 0.5 * sq), 0.5 * mass * sq), 0.0)
    else:
        cost = np.where(member, 0.5 * mass * sq, 0.0)
    fields: dict[str, Any] = {}
    if derivatives:
        live = member & ~out.degenerate  # undefined at coincident robots: 0 (see Coverage.degenerate)
        dc_self, dc_dt, dlog_m, dlog_m_dt = out.dcentroid_dp, out.dcentroid_dt, out.dlog_mass_dp, out.dlog_mass_dt
        moved = offset - np.einsum("emna,emnab->emnb", offset, dc_self)  # (p - c)^T (I - dc/dp_i)
        along = np.einsum("emna,emna->emn", offset, dc_dt)  # (p - c)^T dc/dt
        # dJ/dp_i / m = (p - c)^T (I - dc/dp_i) + 1/2 |p - c|^2 dlog m/dp_i (and likewise d/dt)
        dcost_dp_over_mass = np.where(live[..., None], moved + 0.5 * sq[..., None] * dlog_m, 0.0)
        dcost_dt_over_mass = np.where(live, 0.5 * sq * dlog_m_dt - along, 0.0)
        dmass_dp, dmass_dt = out.dmass_dp, out.dmass_dt
        with np.errstate(over="ignore", invalid="ignore"):  # the extreme cells are replaced below
            # dJ/dp_i = m (p - c)^T (I - dc/dp_i) + 1/2 |p - c|^2 dm/dp_i
            dcost_dp = np.where(live[..., None], mass[..., None] * moved + 0.5 * sq[..., None] * dmass_dp, 0.0)
            dcost_dt = np.where(live, 0.5 * sq * dmass_dt - mass * along, 0.0)
        if any_extreme:
            extreme_xy = extreme[..., None]
            dmass_dp = np.where(extreme_xy, _times(scale[..., None], dlog_m), dmass_dp)
            dcost_dp = np.where(extreme_xy, _times(scale[..., None], dcost_dp_over_mass), dcost_dp)
            dmass_dt = np.where(extreme, _times(scale, dlog_m_dt), dmass_dt)
            dcost_dt = np.where(extreme, _times(scale, dcost_dt_over_mass), dcost_dt)
        fields.update(
            dmass_dp=dmass_dp,
            dcentroid_dp=dc_self,
            dcost_dp=dcost_dp,
            dmass_dt=dmass_dt,
            dcentroid_dt=dc_dt,
            dcost_dt=dcost_dt,
            dlog_mass_dp=dlog_m,
            dlog_mass_dt=dlog_m_dt,
            dcost_dp_over_mass=dcost_dp_over_mass,
            dcost_dt_over_mass=dcost_dt_over_mass,
        )
        if pairwise:
            _check_pairwise(out.dmass_dp_all, log_mass)
            fields.update(dmass_dp_all=out.dmass_dp_all, dcentroid_dp_all=out.dcentroid_dp_all)
    for name, value in (("mass", mass), ("cost", cost), *fields.items()):
        if np.any(np.isnan(value)):  # a bug, not a property of the scenario: say so loudly
            raise FloatingPointError(f"{name} holds NaN (largest log mass {float(log_mass.max()):.6g})")
    fields.update(
        member=member,
        mass=mass,
        centroid=out.centroid,
        cost=cost,
        total_cost=_team_totals(cost, batch),
        log_mass=log_mass,
        log_cost=log_cost,
        log_total_cost=_log_totals(log_cost),
        neighbours=out.neighbours,
        degenerate=out.degenerate,
        num_points=out.num_points,
    )
    return fields


def _check_pairwise(dmass_dp_all: np.ndarray, log_mass: np.ndarray) -> None:
    """ValueError if a pairwise mass derivative is past float64 (they exist in plain units only)."""
    bad = ~np.all(np.isfinite(dmass_dp_all), axis=(3, 4))
    if np.any(bad):
        e, j, i = (int(k) for k in np.argwhere(bad)[0])
        copy = "" if log_mass.shape[0] == 1 else f" of copy {e}"
        raise ValueError(
            f"pairwise=True needs the pairwise mass derivatives to fit float64, but robot {i}'s "
            f"cell mass in partition {j}{copy} is exp({float(log_mass[e, j, i]):.6g}) (the self derivatives "
            f"dlog_mass_dp and dcost_dp_over_mass have no such limit)"
        )


def _cell_polygons(batch: ScenarioBatch, out: driver.Outputs) -> tuple:
    """``cells[e][j][i]``: the read-only (V, 2) polygon of each member's cell, None otherwise."""
    vertices = out.cell_vertices
    vertices.flags.writeable = False
    return tuple(
        tuple(
            tuple(
                vertices[e, j, i, : out.cell_counts[e, j, i]] if batch.member[e, j, i] else None
                for i in range(batch.num_robots[e])
            )
            for j in range(batch.num_demands[e])
        )
        for e in range(batch.num_copies)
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
    rescaled = np.any(extreme, axis=-2, keepdims=True)  # the robots with an extreme cell
    plain = np.where(member, mass, 0.0)
    if not np.any(rescaled):
        return plain
    top = np.max(np.where(member, log_mass, -np.inf), axis=-2, keepdims=True)
    scaled = np.where(member, np.exp(log_mass - np.where(np.isfinite(top), top, 0.0)), 0.0)
    return np.where(rescaled, scaled, plain)


def _times(scale: np.ndarray, value: np.ndarray) -> np.ndarray:
    """``scale * value`` with 0 where ``value`` is 0 (never inf * 0 = NaN): float64's nearest
    to the exact product when ``scale = exp(log m)`` overflows to inf."""
    with np.errstate(over="ignore", invalid="ignore"):
        return np.where(value == 0.0, 0.0, scale * value)


def _check_batch_points(name: str, value, batch: ScenarioBatch) -> np.ndarray:
    shape = (batch.num_copies, batch.max_robots, 2)
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a numeric array of shape {shape}, got {type(value).__name__}") from exc
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got shape {arr.shape}")
    present = np.arange(batch.max_robots)[None, :] < batch.num_robots[:, None]
    bad = present & ~np.all(np.isfinite(arr), axis=-1)
    if np.any(bad):
        e, i = np.argwhere(bad)[0]
        raise ValueError(f"{name}[{e}, {i}] must be finite, got {arr[e, i].tolist()}")
    return np.ascontiguousarray(arr)


def _team_totals(cost: np.ndarray, batch: ScenarioBatch) -> np.ndarray:
    """(E,) ``cost[e, :M_e, :N_e].sum()`` with numpy's own summation order for each copy.

    numpy sums a contiguous array pairwise, so the rounding depends on its length: the padded
    rows cannot simply be summed. The copies of each block size (M_e, N_e) are summed at once,
    each block made contiguous first (one numpy call per distinct size, not per copy).
    """
    total = np.empty(batch.num_copies)
    size = batch.num_demands * (batch.max_robots + 1) + batch.num_robots  # one key per (M_e, N_e)
    for key in set(size.tolist()):
        sel = np.flatnonzero(size == key)
        m, n = batch.num_demands[sel[0]], batch.num_robots[sel[0]]
        total[sel] = np.ascontiguousarray(cost[sel, :m, :n]).reshape(len(sel), -1).sum(axis=1)
    return total


def _check_inside(batch: ScenarioBatch, p: np.ndarray) -> None:
    """Every present robot inside its copy's region, by `Scenario.contains`'s test."""
    rel = p[:, :, None, :] - batch.region_absolute[:, None, :, :]  # (E, N, V, 2)
    beyond = rel[..., 0] * batch.edge_normals[:, None, :, 0] + rel[..., 1] * batch.edge_normals[:, None, :, 1]
    beyond = np.where(batch.vertex_present[:, None, :], beyond, -np.inf)
    outside = np.max(beyond, axis=2) > batch.inside_tolerance[:, None]
    outside &= np.arange(batch.max_robots)[None, :] < batch.num_robots[:, None]
    if np.any(outside):
        e, i = np.argwhere(outside)[0]
        raise ValueError(f"positions[{e}, {i}] = {p[e, i].tolist()} lies outside copy {e}'s region")


def _log_totals(log_cost: np.ndarray) -> np.ndarray:
    """(E,) log J of every copy: `coverage.evaluate`'s log-sum-exp over the finite log costs."""
    out = np.full(log_cost.shape[0], -np.inf)
    for e in range(log_cost.shape[0]):
        finite = log_cost[e][np.isfinite(log_cost[e])]
        if finite.size:
            out[e] = float(np.logaddexp.reduce(finite))
    return out
