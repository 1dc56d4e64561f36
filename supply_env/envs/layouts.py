"""Observation and state vectors: where each quantity sits, and the pure functions that build them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from supply_env.control.controllers import lloyd_velocities
from supply_env.control.qp import limit_speed
from supply_env.maths.cost_gradient import cell_gradient
from supply_env.maths.coverage import BatchCoverage
from supply_env.problem.scenario import Scenario

__all__ = [
    "ObservationLayout",
    "StateLayout",
    "EpisodeArrays",
    "build_observations_batch",
    "build_state_batch",
    "step_block",
    "LOG10_RANGE",
    "FLOAT32_MAX",
]

#: Bound of the log-scale observations (log10 of cell mass and cost). It covers every positive
#: float64 (1e-323 ... 1e308): a member's empty cell (mass exactly 0) reads about -323.3,
#: non-members 0. Beyond float64 (large arenas, docs/large_arenas.md) the entries come from
#: `Coverage.log_mass` / ``log_cost`` and saturate at +-LOG10_RANGE.
LOG10_RANGE = 330.0

FLOAT32_MAX = float(np.finfo(np.float32).max)
_SMALLEST = float(np.finfo(np.float64).smallest_subnormal)
_TINY = float(np.finfo(np.float64).tiny)  # smallest normal float64, 2.2e-308

# --- observation layout (offsets inside each block; K-sized fields come last) -------------
#: Own block: normalised position (x, y).
OBS_POSITION = slice(0, 2)
#: Own block: last velocity as a fraction of v_max (x, y).
OBS_VELOCITY = slice(2, 4)
#: Own block: first of the K own supplies.
OBS_SUPPLIES_START = 4
#: Demand slot: 1 if the slot holds a demand of this episode, 0 for padding.
DEMAND_PRESENT = 0
#: Demand slot: 1 if the robot is in this demand's partition (eq. 5).
DEMAND_MEMBER = 1
#: Demand slot: demand location minus own position, normalised (x, y).
DEMAND_RELATIVE_LOCATION = slice(2, 4)
#: Demand slot: own cell's centroid minus own position, normalised (0 if not a member).
DEMAND_RELATIVE_CENTROID = slice(4, 6)
#: Demand slot: log10 of own cell mass m_i^j (0 if not a member).
DEMAND_LOG_MASS = 6
#: Demand slot: log10 of own cost J_i^j (0 if not a member).
DEMAND_LOG_COST = 7
#: Demand slot: number of Voronoi neighbours of own cell in this partition.
DEMAND_NEIGHBOUR_COUNT = 8
#: Demand slot: first of the K demanded quantities d[j, :].
DEMAND_QUANTITIES_START = 9
#: Neighbour slot: 1 if the slot holds a robot, 0 for padding.
NEIGHBOUR_PRESENT = 0
#: Neighbour slot: that robot's position minus own position, normalised (x, y).
NEIGHBOUR_RELATIVE_POSITION = slice(1, 3)
#: Neighbour slot: first of that robot's K supplies.
NEIGHBOUR_SUPPLIES_START = 3
#: Step block (``step_features=True``): Lloyd's command, the step to the mass-weighted centroid
#: of the robot's own cells at gain 1/dt, as a fraction of v_max (x, y; in the unit disk).
STEP_LLOYD = slice(0, 2)
#: Step block: the rest of the descent direction -dJ/dp_i, the part through the masses and
#: centroids of the robot's own and its Voronoi neighbours' cells (docs/maths.md §5.4), as a
#: velocity at gain 1/dt per unit of the robot's mass, over v_max, scaled onto the unit disk.
STEP_COUPLING = slice(2, 4)
#: Step block: the fraction of the episode elapsed, steps since reset over ``max_cycles`` (0
#: without a horizon): the robot's clock, the phase of the episode (Lloyd's step converges
#: within about 100 steps; the descent of the coupling pays after that, docs/training.md).
STEP_ELAPSED = 4
#: Entries of the step block.
STEP_SIZE = 5

# --- state layout -------------------------------------------------------------------------
#: Robot block: 1 if the robot takes part in this episode.
ROBOT_PRESENT = 0
#: Robot block: normalised position.
ROBOT_POSITION = slice(1, 3)
#: Robot block: last velocity as a fraction of v_max.
ROBOT_VELOCITY = slice(3, 5)
#: Robot block: first of the K supplies.
ROBOT_SUPPLIES_START = 5
#: Demand block (state): 1 if present.
STATE_DEMAND_PRESENT = 0
#: Demand block (state): normalised location.
STATE_DEMAND_LOCATION = slice(1, 3)
#: Demand block (state): first of the K demanded quantities.
STATE_DEMAND_QUANTITIES_START = 3
#: Cell block (one per demand j and robot i): 1 if robot i is in partition j.
CELL_MEMBER = 0
#: Cell block: centroid minus robot position, normalised.
CELL_RELATIVE_CENTROID = slice(1, 3)
#: Cell block: log10 mass.
CELL_LOG_MASS = 3
#: Cell block: log10 cost.
CELL_LOG_COST = 4
_CELL_SIZE = 5


def _log10(x: np.ndarray, member: np.ndarray, log_x: np.ndarray | None = None) -> np.ndarray:
    """log10 of a member's value, 0 for non-members, clipped to +-LOG10_RANGE; from ``log_x``
    (natural log) where ``x`` is not a normal float64 but its log is finite (large arenas)."""
    with np.errstate(divide="ignore"):
        logs = np.log10(np.maximum(x, _SMALLEST))
    if log_x is not None:
        outside = np.isfinite(log_x) & ~((x >= _TINY) & (x < np.inf))
        logs = np.where(outside, log_x / np.log(10.0), logs)
    return np.where(member, np.clip(logs, -LOG10_RANGE, LOG10_RANGE), 0.0)


@dataclass(frozen=True)
class ObservationLayout:
    """Where each quantity sits in a robot's observation vector (the table of
    `supply_env.envs.parallel.SupplyCoverageParallelEnv`; ``presence=True`` is its fixed roster).

    Offsets inside a block are the module constants ``OBS_*``, ``DEMAND_*`` and ``NEIGHBOUR_*``;
    `unpack` splits a (batch of) observation(s) into named arrays so that policies never need
    magic indices.
    """

    num_resources: int
    num_demand_slots: int
    num_neighbours: int
    presence: bool = False
    step_features: bool = False

    @property
    def demand_slot_size(self) -> int:
        return DEMAND_QUANTITIES_START + self.num_resources

    @property
    def neighbour_slot_size(self) -> int:
        return NEIGHBOUR_SUPPLIES_START + self.num_resources

    @property
    def demands_start(self) -> int:
        """Entries of the own block, which the demand slots follow."""
        return OBS_SUPPLIES_START + self.num_resources

    @property
    def neighbours_start(self) -> int:
        return self.demands_start + self.num_demand_slots * self.demand_slot_size

    @property
    def steps_start(self) -> int:
        """Start of the step block (``STEP_*``; the presence flag's index without one)."""
        return self.neighbours_start + self.num_neighbours * self.neighbour_slot_size

    @property
    def features_size(self) -> int:
        """Entries before the presence flag (the whole vector without one)."""
        return self.steps_start + STEP_SIZE * int(self.step_features)

    @property
    def presence_index(self) -> int:
        """Index of the presence flag (only with ``presence=True``)."""
        if not self.presence:
            raise AttributeError("this layout has no presence flag (presence=False)")
        return self.features_size

    @property
    def size(self) -> int:
        return self.features_size + int(self.presence)

    @property
    def supplies(self) -> slice:
        return slice(OBS_SUPPLIES_START, OBS_SUPPLIES_START + self.num_resources)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) of the observation Box, float32."""
        k = self.num_resources
        own_lo = np.r_[[-1.0, -1.0, -1.0, -1.0], np.zeros(k)]
        own_hi = np.r_[[1.0, 1.0, 1.0, 1.0], np.full(k, FLOAT32_MAX)]
        # Relative vectors between two points of the region are within +-2 once normalised.
        dem_lo = np.r_[[0.0, 0.0, -2.0, -2.0, -2.0, -2.0, -LOG10_RANGE, -LOG10_RANGE, 0.0], np.zeros(k)]
        dem_hi = np.r_[[1.0, 1.0, 2.0, 2.0, 2.0, 2.0, LOG10_RANGE, LOG10_RANGE, FLOAT32_MAX], np.full(k, FLOAT32_MAX)]
        nb_lo = np.r_[[0.0, -2.0, -2.0], np.zeros(k)]
        nb_hi = np.r_[[1.0, 2.0, 2.0], np.full(k, FLOAT32_MAX)]
        steps = int(self.step_features)  # two vectors in the unit disk, a fraction in [0, 1]
        step_lo, step_hi = np.tile([-1.0, -1.0, -1.0, -1.0, 0.0], steps), np.ones(STEP_SIZE * steps)
        flag_lo, flag_hi = np.zeros(int(self.presence)), np.ones(int(self.presence))
        low = np.concatenate(
            [
                own_lo,
                np.tile(dem_lo, self.num_demand_slots),
                np.tile(nb_lo, self.num_neighbours),
                step_lo,
                flag_lo,
            ]
        )
        high = np.concatenate(
            [
                own_hi,
                np.tile(dem_hi, self.num_demand_slots),
                np.tile(nb_hi, self.num_neighbours),
                step_hi,
                flag_hi,
            ]
        )
        return low.astype(np.float32), high.astype(np.float32)

    def unpack(self, observation: np.ndarray) -> dict[str, np.ndarray]:
        """Split observations of shape ``(..., size)`` into named arrays (views).

        Returns ``position`` (..., 2), ``velocity`` (..., 2), ``supplies`` (..., K),
        ``demand_present``, ``demand_member``, ``demand_log_mass``, ``demand_log_cost``,
        ``demand_neighbour_count`` (..., M), ``demand_relative_location``,
        ``demand_relative_centroid`` (..., M, 2), ``demand_quantities`` (..., M, K),
        ``neighbour_present`` (..., L), ``neighbour_relative_position`` (..., L, 2),
        ``neighbour_supplies`` (..., L, K), with M = ``num_demand_slots`` and
        L = ``num_neighbours``; with ``step_features=True`` also ``lloyd_step``,
        ``coupling_step`` (..., 2) and ``elapsed`` (...); with ``presence=True`` also ``present`` (...).
        """
        obs = np.asarray(observation)
        if obs.shape[-1:] != (self.size,):
            raise ValueError(f"observation must have shape (..., {self.size}), got {obs.shape}")
        batch = obs.shape[:-1]
        dem = obs[..., self.demands_start : self.neighbours_start].reshape(
            *batch, self.num_demand_slots, self.demand_slot_size
        )
        nb = obs[..., self.neighbours_start : self.steps_start].reshape(
            *batch, self.num_neighbours, self.neighbour_slot_size
        )
        fields = {
            "position": obs[..., OBS_POSITION],
            "velocity": obs[..., OBS_VELOCITY],
            "supplies": obs[..., self.supplies],
            "demand_present": dem[..., DEMAND_PRESENT],
            "demand_member": dem[..., DEMAND_MEMBER],
            "demand_relative_location": dem[..., DEMAND_RELATIVE_LOCATION],
            "demand_relative_centroid": dem[..., DEMAND_RELATIVE_CENTROID],
            "demand_log_mass": dem[..., DEMAND_LOG_MASS],
            "demand_log_cost": dem[..., DEMAND_LOG_COST],
            "demand_neighbour_count": dem[..., DEMAND_NEIGHBOUR_COUNT],
            "demand_quantities": dem[..., DEMAND_QUANTITIES_START:],
            "neighbour_present": nb[..., NEIGHBOUR_PRESENT],
            "neighbour_relative_position": nb[..., NEIGHBOUR_RELATIVE_POSITION],
            "neighbour_supplies": nb[..., NEIGHBOUR_SUPPLIES_START:],
        }
        if self.step_features:
            steps = obs[..., self.steps_start : self.features_size]
            fields["lloyd_step"], fields["coupling_step"] = steps[..., STEP_LLOYD], steps[..., STEP_COUPLING]
            fields["elapsed"] = steps[..., STEP_ELAPSED]
        if self.presence:
            fields["present"] = obs[..., self.presence_index]
        return fields


@dataclass(frozen=True)
class StateLayout:
    """Where each quantity sits in the global state vector (for centralised critics).

    Three blocks: one per possible robot (``5 + K`` entries: ``ROBOT_*``), one per demand
    slot (``3 + K``: ``STATE_DEMAND_*``), and one per (demand slot j, robot i) cell, j-major
    (5 entries: ``CELL_*``). Absent robots, padded demands and non-member cells are zeros.
    """

    num_resources: int
    num_robot_slots: int
    num_demand_slots: int

    @property
    def robot_size(self) -> int:
        return ROBOT_SUPPLIES_START + self.num_resources

    @property
    def demand_size(self) -> int:
        return STATE_DEMAND_QUANTITIES_START + self.num_resources

    @property
    def demands_start(self) -> int:
        return self.num_robot_slots * self.robot_size

    @property
    def cells_start(self) -> int:
        return self.demands_start + self.num_demand_slots * self.demand_size

    @property
    def size(self) -> int:
        return self.cells_start + self.num_demand_slots * self.num_robot_slots * _CELL_SIZE

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) of the state Box, float32."""
        k = self.num_resources
        rob_lo = np.r_[[0.0, -1.0, -1.0, -1.0, -1.0], np.zeros(k)]
        rob_hi = np.r_[[1.0, 1.0, 1.0, 1.0, 1.0], np.full(k, FLOAT32_MAX)]
        dem_lo = np.r_[[0.0, -1.0, -1.0], np.zeros(k)]
        dem_hi = np.r_[[1.0, 1.0, 1.0], np.full(k, FLOAT32_MAX)]
        cell_lo = np.array([0.0, -2.0, -2.0, -LOG10_RANGE, -LOG10_RANGE])
        cell_hi = np.array([1.0, 2.0, 2.0, LOG10_RANGE, LOG10_RANGE])
        cells = self.num_demand_slots * self.num_robot_slots
        low = np.concatenate(
            [np.tile(rob_lo, self.num_robot_slots), np.tile(dem_lo, self.num_demand_slots), np.tile(cell_lo, cells)]
        )
        high = np.concatenate(
            [np.tile(rob_hi, self.num_robot_slots), np.tile(dem_hi, self.num_demand_slots), np.tile(cell_hi, cells)]
        )
        return low.astype(np.float32), high.astype(np.float32)

    def unpack(self, state: np.ndarray) -> dict[str, np.ndarray]:
        """Split states of shape ``(..., size)`` into named arrays (views).

        Returns ``robot_present`` (..., N), ``robot_position``, ``robot_velocity`` (..., N, 2),
        ``robot_supplies`` (..., N, K), ``demand_present`` (..., M), ``demand_location``
        (..., M, 2), ``demand_quantities`` (..., M, K), ``cell_member``, ``cell_log_mass``,
        ``cell_log_cost`` (..., M, N) and ``cell_relative_centroid`` (..., M, N, 2).
        """
        st = np.asarray(state)
        if st.shape[-1:] != (self.size,):
            raise ValueError(f"state must have shape (..., {self.size}), got {st.shape}")
        batch = st.shape[:-1]
        rob = st[..., : self.demands_start].reshape(*batch, self.num_robot_slots, self.robot_size)
        dem = st[..., self.demands_start : self.cells_start].reshape(*batch, self.num_demand_slots, self.demand_size)
        cell = st[..., self.cells_start :].reshape(*batch, self.num_demand_slots, self.num_robot_slots, _CELL_SIZE)
        return {
            "robot_present": rob[..., ROBOT_PRESENT],
            "robot_position": rob[..., ROBOT_POSITION],
            "robot_velocity": rob[..., ROBOT_VELOCITY],
            "robot_supplies": rob[..., ROBOT_SUPPLIES_START:],
            "demand_present": dem[..., STATE_DEMAND_PRESENT],
            "demand_location": dem[..., STATE_DEMAND_LOCATION],
            "demand_quantities": dem[..., STATE_DEMAND_QUANTITIES_START:],
            "cell_member": cell[..., CELL_MEMBER],
            "cell_relative_centroid": cell[..., CELL_RELATIVE_CENTROID],
            "cell_log_mass": cell[..., CELL_LOG_MASS],
            "cell_log_cost": cell[..., CELL_LOG_COST],
        }


