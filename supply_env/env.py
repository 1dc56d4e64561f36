"""The PettingZoo ``ParallelEnv``: robots with supplies covering demand locations.

One robot per agent, all acting at once. The maths (Voronoi partitions, the density of
eqs. (6)-(8), cell masses, centroids and the cost of eq. (9)) lives in `supply_env.coverage`;
this module is a thin stateful wrapper around one `evaluate` call per step.

==========  ===============================================================================
Agents      ``robot_0`` ... ``robot_{N-1}`` with N the family's largest team; all of them
            at every reset (robots not drawn this episode are absent, see Starting State)
Actions     ``Box(-1, 1, (2,), float32)`` per robot: velocity as a fraction of ``v_max``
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

import difflib
import inspect
from collections.abc import Callable, Mapping
from typing import Any, cast

import numpy as np
from gymnasium import logger, spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from supply_env.coverage import TIME_MODES, Coverage, evaluate
from supply_env.delivery import Delivery, all_met, as_delivery, deliver, with_quantities
from supply_env.layouts import (
    FLOAT32_MAX,
    LOG10_RANGE,
    Frame,
    ObservationLayout,
    StateLayout,
    build_observations,
    build_state,
)
from supply_env.motion import step_positions
from supply_env.rewards import REWARD_TRANSFORMS, blended_cost
from supply_env.scenario import Scenario
from supply_env.sources import SCENARIO_NAMES, resolve_source
from supply_env.validation import (
    check_kwargs,
    is_number,
    one_of,
    optional_nonnegative_number,
    optional_positive_number,
    positive_int,
)

__all__ = [
    "SupplyCoverageParallelEnv",
    "parallel_env",
    "aec_env",
    "ObservationLayout",
    "StateLayout",
    "SCENARIO_NAMES",
    "ROSTERS",
    "RESET_OPTIONS",
    "DEFAULT_TAU",
    "DEFAULT_NUM_NEIGHBOURS",
    "LOG10_RANGE",
]

#: Quadrature accuracy the environment uses by default (``evaluate``'s ``tau``; larger is
#: coarser and faster). Coarser than `supply_env.quadrature.DEFAULT_TAU` (12): half the area
#: points per cell of the old default (16, order-10 collapsed rule) on the paper's states, with
#: the QP controller's velocities within 3.5e-6 v_max of a tight evaluation along the paper's
#: trajectories (issue 14 asks 1e-5; ``tests/test_quadrature.py``; old default 2.7e-5), the
#: self derivatives within 3.2e-5 relative (old: 1.1e-4) and every robot's cost within 1e-4
#: relative (``tests/test_env.py::test_default_tau_reward_accuracy``); docs/accuracy.md.
DEFAULT_TAU = 24.0

#: Nearest robots in each observation by default: the mean number of Voronoi neighbours of a
#: planar point set is 6, so this covers a typical cell's neighbourhood.
DEFAULT_NUM_NEIGHBOURS = 6

_REWARD_TRANSFORMS = REWARD_TRANSFORMS

#: Values of ``roster=``: ``"fixed"`` keeps every possible robot an agent (absent ones flagged),
#: ``"variable"`` makes only the robots drawn this episode agents.
ROSTERS = ("fixed", "variable")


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

    ``Box(-1, 1, (2,), float32)`` per robot (float32 like the observations, as RL libraries
    expect): the commanded velocity as a fraction of ``v_max``. Actions outside the unit disk are scaled onto it (so ``|u| <= v_max``); the
    robot moves ``p <- p + dt * v_max * a``, kept inside the region by
    `supply_env.motion.step_positions` (the step `supply_env.simulate` takes). An
    action of the wrong shape or with NaN/inf raises ``ValueError``; every present robot must
    act; actions of absent robots (fixed roster) are accepted and ignored. Actions of any real
    dtype are accepted and converted to float64 before use, so that scripted controllers
    passing float64 reproduce `supply_env.simulate` exactly.

    ## Observation Space

    ``Box(float32)`` of ``4 + K + M (9 + K) + L (3 + K) + P`` entries, identical for every
    robot, with K resource types, M = the family's largest number of demands, L =
    ``num_neighbours`` and P = 1 with the fixed roster (the presence flag), 0 with the variable
    one (paper scenario 1: K = 2, M = 2, L = 6 gives 59, or 58). Positions are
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
    | last (fixed roster) | 1: robot takes part in this episode, 0: absent      | 0   | 1   |

    with ``b_j = 4 + K + j (9 + K)`` for demand slots j = 0 .. M-1, ``n_l = 4 + K + M (9 + K)
    + l (3 + K)`` for neighbour slots l = 0 .. L-1 (nearest first, ties by index), and
    ``R = LOG10_RANGE`` (a member's zero mass reads about -323). "inf" is float32's largest
    value. Every entry is something robot i can know from its own cells and its neighbours
    (cells of one partition are computed from the positions of the partition's robots). An
    absent robot's observation is all zeros, its presence flag included; a present robot's
    flag is 1, and its other entries are the same as with the variable roster.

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
    Absent robots (fixed roster) get reward 0.

    ## Info

    | key           | value                                                            |
    |---------------|------------------------------------------------------------------|
    | ``present``   | True for a robot of this episode's team, False for an absent one |
    | ``cost``      | raw ``J_i`` after the move (0.0 for an absent robot)             |
    | ``team_cost`` | raw team cost ``J`` after the move                               |

    ## Starting State

    The scenario's initial positions, zero velocities. ``"paper1"`` and ``"paper2"`` draw a
    fresh scenario from Table I at every reset, using the reset seed's generator (paper 1: N
    uniform in 5..15). The episode's N robots are the first N of ``possible_agents``. With
    ``roster="fixed"`` (default) ``agents == possible_agents`` at every reset and the other
    robots are *absent*: flagged in their observation, reward 0, actions ignored, ending with
    everyone, as standard multi-agent libraries expect a fixed team. With
    ``roster="variable"`` ``agents`` is just the N robots of the episode.

    ## Episode End

    - Truncation: after ``max_cycles`` steps (``None``: never).
    - Termination: never, unless ``terminate_below_cost`` is set: then when ``J`` falls to or
      below it (all robots terminate together).

    After either, ``agents`` is empty and `reset` must be called. Every agent, absent ones
    included, terminates or truncates at the same step.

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
    - ``roster``: ``"fixed"`` (default) or ``"variable"`` (see Starting State).
    - ``delivery``: None (default, the paper's fixed quantities) or a
      `supply_env.delivery.Delivery` (True: its defaults; a dict: its fields). Robots near a
      demand then hand over supply after every move; observations, state, reward and the
      built-in policies see the remaining supplies and demands (`scenario` is the current
      one); the reward adds ``reward_weight`` times the units delivered; the episode
      terminates when every demand is met (``terminate_when_met``); ``info`` adds
      ``delivered`` (units this robot handed over this step), ``team_delivered`` and
      ``demand_remaining`` (the total still asked for). See docs/delivery.md.
    - ``render_mode``: ``None``, ``"rgb_array"`` or ``"human"`` (a live matplotlib window; it
      needs an interactive matplotlib backend, i.e. a display, and raises ``ValueError`` at
      construction otherwise, e.g. under ``MPLBACKEND=Agg``).

    Unknown arguments raise ``TypeError`` naming them.

    ## Reset options

    ``options={"scenario": Scenario}`` runs one episode on that scenario (it must fit the
    padding). Other keys are left to the other layers that share the options dict (wrappers
    and training libraries pass one dict down the stack) and ignored here, except near-misses
    of ``"scenario"`` (``"scenarios"``, ``"Scenario"``...), which raise ``ValueError`` as the
    typos they almost certainly are.

    ## Version History

    - v0: initial release; ``roster="fixed"`` became the default (the variable roster, with
      the observation layout of the first release, is ``roster="variable"``).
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
        roster: str = "fixed",
        delivery: Delivery | Mapping | bool | None = None,
        render_mode: str | None = None,
    ) -> None:
        super().__init__()
        source = resolve_source(scenario)
        self.max_cycles = positive_int("max_cycles", max_cycles, allow_none=True)
        self._local_ratio = self._parse_reward(reward)
        self.reward = reward
        self.reward_transform = one_of("reward_transform", reward_transform, _REWARD_TRANSFORMS)
        self.num_neighbours = positive_int("num_neighbours", num_neighbours, minimum=0)
        self.tau = optional_positive_number("tau", tau)
        self.time_mode = one_of("time_mode", time_mode, TIME_MODES)
        self.terminate_below_cost = optional_nonnegative_number("terminate_below_cost", terminate_below_cost)
        self.roster = one_of("roster", roster, ROSTERS)
        self.delivery = as_delivery(delivery)
        max_robots = positive_int("max_robots", max_robots, allow_none=True) or source.max_robots
        max_demands = positive_int("max_demands", max_demands, allow_none=True) or source.max_demands
        if max_robots < source.max_robots:
            raise ValueError(
                f"max_robots must be >= {source.max_robots} (the scenario's largest team), got {max_robots}"
            )
        if max_demands < source.max_demands:
            raise ValueError(
                f"max_demands must be >= {source.max_demands} (the scenario's largest M), got {max_demands}"
            )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            error = ValueError if isinstance(render_mode, str) else TypeError
            raise error(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        if render_mode == "human":
            from supply_env.plotting import require_interactive_backend  # matplotlib only when rendering

            require_interactive_backend()
        self.render_mode = render_mode
        self._source = source

        self.possible_agents = [f"robot_{i}" for i in range(max_robots)]
        self.agents: list[str] = []
        self._agent_index = {agent: i for i, agent in enumerate(self.possible_agents)}
        self.observation_layout = ObservationLayout(
            source.num_resources, max_demands, self.num_neighbours, presence=self.roster == "fixed"
        )
        self.state_layout = StateLayout(source.num_resources, max_robots, max_demands)
        obs_low, obs_high = self.observation_layout.bounds()
        # One space object per agent (PettingZoo seeds each agent's space separately).
        self.observation_spaces = {a: spaces.Box(obs_low, obs_high, dtype=np.float32) for a in self.possible_agents}
        self.action_spaces = {a: spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32) for a in self.possible_agents}
        state_low, state_high = self.state_layout.bounds()
        self.state_space = spaces.Box(state_low, state_high, dtype=np.float32)

        self._np_random: np.random.Generator | None = None
        self._np_random_seed: int | None = None
        self._scenario: Scenario | None = None
        self._positions: np.ndarray | None = None
        self._velocities: np.ndarray | None = None
        self._coverage: Coverage | None = None
        self._frame: Frame | None = None
        self._present: list[str] = []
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
        if not is_number(reward):
            raise TypeError(f"reward must be 'individual', 'team' or a float in [0, 1], got {reward!r}")
        if not 0.0 <= float(reward) <= 1.0:
            raise ValueError(f"reward as a blend weight must lie in [0, 1], got {reward!r}")
        return float(reward)

    # --- PettingZoo API --------------------------------------------------------------------
    def observation_space(self, agent: str) -> spaces.Box:
        return cast(spaces.Box, self.observation_spaces[self._check_agent(agent)])

    def action_space(self, agent: str) -> spaces.Box:
        return cast(spaces.Box, self.action_spaces[self._check_agent(agent)])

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
        _check_reset_options(options)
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
        self._frame = Frame.of(scenario)
        self._present = self.possible_agents[: scenario.num_robots]
        self.agents = list(self.possible_agents) if self.roster == "fixed" else list(self._present)
        self._coverage = self._evaluate()
        if self.render_mode == "human":
            self.render()
        return self._observations(), self._delivery_infos(self._infos(), np.zeros(scenario.num_robots))

    def step(self, actions: Mapping[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Move every present robot by its action; returns the five PettingZoo dicts."""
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
        given = self._deliver()
        self._steps += 1
        self._coverage = self._evaluate()

        cov = self._coverage
        assert cov.log_cost is not None  # every Coverage from evaluate has it
        team = float(cov.total_cost)
        # -(w J_i + (1 - w) J), or log1p of it taken from the log costs where J overflows
        blended = blended_cost(
            cov.cost, team, cov.log_cost, cov.log_total_cost, cov.member, self._local_ratio, self.reward_transform
        )
        if self.delivery is not None and self.delivery.reward_weight > 0:  # the documented delivery term
            blended = blended - self.delivery.reward_weight * (
                self._local_ratio * given + (1.0 - self._local_ratio) * given.sum()
            )
        rewards = dict.fromkeys(self.agents, 0.0)  # absent robots: 0
        rewards.update({a: float(-blended[i]) for i, a in enumerate(self._present)})

        terminated = self.terminate_below_cost is not None and team <= self.terminate_below_cost
        if self.delivery is not None and self.delivery.terminate_when_met:
            terminated = terminated or all_met(self._scenario)
        truncated = self.max_cycles is not None and self._steps >= self.max_cycles
        observations, infos = self._observations(), self._delivery_infos(self._infos(), given)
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
        return build_state(self.state_layout, self._scenario, *self._live())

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
        positions, _, coverage, _ = self._live()
        frame = self._renderer.draw(self._scenario, positions, coverage, title=self._render_title())
        return frame if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        """Release the rendering figure."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # --- read-only views of the true state (for scripted policies and plotting) -----------
    @property
    def present_agents(self) -> list[str]:
        """The robots of this episode's team (``possible_agents[:N]``), live or not.

        With ``roster="variable"`` these are the agents of the episode; with ``"fixed"`` the
        other agents are absent. Before the first reset, an empty list."""
        return list(self._present)

    @property
    def scenario(self) -> Scenario:
        """The current episode's `Scenario` (initial positions as drawn; with ``delivery``, the
        supplies and demands that remain)."""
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
            if largest > FLOAT32_MAX:
                raise ValueError(
                    f"scenario {name} reach {largest!r}, beyond float32's range ({FLOAT32_MAX:.3g}) of the observations"
                )

    def _deliver(self) -> np.ndarray:
        """With ``delivery``: hand over supply at the new positions and keep what remains as the
        episode's scenario. Returns the (N,) units each robot handed over (zeros without)."""
        assert self._scenario is not None and self._positions is not None  # set by reset()
        if self.delivery is None:
            return np.zeros(self._scenario.num_robots)
        handover = deliver(self._scenario, self._positions, self.delivery)
        self._scenario = with_quantities(self._scenario, handover)
        return handover.given.sum(axis=1)

    def _delivery_infos(self, infos: dict[str, dict[str, Any]], given: np.ndarray) -> dict[str, dict[str, Any]]:
        """``infos`` with the delivery keys (only with ``delivery``; absent robots deliver 0)."""
        if self.delivery is not None:
            assert self._scenario is not None  # set by reset()
            remaining, team = float(self._scenario.demands.sum()), float(given.sum())
            for agent, info in infos.items():
                i = self._agent_index[agent]
                info.update(
                    delivered=float(given[i]) if i < len(given) else 0.0,
                    team_delivered=team,
                    demand_remaining=remaining,
                )
        return infos

    def _live(self) -> tuple[np.ndarray, np.ndarray, Coverage, Frame]:
        """Positions, velocities, coverage and frame of the episode (set together by reset)."""
        if self._positions is None or self._velocities is None or self._coverage is None or self._frame is None:
            raise RuntimeError("no episode before reset()")
        return self._positions, self._velocities, self._coverage, self._frame

    def _evaluate(self) -> Coverage:
        assert self._scenario is not None and self._positions is not None  # set before evaluating
        return evaluate(self._scenario, self._positions, tau=self.tau)

    def _action_array(self, actions: Mapping[str, Any]) -> np.ndarray:
        """(N, 2) float64 actions of the N present robots, validated and scaled onto the unit disk.

        Actions of absent robots (fixed roster) are accepted and not read."""
        if not isinstance(actions, Mapping):
            raise TypeError(f"actions must be a dict agent -> action, got {type(actions).__name__}")
        live = set(self.agents)
        unknown = [a for a in actions if a not in live]
        if unknown:
            raise ValueError(f"actions for agents not alive in this episode: {unknown}; live agents are {self.agents}")
        missing = [a for a in self._present if a not in actions]
        if missing:
            raise ValueError(f"every present robot must act; missing actions for {missing}")
        try:  # fast path: every action a finite real (2,) array
            out = np.array([actions[agent] for agent in self._present])
        except (TypeError, ValueError):  # ragged or not numeric: the loop below names the agent
            out = None
        if out is not None and out.dtype.kind in "fiub" and out.shape == (len(self._present), 2):
            out = out.astype(np.float64)
            if np.all(np.isfinite(out)):
                return self._onto_unit_disk(out)
        out = np.empty((len(self._present), 2), dtype=np.float64)
        for i, agent in enumerate(self._present):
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
        agents = self.possible_agents if self.roster == "fixed" else self._present
        assert self._scenario is not None  # set by reset
        rows = build_observations(self.observation_layout, self._scenario, *self._live(), num_rows=len(agents))
        return {agent: rows[i] for i, agent in enumerate(agents)}

    def _infos(self) -> dict[str, dict[str, Any]]:
        coverage = self._live()[2]
        costs = coverage.cost.sum(axis=0)
        team = float(coverage.total_cost)
        infos = {
            agent: {"present": True, "cost": float(costs[i]), "team_cost": team}
            for i, agent in enumerate(self._present)
        }
        if self.roster == "fixed":
            for agent in self.possible_agents[len(self._present) :]:
                infos[agent] = {"present": False, "cost": 0.0, "team_cost": team}
        return infos

    def _render_title(self) -> str:
        assert self._scenario is not None  # set by reset
        t = self._steps * self._scenario.dt
        return f"{self._source.label}   t = {t:.1f} s   J = {float(self._live()[2].total_cost):.4g}"

    def __str__(self) -> str:
        return self.metadata["name"]


