"""The PettingZoo ``ParallelEnv``: robots with supplies covering demand locations.

One robot per agent, all acting at once. The maths (Voronoi partitions, the density of
eqs. (6)-(8), cell masses, centroids and the cost of eq. (9)) lives in `supply_env.coverage`;
this module is a thin stateful wrapper around one `evaluate` call per step.

==========  ===============================================================================
Agents      ``robot_0`` ... ``robot_{N-1}``; ``possible_agents`` has the family's largest N
Actions     ``Box(-1, 1, (2,), float64)`` per robot: velocity as a fraction of ``v_max``
Observation ``Box(float32)`` of `ObservationLayout.size` entries, the same for every robot
State       ``Box(float32)`` of `StateLayout.size` entries (positions, supplies, demands,
            every cell's centroid, mass and cost)
Reward      ``-cost`` of eq. (9): individual, team or a blend (``reward``)
==========  ===============================================================================

Use::

    import supply_env
    env = supply_env.parallel_env(scenario="paper1")
    observations, infos = env.reset(seed=0)
    while env.agents:
        actions = {agent: env.action_space(agent).sample() for agent in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import logger, spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from supply_env import scenarios
from supply_env.coverage import TIME_MODES, Coverage, evaluate
from supply_env.scenario import Scenario
from supply_env.simulation import step_positions

__all__ = [
    "SupplyCoverageParallelEnv",
    "parallel_env",
    "aec_env",
    "ObservationLayout",
    "StateLayout",
    "SCENARIO_NAMES",
    "DEFAULT_TAU",
    "DEFAULT_NUM_NEIGHBOURS",
    "LOG10_RANGE",
]

#: Names accepted by ``scenario=`` (see `SupplyCoverageParallelEnv`).
SCENARIO_NAMES = ("paper1", "paper2", "hardware1", "hardware2")

#: Quadrature accuracy the environment uses by default (``evaluate``'s ``tau``; larger is
#: coarser and faster). Coarser than `supply_env.quadrature.DEFAULT_TAU` (10), about 35 % less
#: time per step: on the paper's scenarios, the maths test cases and the hardware arena every
#: robot's cost and the team cost stay within 1e-5 relative of an accurate evaluation (the
#: issue allows 1e-4; ``tests/test_env.py::test_default_tau_reward_accuracy``). With the
#: order-8 rule the error jumps to ~2e-4 at tau = 24, hence 16 and not more.
DEFAULT_TAU = 16.0

#: Nearest robots in each observation by default: the mean number of Voronoi neighbours of a
#: planar point set is 6, so this covers a typical cell's neighbourhood.
DEFAULT_NUM_NEIGHBOURS = 6

#: Bound of the log-scale observations (log10 of cell mass and cost). It covers every positive
#: float64 (1e-323 ... 1e308): the hardware arena's costs reach 1e52, and a member's empty cell
#: (mass exactly 0) reads as log10 of the smallest float64, about -323.3. Non-members read 0.
LOG10_RANGE = 330.0

_FLOAT32_MAX = float(np.finfo(np.float32).max)
_SMALLEST = float(np.finfo(np.float64).smallest_subnormal)
_REWARD_TRANSFORMS = ("none", "log1p")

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


def _log10(x: np.ndarray, member: np.ndarray) -> np.ndarray:
    """log10 of a member's value (0 maps to about -323.3), 0 for non-members."""
    logs = np.clip(np.log10(np.maximum(x, _SMALLEST)), -LOG10_RANGE, LOG10_RANGE)
    return np.where(member, logs, 0.0)