@dataclass(frozen=True, eq=False)
class EpisodeArrays:
    """What the builders read from E copies' scenarios, padded to N robots, M demands.

    Rows ``i >= num_robots[e]`` (absent robots) and ``j >= num_demands[e]`` (padded demands) are
    zeros. The arrays are written in place by `set` (one copy at its reset). Positions are
    normalised as ``(p - centre) / scale``: the centre of the region's bounding box and half its
    longer side, so points of the region map into [-1, 1] and differences of two into [-2, 2].
    """

    num_robots: np.ndarray  # (E,) int
    num_demands: np.ndarray  # (E,) int
    v_max: np.ndarray  # (E,)
    dt: np.ndarray  # (E,)
    supplies: np.ndarray  # (E, N, K)
    demand_locations: np.ndarray  # (E, M, 2)
    demands: np.ndarray  # (E, M, K)
    centre: np.ndarray  # (E, 2)
    scale: np.ndarray  # (E,)

    @classmethod
    def empty(cls, num_copies: int, num_robots: int, num_demands: int, num_resources: int) -> EpisodeArrays:
        e, n, m, k = num_copies, num_robots, num_demands, num_resources
        return cls(
            np.zeros(e, dtype=np.int64),
            np.zeros(e, dtype=np.int64),
            np.ones(e),
            np.ones(e),
            np.zeros((e, n, k)),
            np.zeros((e, m, 2)),
            np.zeros((e, m, k)),
            np.zeros((e, 2)),
            np.ones(e),
        )

    def set(self, index: int, scenario: Scenario) -> None:
        """Copy ``index`` now holds ``scenario``."""
        n, m = scenario.num_robots, scenario.num_demands
        self.num_robots[index], self.num_demands[index] = n, m
        self.v_max[index] = scenario.v_max
        self.dt[index] = scenario.dt
        self.supplies[index] = 0.0
        self.supplies[index, :n] = scenario.supplies
        self.demand_locations[index] = 0.0
        self.demand_locations[index, :m] = scenario.demand_locations
        self.demands[index] = 0.0
        self.demands[index, :m] = scenario.demands
        xmin, ymin, xmax, ymax = scenario.bounds
        self.centre[index] = (xmin + xmax) / 2.0, (ymin + ymax) / 2.0
        self.scale[index] = max(xmax - xmin, ymax - ymin) / 2.0