#: Keys of ``reset(options=...)`` this environment reads.
RESET_OPTIONS = ("scenario",)


def _check_reset_options(others: Mapping[str, Any]) -> None:
    """Reject near-misses of a supported reset option (typos); other keys belong to other layers."""
    for key in others:
        if isinstance(key, str):
            close = difflib.get_close_matches(key.lower(), RESET_OPTIONS, n=1, cutoff=0.75)
            if close:
                raise ValueError(
                    f"reset() got options key {key!r}; did you mean {close[0]!r}? supported: {RESET_OPTIONS}"
                )


_PARAMETERS = tuple(name for name in inspect.signature(SupplyCoverageParallelEnv.__init__).parameters if name != "self")


def parallel_env(**kwargs: Any) -> SupplyCoverageParallelEnv:
    """Create the PettingZoo ParallelEnv (see `SupplyCoverageParallelEnv` for the arguments)."""
    check_kwargs(kwargs, _PARAMETERS, "parallel_env()")
    return SupplyCoverageParallelEnv(**kwargs)


def aec_env(**kwargs: Any):
    """The same environment as a PettingZoo AECEnv (``parallel_to_aec`` of `parallel_env`)."""
    check_kwargs(kwargs, _PARAMETERS, "aec_env()")
    return parallel_to_aec(SupplyCoverageParallelEnv(**kwargs))
