"""`evaluate` for many scenarios at once: every copy's partitions in one compiled call.

A `ScenarioBatch` holds E scenarios padded to common sizes (N robots, M demands); it is
packed once per episode (`ScenarioBatch.set` replaces one copy). `evaluate_batch` takes
positions of shape (E, N, 2) and returns a `BatchCoverage` of arrays indexed ``[e, j, i]``
(copy, partition, robot): the numbers `supply_env.coverage.evaluate` returns for each copy
alone, bit for bit (``tests/test_batch_coverage.py``). The work is one numba ``prange`` over
(copy, partition) items (`supply_env._batch_kernels.evaluate_items`), each running the same
compiled per-partition kernels `evaluate` runs; the numpy steps around them (the density's
affine terms, costs and derivative assembly) are the same elementwise expressions applied to
the padded arrays. Padding: robots ``i >= num_robots[e]`` and partitions
``j >= num_demands[e]`` are non-members (zero mass and cost, centroid at the position given).

Threads: ``num_threads`` (an argument) or numba's default, which is the ``NUMBA_NUM_THREADS``
environment variable or the number of cores. A process that also runs torch should call
`use_torch_friendly_threading` first: numba's default OpenMP layer slows torch 10-80x there.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from supply_env import _batch_kernels, coverage, density, quadrature
from supply_env.geometry import voronoi_tolerances
from supply_env.scenario import _INSIDE_RTOL, Scenario
from supply_env.validation import one_of, optional_positive_number

__all__ = ["ScenarioBatch", "BatchCoverage", "evaluate_batch", "use_torch_friendly_threading"]

#: Most threads `evaluate_batch` may use: numba's pool size (``NUMBA_NUM_THREADS``).
_MAX_THREADS: int = numba.config.NUMBA_NUM_THREADS  # pyright: ignore


def use_torch_friendly_threading() -> str:
    """Run numba's parallel loops on its ``workqueue`` threading layer; returns the layer used.

    With numba's OpenMP layer (its default where available) torch in the same process was
    measured 10-80x slower on this project's 2-core machine. Call this before the
    first `evaluate_batch` in any process that also uses torch (training, TorchRL). It changes
    nothing when ``NUMBA_THREADING_LAYER`` is set (the user's choice wins) or when numba has
    already started its threads (the layer is then fixed; it is returned as is).
    """
    try:
        return str(numba.threading_layer())  # pyright: ignore  (already started: nothing can change it)
    except ValueError:
        pass
    if "NUMBA_THREADING_LAYER" not in os.environ:
        # both: numba's compiler re-reads the environment (config.reload_config) and would
        # otherwise put its default back
        os.environ["NUMBA_THREADING_LAYER"] = "workqueue"
        numba.config.THREADING_LAYER = "workqueue"  # pyright: ignore
    return str(numba.config.THREADING_LAYER)  # pyright: ignore


class ScenarioBatch:
    """E scenarios packed into padded arrays for `evaluate_batch`.

    Args:
        scenarios: the E scenarios (copy e is ``scenarios[e]``).
        max_robots, max_demands: padding sizes N and M (default: the largest given); a later
            `set` must fit them.
        max_vertices: padding of the region polygons (default: the largest given, at least 8).

    Attributes (read them, do not write them; `set` keeps them consistent):
        scenarios: list of the E scenarios.
        num_robots, num_demands: (E,) int.
        member: (E, M, N) bool, eq. (5), False for partitions `evaluate` skips (no member or
            no demand) and for padding.
        origin: (E, 2) the region's centre (coordinates relative to it, as `evaluate`).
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
        # the same arithmetic as coverage.evaluate, so the float64 inputs are identical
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
        self.edge_normals[e, :nv] = scenario._edge_normals
        self.vertex_present[e] = np.arange(v) < nv
        self.inside_tolerance[e] = _INSIDE_RTOL * scenario.diameter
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
                continue  # evaluate skips it: no member
            self.member[e, j, idx] = True
            self.base[e, j] = density.affine_terms(precision, mu, total_demand[j], np.zeros((0, 2)), np.ones(0))[0]
            self.log_weights[e, j, idx] = np.log(weights[j, idx])


@dataclass(frozen=True, eq=False)
class BatchCoverage:
    """What `evaluate_batch` computes, as float64 arrays indexed ``[e, j, i]``.

    The fields mean what `supply_env.coverage.Coverage`'s do, with a leading copy axis and
    padding (non-members: zero mass, cost and derivatives, centroid at the robot's position).
    ``total_cost`` and ``log_total_cost`` are (E,); there are no cell polygons, no pairwise
    derivatives and no per-mass derivative fields (``dlog_mass_*``, ``dcost_*_over_mass``).
    Copies with a cell mass beyond ``exp(+-coverage.LOG_SAFE_RANGE)`` are evaluated by
    `supply_env.coverage.evaluate` and carry its conventions (``mass`` inf or 0 there, the log
    fields authoritative).
    """

    member: np.ndarray
    mass: np.ndarray
    centroid: np.ndarray
    cost: np.ndarray
    total_cost: np.ndarray
    neighbours: np.ndarray
    degenerate: np.ndarray
    num_points: np.ndarray
    dmass_dp: np.ndarray | None = None
    dcentroid_dp: np.ndarray | None = None
    dcost_dp: np.ndarray | None = None
    dmass_dt: np.ndarray | None = None
    dcentroid_dt: np.ndarray | None = None
    dcost_dt: np.ndarray | None = None
    time_mode: str = "paper"
    log_mass: np.ndarray | None = None
    log_cost: np.ndarray | None = None
    log_total_cost: np.ndarray | None = None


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

    numpy sums an array pairwise, so the rounding depends on its length: the padded rows
    cannot simply be summed. Copies are grouped by their block size M_e N_e and each group
    summed row-wise (one numpy call per distinct size, not per copy).
    """
    m, n = batch.num_demands, batch.num_robots
    size = m * n
    keep = (np.arange(batch.max_demands)[None, :, None] < m[:, None, None]) & (
        np.arange(batch.max_robots)[None, None, :] < n[:, None, None]
    )
    flat = cost[keep]  # each copy's (M_e, N_e) block, row-major, one after the other
    starts = np.concatenate([[0], np.cumsum(size)[:-1]])
    total = np.empty(batch.num_copies)
    for s in np.unique(size):
        sel = np.flatnonzero(size == s)
        total[sel] = flat[starts[sel, None] + np.arange(s)[None, :]].sum(axis=1)
    return total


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
) -> BatchCoverage:
    """`supply_env.coverage.evaluate` of every copy of ``batch``, in one compiled call.

    Args:
        batch: the scenarios (`ScenarioBatch`).
        positions: (E, N, 2) robot positions; rows ``i >= num_robots[e]`` are ignored.
        velocities: (E, N, 2) previous velocities (time derivatives only), None for zero.
        derivatives, time_mode, tau, neighbours_only: as `coverage.evaluate` (no
            ``pairwise``, no ``cell_positions``).
        num_threads: threads of the parallel loop (default: numba's, i.e.
            ``NUMBA_NUM_THREADS`` or the number of cores).

    Returns:
        A `BatchCoverage`; copy e's entries ``[e, :M_e, :N_e]`` equal `coverage.evaluate` of
        ``batch.scenarios[e]`` at ``positions[e, :N_e]`` bit for bit.

    Raises:
        TypeError, ValueError: bad arguments (named); a position outside its region.
    """
    if not isinstance(batch, ScenarioBatch):
        raise TypeError(f"batch must be a supply_env.batch_coverage.ScenarioBatch, got {type(batch).__name__}")
    p = _check_batch_points("positions", positions, batch)
    if velocities is None:
        v = np.zeros_like(p)
    else:
        v = _check_batch_points("velocities", velocities, batch)
    one_of("time_mode", time_mode, coverage.TIME_MODES)
    tau = optional_positive_number("tau", tau)  # the one rule of supply_env.validation, as evaluate
    tau = quadrature.DEFAULT_TAU if tau is None else tau
    for name, flag in (("derivatives", derivatives), ("neighbours_only", neighbours_only)):
        if not isinstance(flag, (bool, np.bool_)):
            raise TypeError(f"{name} must be a bool, got {flag!r}")
    if num_threads is not None:
        if isinstance(num_threads, bool) or not isinstance(num_threads, (int, np.integer)):
            raise TypeError(f"num_threads must be an int or None, got {num_threads!r}")
        if not 1 <= num_threads <= _MAX_THREADS:
            raise ValueError(f"num_threads must be in 1..{_MAX_THREADS} (NUMBA_NUM_THREADS), got {num_threads!r}")
    _check_inside(batch, p)

    e_count, m, n = batch.num_copies, batch.max_demands, batch.max_robots
    member = batch.member
    # the density's affine terms of every (copy, partition, robot), elementwise as evaluate's
    p_rel = p - batch.origin[:, None, :]
    kernels = density.kernel_terms(batch.precision[:, None], p_rel[:, None], batch.log_weights)  # (E, M, 3, N)
    diff = p_rel[:, None, :, :] - batch.demand_locations[:, :, None, :]
    reach = np.hypot(diff[..., 0], diff[..., 1])
    two_a = 2.0 * batch.precision

    mass = np.zeros((e_count, m, n))
    log_mass = np.full((e_count, m, n), -np.inf)
    centroid = np.broadcast_to(p[:, None], (e_count, m, n, 2)).copy()
    num_points = np.zeros((e_count, m, n), dtype=np.int64)
    neighbours = np.zeros((e_count, m, n, n), dtype=bool)
    degenerate = np.zeros((e_count, m, n), dtype=bool)
    d_shape = (e_count, m, n) if derivatives else (0, 0, 0)
    dm_self, dc_self = np.zeros((*d_shape, 2)), np.zeros((*d_shape, 2, 2))
    dm_dt, dc_dt = np.zeros(d_shape), np.zeros((*d_shape, 2))
    item_copy, item_partition = np.nonzero(member.any(axis=2))
    needs_prune = np.zeros(len(item_copy), dtype=bool)
    # the rules and piece sizes of `coverage.evaluate` (the two area rules, the edge rule)
    nodes, node_weights = quadrature.segment_rule(quadrature.EDGE_PIECES, quadrature.EDGE_ORDER)
    time_code = {"none": 0, "paper": 1, "full": 2}[time_mode]
    previous_threads = numba.get_num_threads()
    if num_threads is not None:
        numba.set_num_threads(int(num_threads))
    try:
        _batch_kernels.evaluate_items(
            item_copy,
            item_partition,
            p,
            v,
            batch.origin,
            batch.region,
            batch.num_vertices,
            member,
            batch.num_robots,
            batch.base,
            kernels,
            reach,
            batch.precision_norm,
            two_a,
            batch.tolerances,
            quadrature.piece_nats(tau),
            quadrature.wide_piece_nats(tau),
            *coverage._area_rules(),
            nodes,
            node_weights,
            density.RELEVANCE_NATS,
            coverage._PRUNE_RANGE,
            bool(derivatives),
            time_code,
            bool(neighbours_only),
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
        )
    finally:
        numba.set_num_threads(previous_threads)

    # copies with a cell mass beyond exp(+-LOG_SAFE_RANGE) go through evaluate itself (below),
    # which rebuilds their plain-unit fields from the log fields
    extreme = np.isfinite(log_mass) & (np.abs(log_mass) > coverage.LOG_SAFE_RANGE)
    wide_copies = np.flatnonzero(np.any(extreme, axis=(1, 2)))
    if wide_copies.size:
        mass[wide_copies] = 0.0  # placeholders, overwritten below
        log_mass[wide_copies] = -np.inf
        if derivatives:
            dm_self[wide_copies], dm_dt[wide_copies] = 0.0, 0.0
    log_mass = np.where(member, log_mass, -np.inf)
    offset = p[:, None, :, :] - centroid
    sq = np.sum(offset * offset, axis=-1)
    cost = np.where(member, 0.5 * mass * sq, 0.0)
    with np.errstate(divide="ignore"):  # as evaluate: log 0 = -inf
        log_cost = np.where(member, np.log(0.5) + log_mass + np.log(sq), -np.inf)
    extra = {}
    if derivatives:
        dcost_dp = (
            mass[..., None] * (offset - np.einsum("emna,emnab->emnb", offset, dc_self)) + 0.5 * sq[..., None] * dm_self
        )
        dcost_dt = 0.5 * sq * dm_dt - mass * np.einsum("emna,emna->emn", offset, dc_dt)
        live = member & ~degenerate
        extra = dict(
            dmass_dp=dm_self,
            dcentroid_dp=dc_self,
            dcost_dp=np.where(live[..., None], dcost_dp, 0.0),
            dmass_dt=dm_dt,
            dcentroid_dt=dc_dt,
            dcost_dt=np.where(live, dcost_dt, 0.0),
        )
    result: dict[str, Any] = dict(
        member=member.copy(),
        mass=mass,
        centroid=centroid,
        cost=cost,
        total_cost=_team_totals(cost, batch),
        log_mass=log_mass,
        log_cost=log_cost,
        log_total_cost=_log_totals(log_cost),
        neighbours=neighbours,
        degenerate=degenerate,
        num_points=num_points,
        time_mode=time_mode,
        **extra,
    )
    if np.any(needs_prune) or wide_copies.size:  # large arenas: those copies go through evaluate itself
        copies = np.union1d(item_copy[needs_prune], wide_copies)
        _evaluate_copies(copies, batch, p, v, result, derivatives, time_mode, tau, neighbours_only)
    return BatchCoverage(**result)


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


def _evaluate_copies(copies, batch, p, v, result, derivatives, time_mode, tau, neighbours_only) -> None:
    """Overwrite the given copies' entries of ``result`` with `coverage.evaluate`'s."""
    for e in copies:
        sc = batch.scenarios[e]
        n, m = sc.num_robots, sc.num_demands
        cov = coverage.evaluate(
            sc,
            p[e, :n],
            v[e, :n],
            derivatives=derivatives,
            time_mode=time_mode,
            tau=tau,
            neighbours_only=neighbours_only,
        )
        for name in (
            "member",
            "mass",
            "centroid",
            "cost",
            "degenerate",
            "num_points",
            "neighbours",
            "log_mass",
            "log_cost",
        ) + (("dmass_dp", "dcentroid_dp", "dcost_dp", "dmass_dt", "dcentroid_dt", "dcost_dt") if derivatives else ()):
            target = result[name]
            target[e] = {"centroid": p[e, None, :, :], "log_mass": -np.inf, "log_cost": -np.inf}.get(name, 0)
            if name == "neighbours":
                target[e, :m, :n, :n] = cov.neighbours
            else:
                target[e, :m, :n] = getattr(cov, name)
        result["total_cost"][e] = cov.total_cost
        result["log_total_cost"][e] = cov.log_total_cost


def _log_totals(log_cost: np.ndarray) -> np.ndarray:
    """(E,) log J of every copy: `coverage.evaluate`'s log-sum-exp over the finite log costs."""
    out = np.full(log_cost.shape[0], -np.inf)
    for e in range(log_cost.shape[0]):
        finite = log_cost[e][np.isfinite(log_cost[e])]
        if finite.size:
            out[e] = float(np.logaddexp.reduce(finite))
    return out