def build_observations_batch(
    layout: ObservationLayout,
    episode: EpisodeArrays,
    positions: np.ndarray,
    velocities: np.ndarray,
    coverage: BatchCoverage,
    *,
    comm_radius: float | None = None,
    elapsed: np.ndarray | None = None,
) -> np.ndarray:
    """Observations of every robot of E copies at once, float32 ``(E, N, layout.size)``.

    ``positions``, ``velocities`` (E, N, 2); ``coverage`` of those positions, whose ``member``,
    ``mass``, ``cost`` (E, M, N), ``centroid`` (E, M, N, 2), ``neighbours`` (E, M, N, N) and
    ``log_mass``, ``log_cost`` are read (non-members' centroid at the robot). The log10 entries
    come from the log fields where ``mass`` / ``cost`` is inf or below 2.2e-308
    (`LOG10_RANGE`). Rows of absent robots are zeros.

    Demand slots: with M <= ``layout.num_demand_slots`` slot j holds demand j and the rest are
    padding; with more demands than slots each robot's slots hold the ``num_demand_slots``
    demands nearest to it, nearest first (ties by index), so that one layout serves any M.
    Neighbour slots hold the nearest other robots, nearest first; with ``comm_radius``
    (metres) only those within that distance, the other slots padding. With
    ``layout.step_features`` ``coverage`` must have the pairwise derivatives and ``elapsed``
    (E,) is each copy's fraction of the episode elapsed (`step_block`).
    Elementwise numpy over the batch: each copy's rows are the float32 numbers of that copy alone.
    """
    lay, ep = layout, episode
    member, centroid, neighbours = coverage.member, coverage.centroid, coverage.neighbours
    e_count, n = positions.shape[:2]
    m = member.shape[1]
    present = np.arange(n)[None, :] < ep.num_robots[:, None]  # (E, N)
    demand_present = np.arange(m)[None, :] < ep.num_demands[:, None]  # (E, M)
    scale = ep.scale[:, None, None]
    p = (positions - ep.centre[:, None, :]) / scale
    obs = np.zeros((e_count, n, lay.features_size))
    obs[..., OBS_POSITION] = p
    obs[..., OBS_VELOCITY] = np.clip(velocities / ep.v_max[:, None, None], -1.0, 1.0)  # projection adds ~1e-6
    obs[..., lay.supplies] = ep.supplies

    tokens = np.zeros((e_count, n, m, lay.demand_slot_size))
    tokens[..., DEMAND_PRESENT] = demand_present[:, None, :]
    tokens[..., DEMAND_MEMBER] = member.transpose(0, 2, 1)
    locations = (ep.demand_locations[:, :m] - ep.centre[:, None, :]) / scale
    relative = locations[:, None, :, :] - p[:, :, None, :]
    tokens[..., DEMAND_RELATIVE_LOCATION] = np.where(demand_present[:, None, :, None], relative, 0.0)
    # Non-members have centroid = own position, so their relative centroid is 0.
    tokens[..., DEMAND_RELATIVE_CENTROID] = (centroid - positions[:, None]).transpose(0, 2, 1, 3) / scale[..., None]
    tokens[..., DEMAND_LOG_MASS] = _log10(coverage.mass, member, coverage.log_mass).transpose(0, 2, 1)
    tokens[..., DEMAND_LOG_COST] = _log10(coverage.cost, member, coverage.log_cost).transpose(0, 2, 1)
    tokens[..., DEMAND_NEIGHBOUR_COUNT] = neighbours.sum(axis=3).transpose(0, 2, 1)
    tokens[..., DEMAND_QUANTITIES_START:] = ep.demands[:, None, :m]
    dem = np.zeros((e_count, n, lay.num_demand_slots, lay.demand_slot_size))
    if m <= lay.num_demand_slots:
        dem[:, :, :m] = tokens
    else:
        far = np.where(demand_present[:, None, :], np.hypot(relative[..., 0], relative[..., 1]), np.inf)
        nearest = np.argsort(far, axis=2, kind="stable")[..., : lay.num_demand_slots]
        dem[:] = np.take_along_axis(tokens, nearest[..., None], axis=2)
    obs[..., lay.demands_start : lay.neighbours_start] = dem.reshape(e_count, n, -1)

    slots = min(lay.num_neighbours, n - 1)
    if slots > 0:
        diff = p[:, None, :, :] - p[:, :, None, :]  # [e, i, l] = p_l - p_i
        dist = np.hypot(diff[..., 0], diff[..., 1])
        dist[:, np.arange(n), np.arange(n)] = np.inf
        dist = np.where(present[:, None, :], dist, np.inf)  # absent robots sort last
        nearest = np.argsort(dist, axis=2, kind="stable")[..., :slots]
        filled = np.arange(slots)[None, :] < np.minimum(lay.num_neighbours, ep.num_robots - 1)[:, None]  # (E, L)
        copy, row = np.arange(e_count)[:, None, None], np.arange(n)[None, :, None]
        filled = np.broadcast_to(filled[:, None, :], (e_count, n, slots))
        if comm_radius is not None:  # in metres: the distance of the unnormalised positions
            offset = positions[copy, nearest] - positions[:, :, None, :]
            filled = filled & (np.hypot(offset[..., 0], offset[..., 1]) <= comm_radius)
        nb = np.zeros((e_count, n, lay.num_neighbours, lay.neighbour_slot_size))
        nb[:, :, :slots, NEIGHBOUR_PRESENT] = filled
        nb[:, :, :slots, NEIGHBOUR_RELATIVE_POSITION] = np.where(filled[..., None], diff[copy, row, nearest], 0.0)
        nb[:, :, :slots, NEIGHBOUR_SUPPLIES_START:] = np.where(filled[..., None], ep.supplies[copy, nearest], 0.0)
        obs[..., lay.neighbours_start : lay.steps_start] = nb.reshape(e_count, n, -1)
    if lay.step_features:
        assert elapsed is not None, "the step features need the fraction of the episode elapsed"
        obs[..., lay.steps_start : lay.features_size] = step_block(episode, positions, coverage)
        obs[..., lay.steps_start + STEP_ELAPSED] = np.clip(elapsed, 0.0, 1.0)[:, None]
    out = np.zeros((e_count, n, lay.size), dtype=np.float32)
    out[..., : lay.features_size] = obs  # float64 -> float32 once, as the observation space is
    if lay.presence:
        out[..., lay.presence_index] = 1.0
    out[~present] = 0.0
    return out