@dataclass(frozen=True)
class ObservationLayout:
    """Where each quantity sits in a robot's observation vector.

    Three blocks, one after the other: the robot itself (``4 + K`` entries), one slot per
    demand (``num_demand_slots`` slots of ``9 + K``), one slot per nearest robot
    (``num_neighbours`` slots of ``3 + K``). Offsets inside a block are the module constants
    ``OBS_*``, ``DEMAND_*`` and ``NEIGHBOUR_*``; `unpack` splits a (batch of) observation(s)
    into named arrays so that policies never need magic indices.
    """

    num_resources: int
    num_demand_slots: int
    num_neighbours: int

    @property
    def own_size(self) -> int:
        return OBS_SUPPLIES_START + self.num_resources

    @property
    def demand_slot_size(self) -> int:
        return DEMAND_QUANTITIES_START + self.num_resources

    @property
    def neighbour_slot_size(self) -> int:
        return NEIGHBOUR_SUPPLIES_START + self.num_resources

    @property
    def demands_start(self) -> int:
        return self.own_size

    @property
    def neighbours_start(self) -> int:
        return self.demands_start + self.num_demand_slots * self.demand_slot_size

    @property
    def size(self) -> int:
        return self.neighbours_start + self.num_neighbours * self.neighbour_slot_size

    @property
    def supplies(self) -> slice:
        return slice(OBS_SUPPLIES_START, OBS_SUPPLIES_START + self.num_resources)

    def demand_slot(self, j: int) -> slice:
        """Slice of demand slot ``j`` in the full observation."""
        start = self.demands_start + j * self.demand_slot_size
        return slice(start, start + self.demand_slot_size)

    def neighbour_slot(self, k: int) -> slice:
        """Slice of neighbour slot ``k`` (k-th nearest robot) in the full observation."""
        start = self.neighbours_start + k * self.neighbour_slot_size
        return slice(start, start + self.neighbour_slot_size)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) of the observation Box, float32."""
        k = self.num_resources
        own_lo = np.r_[[-1.0, -1.0, -1.0, -1.0], np.zeros(k)]
        own_hi = np.r_[[1.0, 1.0, 1.0, 1.0], np.full(k, _FLOAT32_MAX)]
        # Relative vectors between two points of the region are within +-2 once normalised.
        dem_lo = np.r_[[0.0, 0.0, -2.0, -2.0, -2.0, -2.0, -LOG10_RANGE, -LOG10_RANGE, 0.0], np.zeros(k)]
        dem_hi = np.r_[[1.0, 1.0, 2.0, 2.0, 2.0, 2.0, LOG10_RANGE, LOG10_RANGE, _FLOAT32_MAX], np.full(k, _FLOAT32_MAX)]
        nb_lo = np.r_[[0.0, -2.0, -2.0], np.zeros(k)]
        nb_hi = np.r_[[1.0, 2.0, 2.0], np.full(k, _FLOAT32_MAX)]
        low = np.concatenate([own_lo, np.tile(dem_lo, self.num_demand_slots), np.tile(nb_lo, self.num_neighbours)])
        high = np.concatenate([own_hi, np.tile(dem_hi, self.num_demand_slots), np.tile(nb_hi, self.num_neighbours)])
        return low.astype(np.float32), high.astype(np.float32)

    def unpack(self, observation: np.ndarray) -> dict[str, np.ndarray]:
        """Split observations of shape ``(..., size)`` into named arrays (views).

        Returns ``position`` (..., 2), ``velocity`` (..., 2), ``supplies`` (..., K),
        ``demand_present``, ``demand_member``, ``demand_log_mass``, ``demand_log_cost``,
        ``demand_neighbour_count`` (..., M), ``demand_relative_location``,
        ``demand_relative_centroid`` (..., M, 2), ``demand_quantities`` (..., M, K),
        ``neighbour_present`` (..., L), ``neighbour_relative_position`` (..., L, 2),
        ``neighbour_supplies`` (..., L, K), with M = ``num_demand_slots`` and
        L = ``num_neighbours``.
        """
        obs = np.asarray(observation)
        if obs.shape[-1:] != (self.size,):
            raise ValueError(f"observation must have shape (..., {self.size}), got {obs.shape}")
        batch = obs.shape[:-1]
        dem = obs[..., self.demands_start : self.neighbours_start].reshape(
            *batch, self.num_demand_slots, self.demand_slot_size
        )
        nb = obs[..., self.neighbours_start :].reshape(*batch, self.num_neighbours, self.neighbour_slot_size)
        return {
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
        rob_hi = np.r_[[1.0, 1.0, 1.0, 1.0, 1.0], np.full(k, _FLOAT32_MAX)]
        dem_lo = np.r_[[0.0, -1.0, -1.0], np.zeros(k)]
        dem_hi = np.r_[[1.0, 1.0, 1.0], np.full(k, _FLOAT32_MAX)]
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


@dataclass(frozen=True)
class _ScenarioSource:
    """How an episode's scenario is obtained, and the largest sizes it can have."""

    label: str
    draw: Callable[[np.random.Generator], Scenario]
    max_robots: int
    max_demands: int
    num_resources: int


def _named_source(name: str) -> _ScenarioSource:
    if name in ("paper1", "paper2"):
        which = int(name[-1])
        # Draw once only to read K (fixed per family); the sizes come from the family's bounds.
        k = scenarios.paper(which, seed=0).num_resources
        return _ScenarioSource(
            label=name,
            draw=lambda rng: scenarios.paper(which, seed=rng),
            max_robots=scenarios.PAPER_MAX_ROBOTS[which],
            max_demands=scenarios.PAPER_MAX_DEMANDS[which],
            num_resources=k,
        )
    fixed = scenarios.hardware(int(name[-1]))
    return _fixed_source(fixed, name)


