"""The PettingZoo ``ParallelEnv``: robots with supplies covering demand locations (use: README)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Unpack, cast

import numpy as np
from gymnasium import logger, spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from supply_env.envs.config import (
    DEFAULT_NUM_NEIGHBOURS,
    ENV_KWARGS,
    ENV_TAU,
    RESET_OPTIONS,
    EnvKwargs,
    ParallelEnvKwargs,
    reset_scenario,
)
from supply_env.envs.layouts import LOG10_RANGE, ObservationLayout, StateLayout
from supply_env.envs.vector import SupplyCoverageVectorEnv
from supply_env.maths.coverage import Coverage, evaluate
from supply_env.problem.scenario import Scenario
from supply_env.problem.sources import SCENARIO_NAMES
from supply_env.utils.validation import check_kwargs, one_of

__all__ = [
    "SupplyCoverageParallelEnv",
    "parallel_env",
    "aec_env",
    "ObservationLayout",
    "StateLayout",
    "SCENARIO_NAMES",
    "ROSTERS",
    "RESET_OPTIONS",
    "ENV_TAU",
    "DEFAULT_NUM_NEIGHBOURS",
    "LOG10_RANGE",
    "PARALLEL_ENV_KWARGS",
]

#: Values of ``roster=``: ``"fixed"`` keeps every possible robot an agent (absent ones flagged),
#: ``"variable"`` makes only the robots drawn this episode agents.
ROSTERS = ("fixed", "variable")


class SupplyCoverageParallelEnv(ParallelEnv):
    """Heterogeneous robots carrying K resource types deploy to M demand locations.

    A dict view of one copy of `supply_env.envs.vector.SupplyCoverageVectorEnv` without autoreset
    (``engine``): the dynamics, rewards, observations and infos below are the engine's; this
    class names the agents, applies the roster, parses reset options and renders.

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
    `supply_env.control.motion.step_positions` (the step `supply_env.simulate` takes). An
    action of the wrong shape or with NaN/inf raises ``ValueError``; every present robot must
    act; actions of absent robots (fixed roster) are accepted and ignored. Actions of any real
    dtype are accepted and converted to float64 before use, so that scripted controllers
    passing float64 reproduce `supply_env.simulate` exactly.

    ## Observation Space

    ``Box(float32)`` of ``4 + K + M (9 + K) + L (3 + K) + S + P`` entries, identical for every
    robot, with K resource types, S = 5 with ``step_features`` (else 0), M = ``demand_slots`` (default: the family's largest number of
    demands), L = ``num_neighbours`` and P = 1 with the fixed roster (the presence flag), 0 with the variable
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
    | s + 0, 1            | Lloyd's step / v_max (``step_features`` only)       | -1  | 1   |
    | s + 2, 3            | coupling step / v_max (``step_features`` only)      | -1  | 1   |
    | s + 4               | steps since reset / max_cycles (0 without; ditto)   | 0   | 1   |
    | last (fixed roster) | 1: robot takes part in this episode, 0: absent      | 0   | 1   |

    with ``b_j = 4 + K + j (9 + K)`` for demand slots j = 0 .. M-1, ``n_l = 4 + K + M (9 + K)
    + l (3 + K)`` for neighbour slots l = 0 .. L-1, ``s = n_L`` (nearest first, ties by index; with
    ``comm_radius`` only those within it), demand slot j holding demand j (with more demands
    than slots: the robot's j-th nearest), and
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

    - ``scenario``: ``"paper1"`` (default), ``"paper2"``, ``"mixed"`` (`scenarios.mixed`: N 4-32,
      M 1-4, varied regions), ``"mixed-wide"`` (`scenarios.mixed_wide`: `mixed` with demands
      from short to ample supply, some asking for one type only), ``"mixed-papers"``
      (`scenarios.mixed_papers`: half `mixed`, half paper scenarios 1 and 2), ``"hardware1"``, ``"hardware2"``, a
      `Scenario` (used every episode) or a callable ``rng -> Scenario`` drawn at every reset
      with the env's ``np_random``. A callable is called once at construction with
      ``default_rng(0)`` to size the spaces; pass ``max_robots``/``max_demands`` if it can
      draw larger teams or more demands than that first draw.
    - ``max_cycles``: steps before truncation (default 500).
    - ``reward``: ``"individual"`` (default), ``"team"`` or a float in [0, 1] (see Rewards).
    - ``reward_transform``: ``"none"`` (default) or ``"log1p"``.
    - ``num_neighbours``: nearest robots in each observation (default 6).
    - ``tau``: quadrature accuracy passed to `supply_env.maths.coverage.evaluate` (smaller is more
      accurate; default `ENV_TAU`, coarser than evaluate's own default, see there).
    - ``time_mode``: ``"paper"``, ``"full"`` or ``"none"``, the time-derivative model of the
      built-in `supply_env.policies.scripted.QPPolicy` (the reward and observation do not use
      derivatives).
    - ``terminate_below_cost``: optional team-cost threshold for termination.
    - ``max_robots``, ``max_demands``: padding sizes (default: the family's largest).
    - ``comm_radius``: None (default) or a distance in metres: the neighbour slots hold only
      the robots within it (nearest first, up to ``num_neighbours``), the rest padding.
    - ``demand_slots``: demand slots of the observation (default ``max_demands``). With fewer
      slots than demands, each robot's slots hold its nearest demands, nearest first; with
      ``demand_slots`` and ``num_neighbours`` fixed, one observation size serves any N and M
      of the same K (positions are normalised by the region alone).
    - ``hidden_capacity``: False (default) or True, the paper's Hidden Capacity information
      model for the observations: supplies and demands are seen as ``1[s > 0]``,
      ``1[d > 0]`` and the cells (centroid, mass, cost) are computed from those
      (`Scenario.hidden`); rewards, ``info`` and ``state()`` keep the true capacities.
    - ``step_features``: False (default) or True: append two velocities and the clock to the
      observation (`supply_env.envs.layouts.step_block`): Lloyd's step to the centroid of the
      robot's own cells, the rest of the descent direction -dJ/dp_i through its own and its
      Voronoi neighbours' cells (docs/maths.md §5.4; Lloyd leaves it out), and the fraction of
      the episode elapsed. The env then evaluates the pairwise derivatives at every step
      (about twice the engine's time without them).
    - ``roster``: ``"fixed"`` (default) or ``"variable"`` (see Starting State).
    - ``delivery``: None (default, the paper's fixed quantities) or a
      `supply_env.control.delivery.Delivery` (True: its defaults; a dict: its fields). Robots near a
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
        self, *, roster: str = "fixed", render_mode: str | None = None, **env_kwargs: Unpack[EnvKwargs]
    ) -> None:
        super().__init__()
        self.roster = one_of("roster", roster, ROSTERS)
        # One copy, reset by this view: the engine validates every other argument.
        self._engine = SupplyCoverageVectorEnv(num_envs=1, autoreset=False, **env_kwargs)
        settings = self._engine.settings
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            error = ValueError if isinstance(render_mode, str) else TypeError
            raise error(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        if render_mode == "human":
            from supply_env.viz.plotting import require_interactive_backend  # matplotlib only when rendering

            require_interactive_backend()
        self.render_mode = render_mode
        self.max_cycles = settings.max_cycles
        self.reward = settings.reward
        self.reward_transform = settings.reward_transform
        self.num_neighbours = settings.num_neighbours
        self.tau = settings.tau
        self.time_mode = settings.time_mode
        self.terminate_below_cost = settings.terminate_below_cost
        self.delivery = settings.delivery

        self.possible_agents = list(self._engine.possible_agents)
        self.agents: list[str] = []
        self._agent_index = {agent: i for i, agent in enumerate(self.possible_agents)}
        fixed = self.roster == "fixed"
        self.observation_layout = (
            settings.observation_layout
            if fixed
            else ObservationLayout(
                settings.source.num_resources,
                settings.demand_slots,
                self.num_neighbours,
                presence=False,
                step_features=settings.step_features,
            )
        )
        self.state_layout = settings.state_layout
        obs_low, obs_high = self.observation_layout.bounds()
        # One space object per agent (PettingZoo seeds each agent's space separately).
        self.observation_spaces = {a: spaces.Box(obs_low, obs_high, dtype=np.float32) for a in self.possible_agents}
        self.action_spaces = {a: spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32) for a in self.possible_agents}
        self.state_space = self._engine.state_space

        self._started = False
        self._present: list[str] = []
        self._coverage: Coverage | None = None  # `evaluate` of the current positions, when asked
        self._renderer = None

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
        rngs = self._engine.np_randoms
        if rngs[0] is None:
            rngs[0], _ = seeding.np_random()
        return rngs[0]

    @np_random.setter
    def np_random(self, value: np.random.Generator) -> None:
        self._engine.np_randoms[0] = value

    def reset(
        self, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start an episode. Returns ``(observations, infos)`` keyed by the live agents."""
        scenario = reset_scenario(options)
        obs, info = self._engine.reset_at(0, seed=seed, scenario=scenario)
        self._started = True
        self._coverage = None
        self._present = self.possible_agents[: self._engine.scenarios[0].num_robots]
        self.agents = list(self.possible_agents) if self.roster == "fixed" else list(self._present)
        if self.render_mode == "human":
            self.render()
        return self._observations(obs), self._infos(info)

    def step(self, actions: Mapping[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Move every present robot by its action; returns the five PettingZoo dicts."""
        if not self._started:
            raise RuntimeError("step() called before reset()")
        if not self.agents:
            raise RuntimeError("step() called after the episode ended (no live agents); call reset()")
        padded = np.zeros((1, self._engine.num_agents, 2))
        padded[0, : len(self._present)] = self._action_array(actions)
        obs, rewards, terminations, truncations, info = self._engine.step(padded)
        self._coverage = None
        row = rewards[0]
        out_rewards = dict.fromkeys(self.agents, 0.0)  # absent robots: 0
        out_rewards.update({a: float(row[i]) for i, a in enumerate(self._present)})
        terminated, truncated = bool(terminations[0, 0]), bool(truncations[0, 0])
        observations, infos = self._observations(obs), self._infos(info)
        out_terminations = dict.fromkeys(self.agents, terminated)
        out_truncations = dict.fromkeys(self.agents, truncated)
        if terminated or truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return observations, out_rewards, out_terminations, out_truncations, infos

    def state(self) -> np.ndarray:
        """The global state (`StateLayout`), float32."""
        if not self._started:
            raise RuntimeError("state() called before reset()")
        return self._engine.state()[0]

    def render(self) -> np.ndarray | None:
        """Draw the current configuration (`supply_env.viz.plotting`): an RGB array or a window."""
        if self.render_mode is None:
            logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        if not self._started:
            raise RuntimeError("render() called before reset()")
        from supply_env.viz import plotting  # matplotlib is imported only when rendering

        if self._renderer is None:
            self._renderer = plotting.ConfigurationRenderer(
                human=self.render_mode == "human", fps=self.metadata["render_fps"]
            )
        frame = self._renderer.draw(self.scenario, self.positions, self.coverage, title=self._render_title())
        return frame if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        """Release the rendering figure."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # --- read-only views of the true state (for scripted policies and plotting) -----------
    @property
    def engine(self) -> SupplyCoverageVectorEnv:
        """The one-copy `supply_env.envs.vector.SupplyCoverageVectorEnv` this env is a view of."""
        return self._engine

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
        if not self._started:
            raise RuntimeError("no scenario before reset()")
        return self._engine.scenarios[0]

    @property
    def positions(self) -> np.ndarray:
        """(N, 2) current robot positions (a read-only view)."""
        if not self._started:
            raise RuntimeError("no state before reset()")
        return self._engine.positions[0, : len(self._present)]

    @property
    def velocities(self) -> np.ndarray:
        """(N, 2) velocities applied in the last step (zeros after reset; read-only)."""
        if not self._started:
            raise RuntimeError("no state before reset()")
        return self._engine.velocities[0, : len(self._present)]

    @property
    def coverage(self) -> Coverage:
        """The `Coverage` of the current positions, with the cell polygons for plotting.

        Computed by `supply_env.maths.coverage.evaluate` when first read after a reset or step: the
        engine's copy of it (`engine.coverage`) carries no polygons; the two agree bit for bit.
        """
        if not self._started:
            raise RuntimeError("no coverage before reset()")
        if self._coverage is None:
            self._coverage = evaluate(self.scenario, self.positions, tau=self.tau)
        return self._coverage

    # --- internals ---------------------------------------------------------------------------
    def _action_array(self, actions: Mapping[str, Any]) -> np.ndarray:
        """(N, 2) float64 actions of the N present robots, validated (the engine scales them
        onto the unit disk). Actions of absent robots (fixed roster) are accepted and not read."""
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
                return out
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
        return out

    def _observations(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """Copy 0's rows by agent; the variable roster drops the absent rows and the presence
        flag (the last entry), which leaves its own layout."""
        rows = obs[0]
        if self.roster == "fixed":
            return {agent: rows[i] for i, agent in enumerate(self.possible_agents)}
        rows = np.ascontiguousarray(rows[: len(self._present), : self.observation_layout.size])
        return {agent: rows[i] for i, agent in enumerate(self._present)}

    def _infos(self, info: dict[str, Any]) -> dict[str, dict[str, Any]]:
        costs, team = info["cost"][0], float(info["team_cost"][0])
        infos = {
            agent: {"present": True, "cost": float(costs[i]), "team_cost": team}
            for i, agent in enumerate(self._present)
        }
        if self.roster == "fixed":
            for agent in self.possible_agents[len(self._present) :]:
                infos[agent] = {"present": False, "cost": 0.0, "team_cost": team}
        if self.delivery is not None:
            given = info["delivered"][0]
            delivered, remaining = float(info["team_delivered"][0]), float(info["demand_remaining"][0])
            for agent, entry in infos.items():
                entry.update(
                    delivered=float(given[self._agent_index[agent]]),
                    team_delivered=delivered,
                    demand_remaining=remaining,
                )
        return infos

    def _render_title(self) -> str:
        t = int(self._engine.num_steps[0]) * self.scenario.dt
        label = self._engine.settings.source.label
        return f"{label}   t = {t:.1f} s   J = {float(self._engine.coverage.total_cost[0]):.4g}"


#: The keywords of `ParallelEnvKwargs` (the order error messages list them in).
PARALLEL_ENV_KWARGS = (*ENV_KWARGS, "roster", "render_mode")


def parallel_env(**kwargs: Unpack[ParallelEnvKwargs]) -> SupplyCoverageParallelEnv:
    """Create the PettingZoo ParallelEnv; the arguments are `SupplyCoverageParallelEnv`'s (see
    there), typed by `ParallelEnvKwargs` so that editors and type checkers show them. Any other
    keyword raises ``TypeError`` listing the accepted ones."""
    check_kwargs(kwargs, PARALLEL_ENV_KWARGS, "parallel_env()")
    return SupplyCoverageParallelEnv(**kwargs)


def aec_env(**kwargs: Unpack[ParallelEnvKwargs]):
    """The same environment as a PettingZoo AECEnv (``parallel_to_aec`` of `parallel_env`)."""
    check_kwargs(kwargs, PARALLEL_ENV_KWARGS, "aec_env()")
    return parallel_to_aec(SupplyCoverageParallelEnv(**kwargs))