def step_block(episode: EpisodeArrays, positions: np.ndarray, coverage: BatchCoverage) -> np.ndarray:
    """(E, N, STEP_SIZE) the step vectors of every robot (`STEP_LLOYD`, `STEP_COUPLING`;
    `STEP_ELAPSED` is left 0 for the caller, who knows the clock).

    Both come from cells a robot computes from its neighbourhood: Lloyd's command from its own,
    the coupling from ``cell_gradient`` over its own and its Voronoi neighbours' cells (the
    descent direction Lloyd leaves out: moving p_i moves those cells' edges and the density).
    Where the coupling is not finite (a cell's mass beyond float64, docs/large_arenas.md) it
    reads 0.
    """
    cov = coverage
    assert cov.dmass_dp_all is not None and cov.dcentroid_dp_all is not None, "needs pairwise derivatives"
    v_max, dt = episode.v_max[:, None, None], episode.dt[:, None, None]
    out = np.zeros((*positions.shape[:2], STEP_SIZE))
    out[..., STEP_LLOYD] = lloyd_velocities(cov, positions, dt, v_max) / v_max
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        grad = cell_gradient(
            cov.member, cov.mass, cov.centroid, positions, cov.dmass_dp_all, cov.dcentroid_dp_all, cov.neighbours
        )
        mass = np.where(cov.member, cov.mass, 0.0).sum(axis=-2)[..., None]  # (E, N, 1)
        velocity = -grad / np.where(mass > 0, mass, 1.0) / dt / v_max
    velocity = np.where(np.isfinite(velocity).all(axis=-1, keepdims=True) & (mass > 0), velocity, 0.0)
    out[..., STEP_COUPLING] = limit_speed(velocity, 1.0)
    return out