def _fixed_source(scenario: Scenario, label: str) -> _ScenarioSource:
    return _ScenarioSource(
        label=label,
        draw=lambda rng: scenario,
        max_robots=scenario.num_robots,
        max_demands=scenario.num_demands,
        num_resources=scenario.num_resources,
    )


def _resolve_source(scenario: Any) -> _ScenarioSource:
    if isinstance(scenario, str):
        if scenario not in SCENARIO_NAMES:
            raise ValueError(
                f"scenario must be one of {SCENARIO_NAMES}, a Scenario or a callable rng -> Scenario, got {scenario!r}"
            )
        return _named_source(scenario)
    if isinstance(scenario, Scenario):
        return _fixed_source(scenario, scenario.name or "custom")
    if callable(scenario):
        # Only the sizes are read from this probe draw (a fixed seed, so construction stays
        # deterministic); every episode draws from the reset seed's generator.
        probe = scenario(np.random.default_rng(0))
        if not isinstance(probe, Scenario):
            raise TypeError(f"scenario callable must return a Scenario, got {type(probe).__name__}")
        source = _fixed_source(probe, getattr(scenario, "__name__", "callable"))
        return _ScenarioSource(source.label, scenario, source.max_robots, source.max_demands, source.num_resources)
    raise TypeError(
        f"scenario must be one of {SCENARIO_NAMES}, a Scenario or a callable rng -> Scenario, got {scenario!r}"
    )


def _positive_int(name: str, value: Any, *, allow_none: bool = False, minimum: int = 1) -> int | None:
    if value is None and allow_none:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an int, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value!r}")
    return int(value)


class SupplyCoverageParallelEnv(ParallelEnv):
    """Heterogeneous robots carrying K resource types deploy to M demand locations.

    ## Description

    Coffey & Pierson, "Heterogeneous Coverage and Multi-Resource Allocation in
    Supply-Constrained Teams". Robot i carries ``s[i, k]`` units of resource k; demand j at
    ``mu_j`` asks for ``d[j, k]``. Robot i takes part in partition j if it carries some
    resource j needs (eq. 5). Each partition is a Voronoi diagram of its robots clipped to the
    region, weighted by the density ``phi_j`` of eqs. (6)-(8): high near the demand and low
    where robots with large matching supplies already are. Robot i's cost in partition j is
    ``J_i^j = 1/2 m_i^j |p_i - c_i^j|^2`` (cell mass m and centroid c, eq. 3); the team cost
    is ``J = sum_i sum_j J_i^j`` (eq. 9). Robots move as single integrators, ``p' = u``, with
    ``|u| <= v_max``, integrated with the scenario's time step ``dt``.

    ## Action Space

    ``Box(-1, 1, (2,), float64)`` per robot: the commanded velocity as a fraction of
    ``v_max``. Actions outside the unit disk are scaled onto it (so ``|u| <= v_max``); the
    robot moves ``p <- p + dt * v_max * a``, kept inside the region by
    `supply_env.simulation.step_positions` (the step `supply_env.simulate` takes). An
    action of the wrong shape or with NaN/inf raises ``ValueError``; every live agent must
    act. (float64 so that scripted controllers reproduce `supply_env.simulate` exactly.)

    ## Observation Space

    ``Box(float32)`` of ``4 + K + M (9 + K) + L (3 + K)`` entries, identical for every robot,
    with K resource types, M = the family's largest number of demands and L =
    ``num_neighbours`` (paper scenario 1: K = 2, M = 2, L = 6 gives 58). Positions are
    normalised to the region: ``(p - centre) / h`` with the centre of the region's bounding
    box and ``h`` half its longer side, so positions lie in [-1, 1] and differences of two
    points in [-2, 2]. Quantities are in the scenario's own units (wrap with a normalising
    wrapper for training). `ObservationLayout.unpack` returns every field by name.

    | Num                 | Observation                                         | Min | Max |
    |---------------------|-----------------------------------------------------|-----|-----|
    | 0, 1                | own position (normalised)                           | -1  | 1   |
    | 2, 3                | own last velocity / v_max                           | -1  | 1   |
    | 4 ... 3+K           | own supplies s[i, :]                                | 0   | inf |
    | b_j + 0             | demand j present (0: padding)                       | 0   | 1   |
    | b_j + 1             | member of partition j (eq. 5)                       | 0   | 1   |
    | b_j + 2, 3          | mu_j - p_i (normalised)                             | -2  | 2   |
    | b_j + 4, 5          | c_i^j - p_i, own cell's centroid (0 if no member)   | -2  | 2   |
    | b_j + 6             | log10 m_i^j, own cell mass (0 if no member)         | -R  | R   |
    | b_j + 7             | log10 J_i^j, own cost in partition j (0 if no mem.) | -R  | R   |
    | b_j + 8             | number of Voronoi neighbours in partition j         | 0   | inf |
    | b_j + 9 ... 8+K     | demanded quantities d[j, :]                         | 0   | inf |
    | n_l + 0             | neighbour l present (0: padding)                    | 0   | 1   |
    | n_l + 1, 2          | p_l - p_i of the l-th nearest robot (normalised)    | -2  | 2   |
    | n_l + 3 ... 2+K     | that robot's supplies                               | 0   | inf |

    with ``b_j = 4 + K + j (9 + K)`` for demand slots j = 0 .. M-1, ``n_l = 4 + K + M (9 + K)
    + l (3 + K)`` for neighbour slots l = 0 .. L-1 (nearest first, ties by index), and
    ``R = LOG10_RANGE`` (a member's zero mass reads about -323). "inf" is float32's largest
    value. Every entry is something robot i can know from its own cells and its neighbours
    (cells of one partition are computed from the positions of the partition's robots).

    ## State

    `state()` returns the full configuration for centralised critics: for every possible robot
    (present flag, normalised position, velocity / v_max, supplies), every demand slot
    (present flag, normalised location, quantities) and every (demand, robot) cell (member
    flag, relative centroid, log10 mass, log10 cost). See `StateLayout`.

    ## Rewards

    With ``J_i = sum_j J_i^j`` (robot i's cost) and ``J`` the team cost, all after the move:
    ``reward="individual"`` gives robot i ``-J_i`` (these sum to ``-J``), ``"team"`` gives
    every robot ``-J``, and a float ``w`` in [0, 1] gives ``-(w J_i + (1 - w) J)`` (MPE's
    ``local_ratio``: 1 is individual, 0 is team). The cost is unscaled by default;
    ``reward_transform="log1p"`` uses ``-log(1 + cost)`` instead (J spans many decades).
    ``info[agent]`` always carries the raw ``"cost"`` (``J_i``) and ``"team_cost"`` (``J``).

    ## Starting State

    The scenario's initial positions, zero velocities. ``"paper1"`` and ``"paper2"`` draw a
    fresh scenario from Table I at every reset (paper 1: N uniform in 5..15, so ``agents`` is
    the first N of ``possible_agents``), using the reset seed's generator.

    ## Episode End

    - Truncation: after ``max_cycles`` steps (``None``: never).
    - Termination: never, unless ``terminate_below_cost`` is set: then when ``J`` falls to or
      below it (all robots terminate together).

    After either, ``agents`` is empty and `reset` must be called.

    ## Arguments

    - ``scenario``: ``"paper1"`` (default), ``"paper2"``, ``"hardware1"``, ``"hardware2"``, a
      `Scenario` (used every episode) or a callable ``rng -> Scenario`` drawn at every reset
      with the env's ``np_random``. A callable is called once at construction with
      ``default_rng(0)`` to size the spaces; pass ``max_robots``/``max_demands`` if it can
      draw larger teams or more demands than that first draw.
    - ``max_cycles``: steps before truncation (default 500).
    - ``reward``: ``"individual"`` (default), ``"team"`` or a float in [0, 1] (see Rewards).
    - ``reward_transform``: ``"none"`` (default) or ``"log1p"``.
    - ``num_neighbours``: nearest robots in each observation (default 6).
    - ``tau``: quadrature accuracy passed to `supply_env.coverage.evaluate` (smaller is more
      accurate; default `DEFAULT_TAU`, coarser than evaluate's own default, see there).
    - ``time_mode``: ``"paper"``, ``"full"`` or ``"none"``, the time-derivative model of the
      built-in `supply_env.policies.QPPolicy` (the reward and observation do not use
      derivatives).
    - ``terminate_below_cost``: optional team-cost threshold for termination.
    - ``max_robots``, ``max_demands``: padding sizes (default: the family's largest).
    - ``render_mode``: ``None``, ``"rgb_array"`` or ``"human"``.

    Unknown arguments raise ``TypeError`` naming them.

    ## Reset options

    ``options={"scenario": Scenario}`` runs one episode on that scenario (it must fit the
    padding). Other keys are ignored with a warning.

    ## Version History

    - v0: initial release.
    """

    metadata = {
        "name": "supply_coverage_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        *,
        scenario: str | Scenario | Callable[[np.random.Generator], Scenario] = "paper1",
        max_cycles: int | None = 500,
        reward: str | float = "individual",
        reward_transform: str = "none",
        num_neighbours: int = DEFAULT_NUM_NEIGHBOURS,
        tau: float | None = DEFAULT_TAU,
        time_mode: str = "paper",
        terminate_below_cost: float | None = None,
        max_robots: int | None = None,
        max_demands: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        super().__init__()
        source = _resolve_source(scenario)
        self.max_cycles = _positive_int("max_cycles", max_cycles, allow_none=True)
        self._local_ratio = self._parse_reward(reward)
        self.reward = reward
        if reward_transform not in _REWARD_TRANSFORMS:
            raise ValueError(f"reward_transform must be one of {_REWARD_TRANSFORMS}, got {reward_transform!r}")
        self.reward_transform = reward_transform
        self.num_neighbours = _positive_int("num_neighbours", num_neighbours, minimum=0)
        if tau is not None:
            if isinstance(tau, bool) or not isinstance(tau, (int, float, np.floating, np.integer)):
                raise TypeError(f"tau must be a positive number or None, got {tau!r}")
            if not np.isfinite(tau) or tau <= 0:
                raise ValueError(f"tau must be a finite number > 0 or None, got {tau!r}")
            tau = float(tau)
        self.tau = tau
        if time_mode not in TIME_MODES:
            raise ValueError(f"time_mode must be one of {TIME_MODES}, got {time_mode!r}")
        self.time_mode = time_mode
        if terminate_below_cost is not None:
            if not isinstance(terminate_below_cost, (int, float, np.floating, np.integer)) or isinstance(
                terminate_below_cost, bool
            ):
                raise TypeError(f"terminate_below_cost must be a number or None, got {terminate_below_cost!r}")
            if not np.isfinite(terminate_below_cost) or terminate_below_cost < 0:
                raise ValueError(f"terminate_below_cost must be a finite number >= 0, got {terminate_below_cost!r}")
            terminate_below_cost = float(terminate_below_cost)
        self.terminate_below_cost = terminate_below_cost
        max_robots = _positive_int("max_robots", max_robots, allow_none=True) or source.max_robots
        max_demands = _positive_int("max_demands", max_demands, allow_none=True) or source.max_demands
        if max_robots < source.max_robots:
            raise ValueError(
                f"max_robots must be >= {source.max_robots} (the scenario's largest team), got {max_robots}"
            )
        if max_demands < source.max_demands:
            raise ValueError(
                f"max_demands must be >= {source.max_demands} (the scenario's largest M), got {max_demands}"
            )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self._source = source

        self.possible_agents = [f"robot_{i}" for i in range(max_robots)]
        self.agents: list[str] = []
        self._agent_index = {agent: i for i, agent in enumerate(self.possible_agents)}
        self.observation_layout = ObservationLayout(source.num_resources, max_demands, self.num_neighbours)
        self.state_layout = StateLayout(source.num_resources, max_robots, max_demands)
        obs_low, obs_high = self.observation_layout.bounds()
        # One space object per agent (PettingZoo seeds each agent's space separately).
        self.observation_spaces = {a: spaces.Box(obs_low, obs_high, dtype=np.float32) for a in self.possible_agents}
        self.action_spaces = {a: spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float64) for a in self.possible_agents}
        state_low, state_high = self.state_layout.bounds()
        self.state_space = spaces.Box(state_low, state_high, dtype=np.float32)

        self._np_random: np.random.Generator | None = None
        self._np_random_seed: int | None = None
        self._scenario: Scenario | None = None
        self._positions: np.ndarray | None = None
        self._velocities: np.ndarray | None = None
        self._coverage: Coverage | None = None
        self._steps = 0
        self._renderer = None

    # --- construction helpers ------------------------------------------------------------
    @staticmethod
    def _parse_reward(reward: Any) -> float:
        """The weight of the individual cost in the reward (MPE's local_ratio)."""
        if isinstance(reward, str):
            if reward == "individual":
                return 1.0
            if reward == "team":
                return 0.0
            raise ValueError(f"reward must be 'individual', 'team' or a float in [0, 1], got {reward!r}")
        if isinstance(reward, bool) or not isinstance(reward, (int, float, np.floating, np.integer)):
            raise TypeError(f"reward must be 'individual', 'team' or a float in [0, 1], got {reward!r}")
        if not 0.0 <= float(reward) <= 1.0:
            raise ValueError(f"reward as a blend weight must lie in [0, 1], got {reward!r}")
        return float(reward)

    # --- PettingZoo API --------------------------------------------------------------------
    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[self._check_agent(agent)]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[self._check_agent(agent)]

    def _check_agent(self, agent: str) -> str:
        if agent not in self._agent_index:
            raise ValueError(
                f"unknown agent {agent!r}; possible agents are robot_0 ... robot_{len(self.possible_agents) - 1}"
            )
        return agent

    @property
    def np_random(self) -> np.random.Generator:
        """The environment's generator (seeded by `reset`; from OS entropy if never seeded)."""
        if self._np_random is None:
            self._np_random, self._np_random_seed = seeding.np_random()
        return self._np_random

    @np_random.setter
    def np_random(self, value: np.random.Generator) -> None:
        self._np_random = value
        self._np_random_seed = -1

    def reset(
        self, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start an episode. Returns ``(observations, infos)`` keyed by the live agents."""
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        options = dict(options) if options else {}
        scenario = options.pop("scenario", None)
        if options:
            logger.warn(f"reset() ignores unknown options {sorted(options)}; supported: 'scenario'")
        if scenario is None:
            scenario = self._source.draw(self.np_random)
            if not isinstance(scenario, Scenario):
                raise TypeError(f"scenario callable must return a Scenario, got {type(scenario).__name__}")
        elif not isinstance(scenario, Scenario):
            raise TypeError(f"options['scenario'] must be a Scenario, got {type(scenario).__name__}")
        self._check_fits(scenario)
        self._scenario = scenario
        self._positions = np.array(scenario.positions, dtype=np.float64)
        self._velocities = np.zeros_like(self._positions)
        self._steps = 0
        self._update_frame()
        self.agents = self.possible_agents[: scenario.num_robots]
        self._coverage = self._evaluate()
        if self.render_mode == "human":
            self.render()
        return self._observations(), self._infos()

    def step(self, actions: Mapping[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Move every live robot by its action; returns the five PettingZoo dicts."""
        if self._scenario is None:
            raise RuntimeError("step() called before reset()")
        if not self.agents:
            raise RuntimeError("step() called after the episode ended (no live agents); call reset()")
        fractions = self._action_array(actions)
        previous = self._positions
        # The same step as `supply_env.simulate` (so scripted policies reproduce it), and the
        # same feedback: the realised velocity, which differs from the command only where a
        # robot was stopped by the region's boundary.
        self._positions = step_positions(self._scenario, previous, self._scenario.v_max * fractions)
        self._velocities = (self._positions - previous) / self._scenario.dt
        self._steps += 1
        self._coverage = self._evaluate()

        costs = self._coverage.cost.sum(axis=0)
        team = float(self._coverage.total_cost)
        blended = self._local_ratio * costs + (1.0 - self._local_ratio) * team
        if self.reward_transform == "log1p":
            blended = np.log1p(blended)
        rewards = {a: float(-blended[i]) for i, a in enumerate(self.agents)}

        terminated = self.terminate_below_cost is not None and team <= self.terminate_below_cost
        truncated = self.max_cycles is not None and self._steps >= self.max_cycles
        observations, infos = self._observations(), self._infos()
        terminations = dict.fromkeys(self.agents, bool(terminated))
        truncations = dict.fromkeys(self.agents, bool(truncated))
        if terminated or truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """The global state (`StateLayout`), float32."""
        if self._scenario is None:
            raise RuntimeError("state() called before reset()")
        sc, cov, lay = self._scenario, self._coverage, self.state_layout
        n, m = sc.num_robots, sc.num_demands
        robots = np.zeros((lay.num_robot_slots, lay.robot_size))
        robots[:n, ROBOT_PRESENT] = 1.0
        robots[:n, ROBOT_POSITION] = self._normalise(self._positions)
        robots[:n, ROBOT_VELOCITY] = np.clip(
            self._velocities / sc.v_max, -1.0, 1.0
        )  # boundary projection can add ~1e-6
        robots[:n, ROBOT_SUPPLIES_START:] = sc.supplies
        demands = np.zeros((lay.num_demand_slots, lay.demand_size))
        demands[:m, STATE_DEMAND_PRESENT] = 1.0
        demands[:m, STATE_DEMAND_LOCATION] = self._normalise(sc.demand_locations)
        demands[:m, STATE_DEMAND_QUANTITIES_START:] = sc.demands
        cells = np.zeros((lay.num_demand_slots, lay.num_robot_slots, _CELL_SIZE))
        cells[:m, :n, CELL_MEMBER] = cov.member
        cells[:m, :n, CELL_RELATIVE_CENTROID] = (cov.centroid - self._positions[None]) / self._scale
        cells[:m, :n, CELL_LOG_MASS] = _log10(cov.mass, cov.member)
        cells[:m, :n, CELL_LOG_COST] = _log10(cov.cost, cov.member)
        return np.concatenate([robots.ravel(), demands.ravel(), cells.ravel()]).astype(np.float32)

    def render(self) -> np.ndarray | None:
        """Draw the current configuration (`supply_env.plotting`): an RGB array or a window."""
        if self.render_mode is None:
            logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        if self._scenario is None:
            raise RuntimeError("render() called before reset()")
        from supply_env import plotting  # matplotlib is imported only when rendering

        if self._renderer is None:
            self._renderer = plotting.ConfigurationRenderer(
                human=self.render_mode == "human", fps=self.metadata["render_fps"]
            )
        frame = self._renderer.draw(self._scenario, self._positions, self._coverage, title=self._render_title())
        return frame if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        """Release the rendering figure."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # --- read-only views of the true state (for scripted policies and plotting) -----------
    @property
    def scenario(self) -> Scenario:
        """The current episode's `Scenario` (initial positions as drawn)."""
        if self._scenario is None:
            raise RuntimeError("no scenario before reset()")
        return self._scenario

    @property
    def positions(self) -> np.ndarray:
        """(N, 2) current robot positions (a read-only view)."""
        return self._readonly(self._positions)

    @property
    def velocities(self) -> np.ndarray:
        """(N, 2) velocities applied in the last step (zeros after reset; read-only)."""
        return self._readonly(self._velocities)

    @property
    def coverage(self) -> Coverage:
        """The `Coverage` of the current positions (the one evaluate call of this step)."""
        if self._coverage is None:
            raise RuntimeError("no coverage before reset()")
        return self._coverage

    @property
    def num_steps(self) -> int:
        """Steps taken in the current episode."""
        return self._steps

    @staticmethod
    def _readonly(array: np.ndarray | None) -> np.ndarray:
        if array is None:
            raise RuntimeError("no state before reset()")
        view = array.view()
        view.setflags(write=False)
        return view

    # --- internals ---------------------------------------------------------------------------
    def _check_fits(self, scenario: Scenario) -> None:
        lay = self.observation_layout
        if scenario.num_robots > len(self.possible_agents):
            raise ValueError(
                f"scenario has {scenario.num_robots} robots but the env is padded for {len(self.possible_agents)}; pass max_robots"
            )
        if scenario.num_demands > lay.num_demand_slots:
            raise ValueError(
                f"scenario has {scenario.num_demands} demands but the env is padded for {lay.num_demand_slots}; pass max_demands"
            )
        if scenario.num_resources != lay.num_resources:
            raise ValueError(
                f"scenario has {scenario.num_resources} resource types but the env's spaces were built for {lay.num_resources}"
            )
        for name in ("supplies", "demands"):  # observed raw, as float32: beyond its range they read inf
            largest = float(np.max(getattr(scenario, name)))
            if largest > _FLOAT32_MAX:
                raise ValueError(
                    f"scenario {name} reach {largest!r}, beyond float32's range ({_FLOAT32_MAX:.3g}) of the observations"
                )

    def _update_frame(self) -> None:
        xmin, ymin, xmax, ymax = self._scenario.bounds
        self._centre = np.array([(xmin + xmax) / 2.0, (ymin + ymax) / 2.0])
        self._scale = max(xmax - xmin, ymax - ymin) / 2.0

    def _normalise(self, points: np.ndarray) -> np.ndarray:
        return (points - self._centre) / self._scale

    def _evaluate(self) -> Coverage:
        return evaluate(self._scenario, self._positions, tau=self.tau)

    def _action_array(self, actions: Mapping[str, Any]) -> np.ndarray:
        """(N, 2) float64 actions in agent order, validated and scaled onto the unit disk."""
        if not isinstance(actions, Mapping):
            raise TypeError(f"actions must be a dict agent -> action, got {type(actions).__name__}")
        unknown = [a for a in actions if a not in self._agent_index or self._agent_index[a] >= len(self.agents)]
        if unknown:
            raise ValueError(f"actions for agents not alive in this episode: {unknown}; live agents are {self.agents}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"every live agent must act; missing actions for {missing}")
        try:  # fast path: every action a finite real (2,) array
            out = np.array([actions[agent] for agent in self.agents])
        except (TypeError, ValueError):  # ragged or not numeric: the loop below names the agent
            out = None
        if out is not None and out.dtype.kind in "fiub" and out.shape == (len(self.agents), 2):
            out = out.astype(np.float64)
            if np.all(np.isfinite(out)):
                return self._onto_unit_disk(out)
        out = np.empty((len(self.agents), 2), dtype=np.float64)
        for i, agent in enumerate(self.agents):
            if np.iscomplexobj(actions[agent]):  # float64 conversion would drop the imaginary part
                raise TypeError(f"action of {agent} must be real, got {actions[agent]!r}")
            try:
                a = np.asarray(actions[agent], dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise TypeError(
                    f"action of {agent} must be a numeric array of shape (2,), got {actions[agent]!r}"
                ) from exc
            if a.shape != (2,):
                raise ValueError(f"action of {agent} must have shape (2,), got shape {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"action of {agent} must be finite, got {a.tolist()}")
            out[i] = a
        return self._onto_unit_disk(out)

    @staticmethod
    def _onto_unit_disk(out: np.ndarray) -> np.ndarray:
        norm = np.hypot(out[:, 0], out[:, 1])
        # Scale onto the unit disk only where needed, so in-disk actions pass through bit-exact.
        over = norm > 1.0
        out[over] /= norm[over, None]
        return out

    def _observations(self) -> dict[str, np.ndarray]:
        sc, cov, lay = self._scenario, self._coverage, self.observation_layout
        n, m = sc.num_robots, sc.num_demands
        p = self._normalise(self._positions)
        obs = np.zeros((n, lay.size))
        obs[:, OBS_POSITION] = p
        obs[:, OBS_VELOCITY] = np.clip(self._velocities / sc.v_max, -1.0, 1.0)  # boundary projection can add ~1e-6
        obs[:, lay.supplies] = sc.supplies

        dem = np.zeros((n, lay.num_demand_slots, lay.demand_slot_size))
        dem[:, :m, DEMAND_PRESENT] = 1.0
        dem[:, :m, DEMAND_MEMBER] = cov.member.T
        dem[:, :m, DEMAND_RELATIVE_LOCATION] = self._normalise(sc.demand_locations)[None] - p[:, None]
        # Non-members have centroid = own position, so their relative centroid is 0.
        dem[:, :m, DEMAND_RELATIVE_CENTROID] = (cov.centroid - self._positions[None]).transpose(1, 0, 2) / self._scale
        dem[:, :m, DEMAND_LOG_MASS] = _log10(cov.mass, cov.member).T
        dem[:, :m, DEMAND_LOG_COST] = _log10(cov.cost, cov.member).T
        dem[:, :m, DEMAND_NEIGHBOUR_COUNT] = cov.neighbours.sum(axis=2).T
        dem[:, :m, DEMAND_QUANTITIES_START:] = sc.demands[None]
        obs[:, lay.demands_start : lay.neighbours_start] = dem.reshape(n, -1)

        count = min(self.num_neighbours, n - 1)
        if count > 0:
            diff = p[None, :, :] - p[:, None, :]  # [i, l] = p_l - p_i
            dist = np.hypot(diff[..., 0], diff[..., 1])
            np.fill_diagonal(dist, np.inf)
            nearest = np.argsort(dist, axis=1, kind="stable")[:, :count]
            nb = np.zeros((n, self.num_neighbours, lay.neighbour_slot_size))
            rows = np.arange(n)[:, None]
            nb[:, :count, NEIGHBOUR_PRESENT] = 1.0
            nb[:, :count, NEIGHBOUR_RELATIVE_POSITION] = diff[rows, nearest]
            nb[:, :count, NEIGHBOUR_SUPPLIES_START:] = sc.supplies[nearest]
            obs[:, lay.neighbours_start :] = nb.reshape(n, -1)
        obs = obs.astype(np.float32)
        return {agent: obs[i] for i, agent in enumerate(self.possible_agents[:n])}

    def _infos(self) -> dict[str, dict[str, Any]]:
        costs = self._coverage.cost.sum(axis=0)
        team = float(self._coverage.total_cost)
        return {
            agent: {"cost": float(costs[i]), "team_cost": team}
            for i, agent in enumerate(self.possible_agents[: self._scenario.num_robots])
        }

    def _render_title(self) -> str:
        t = self._steps * self._scenario.dt
        return f"{self._source.label}   t = {t:.1f} s   J = {float(self._coverage.total_cost):.4g}"

    def __str__(self) -> str:
        return self.metadata["name"]


_PARAMETERS = tuple(name for name in inspect.signature(SupplyCoverageParallelEnv.__init__).parameters if name != "self")


def _check_kwargs(kwargs: Mapping[str, Any], allowed: tuple[str, ...], where: str) -> None:
    unknown = sorted(set(kwargs) - set(allowed))
    if unknown:
        raise TypeError(f"{where} got unknown argument(s) {unknown}; accepted: {list(allowed)}")


def parallel_env(**kwargs: Any) -> SupplyCoverageParallelEnv:
    """Create the PettingZoo ParallelEnv (see `SupplyCoverageParallelEnv` for the arguments)."""
    _check_kwargs(kwargs, _PARAMETERS, "parallel_env()")
    return SupplyCoverageParallelEnv(**kwargs)


def aec_env(**kwargs: Any):
    """The same environment as a PettingZoo AECEnv (``parallel_to_aec`` of `parallel_env`)."""
    _check_kwargs(kwargs, _PARAMETERS, "aec_env()")
    return parallel_to_aec(SupplyCoverageParallelEnv(**kwargs))