def build_state_batch(
    layout: StateLayout, episode: EpisodeArrays, positions: np.ndarray, velocities: np.ndarray, coverage: BatchCoverage
) -> np.ndarray:
    """The global states of E copies, float32 ``(E, layout.size)``; arguments as
    `build_observations_batch` (N <= ``num_robot_slots``, M <= ``num_demand_slots``)."""
    lay, ep = layout, episode
    member = coverage.member
    e_count, n = positions.shape[:2]
    m = member.shape[1]
    present = (np.arange(n)[None, :] < ep.num_robots[:, None])[..., None]
    demand_present = (np.arange(m)[None, :] < ep.num_demands[:, None])[..., None]
    scale = ep.scale[:, None, None]
    robots = np.zeros((e_count, lay.num_robot_slots, lay.robot_size))
    robots[:, :n, ROBOT_PRESENT] = present[..., 0]
    robots[:, :n, ROBOT_POSITION] = np.where(present, (positions - ep.centre[:, None, :]) / scale, 0.0)
    velocity = np.clip(velocities / ep.v_max[:, None, None], -1.0, 1.0)  # projection can add ~1e-6
    robots[:, :n, ROBOT_VELOCITY] = np.where(present, velocity, 0.0)
    robots[:, :n, ROBOT_SUPPLIES_START:] = ep.supplies[:, :n]
    demands = np.zeros((e_count, lay.num_demand_slots, lay.demand_size))
    demands[:, :m, STATE_DEMAND_PRESENT] = demand_present[..., 0]
    location = (ep.demand_locations[:, :m] - ep.centre[:, None, :]) / scale
    demands[:, :m, STATE_DEMAND_LOCATION] = np.where(demand_present, location, 0.0)
    demands[:, :m, STATE_DEMAND_QUANTITIES_START:] = ep.demands[:, :m]
    cells = np.zeros((e_count, lay.num_demand_slots, lay.num_robot_slots, _CELL_SIZE))
    cells[:, :m, :n, CELL_MEMBER] = member
    cells[:, :m, :n, CELL_RELATIVE_CENTROID] = (coverage.centroid - positions[:, None]) / scale[..., None]
    cells[:, :m, :n, CELL_LOG_MASS] = _log10(coverage.mass, member, coverage.log_mass)
    cells[:, :m, :n, CELL_LOG_COST] = _log10(coverage.cost, member, coverage.log_cost)
    flat = [robots.reshape(e_count, -1), demands.reshape(e_count, -1), cells.reshape(e_count, -1)]
    return np.concatenate(flat, axis=1).astype(np.float32)
