"""A centralised single-agent Gymnasium view of the coverage environment.

One agent controls the whole team: it sees every robot's observation, commands every robot's
velocity and receives the team reward ``-J`` (eq. 9). Useful for single-agent RL libraries,
``gymnasium.make`` (README "Using the environment") and Gymnasium's wrappers (``RecordVideo``,
``NormalizeObservation``...).
"""

from __future__ import annotations

from typing import Any, Unpack

import gymnasium
import numpy as np
from gymnasium import spaces

from supply_env.envs.config import ParallelEnvKwargs
from supply_env.envs.parallel import PARALLEL_ENV_KWARGS, SupplyCoverageParallelEnv
from supply_env.maths.coverage import Coverage
from supply_env.problem.scenario import Scenario
from supply_env.utils.validation import check_kwargs, one_of

__all__ = ["SupplyCoverageEnv", "OBSERVATION_MODES", "gym_env"]

#: Values of ``observation=``.
OBSERVATION_MODES = ("joint", "state")


#: The parallel env's keywords this view passes on (its reward is always the team's).
_PARAMETERS = tuple(name for name in PARALLEL_ENV_KWARGS if name != "reward")


class SupplyCoverageEnv(gymnasium.Env):
    """Centralised control of the whole team; the same dynamics as `SupplyCoverageParallelEnv`.

    ## Description

    See `supply_env.envs.parallel.SupplyCoverageParallelEnv` for the problem. This view stacks the
    robots: robot slot ``i`` is ``possible_agents[i]`` of the parallel environment (``N_max``
    slots; a team of ``N < N_max`` robots leaves the last slots empty).

    ## Action Space

    ``Box(-1, 1, (2 N_max,), float32)``: entries ``2i, 2i+1`` are robot i's velocity as a
    fraction of ``v_max`` (scaled onto the unit disk if longer). Empty slots' entries are
    ignored. Any real dtype is accepted and used as float64. Wrong shape or NaN/inf raises
    ``ValueError``.

    ## Observation Space

    - ``observation="joint"`` (default): ``Box(float32)`` of ``N_max D`` entries, slot i the
      parallel env's D-entry observation of robot i. With ``roster="fixed"`` (default) D
      ends with the presence flag (1 for a robot of this episode, 0 and all zeros for an empty
      slot); with ``roster="variable"`` each slot is ``[present_i, observation_i]`` instead
      (D + 1 entries, the layout of the first release). `unpack_observation` returns
      ``present`` and the per-robot observations either way.
    - ``observation="state"``: the parallel env's global state (`supply_env.envs.parallel.StateLayout`).

    ## Rewards

    ``-J``, the team cost of eq. (9) after the move (unscaled); ``reward_transform="log1p"``
    gives ``-log(1 + J)``. ``info`` carries ``"team_cost"`` (``J``), ``"costs"``
    (``(N_max,)`` per-robot ``J_i``, 0 for empty slots) and ``"num_robots"``.

    ## Episode End

    Truncation after ``max_cycles`` steps (default None: never; the registered ids pass their
    episode length, the same as their ``max_episode_steps``, so the env and ``gymnasium.make``'s
    ``TimeLimit`` end together). Termination: never, unless ``terminate_below_cost`` is set
    (see the parallel env). Stepping after either raises ``RuntimeError`` until `reset` is
    called. (A shorter ``gymnasium.make(id, max_episode_steps=k)`` is a ``TimeLimit`` outside
    the env, which cannot see it: pass ``max_cycles=k`` as well for the env to end there too.)

    ## Arguments

    ``scenario``, ``reward_transform``, ``num_neighbours``, ``tau``, ``time_mode``,
    ``terminate_below_cost``, ``max_robots``, ``max_demands``, ``roster``, ``delivery``,
    ``comm_radius``, ``demand_slots``, ``hidden_capacity`` and ``render_mode`` as for `SupplyCoverageParallelEnv` (with ``delivery``, ``info`` also has
    ``team_delivered`` and ``demand_remaining``, and the episode terminates once every demand
    is met); ``max_cycles`` (default None) and ``observation`` (``"joint"`` or ``"state"``).
    Unknown arguments raise ``TypeError`` listing the accepted ones (through `gym_env`, the
    registered entry point).

    ## Version History

    - v0: initial release; the fixed roster (joint slots end with the presence flag) became
      the default, the first release's joint layout is ``roster="variable"``.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": SupplyCoverageParallelEnv.metadata["render_fps"]}

    def __init__(self, *, observation: str = "joint", **env_kwargs: Unpack[ParallelEnvKwargs]) -> None:
        one_of("observation", observation, OBSERVATION_MODES)
        check_kwargs(env_kwargs, _PARAMETERS, "supply_env's Gymnasium env")  # the reward is always "team"
        self.parallel_env = SupplyCoverageParallelEnv(**{"max_cycles": None, **env_kwargs, "reward": "team"})
        self.roster = roster = self.parallel_env.roster
        self.observation_mode = observation
        self.render_mode = self.parallel_env.render_mode
        self.num_slots = len(self.parallel_env.possible_agents)
        agent_space = self.parallel_env.observation_space(self.parallel_env.possible_agents[0])
        if observation == "joint":
            low, high = agent_space.low, agent_space.high
            if roster == "variable":  # each slot is [present_i, observation_i]
                low, high = np.r_[np.float32(0.0), low], np.r_[np.float32(1.0), high]
            self.observation_space = spaces.Box(
                np.tile(low, self.num_slots), np.tile(high, self.num_slots), dtype=np.float32
            )
        else:
            state = self.parallel_env.state_space
            self.observation_space = spaces.Box(state.low, state.high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2 * self.num_slots,), dtype=np.float32)
        self._ended = True  # until the first reset

    # --- Gymnasium API -------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; returns ``(observation, info)``."""
        super().reset(seed=seed)
        # One generator for both views, so seeding the Gymnasium env seeds the episode draws.
        self.parallel_env.np_random = self.np_random
        observations, infos = self.parallel_env.reset(options=options)
        self._ended = False
        return self._observation(observations), self._info(infos)

    def step(self, action: Any):
        """Apply the joint action; returns ``(observation, reward, terminated, truncated, info)``."""
        if self._ended:
            raise RuntimeError("step() called after the episode ended (or before reset()); call reset()")
        if np.iscomplexobj(action):  # float64 conversion would drop the imaginary part
            raise TypeError(f"action must be real, got {action!r}")
        try:
            joint = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"action must be a numeric array of shape ({2 * self.num_slots},), got {action!r}") from exc
        if joint.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got shape {joint.shape}")
        if not np.all(np.isfinite(joint)):
            raise ValueError(f"action must be finite, got {joint.tolist()}")
        pairs = joint.reshape(self.num_slots, 2)
        agents = self.parallel_env.agents
        observations, rewards, terminations, truncations, infos = self.parallel_env.step(
            {agent: pairs[i] for i, agent in enumerate(agents)}
        )
        reward = rewards[agents[0]]  # "team": every robot gets the same
        terminated = any(terminations.values())
        truncated = any(truncations.values())
        self._ended = terminated or truncated
        return self._observation(observations), float(reward), terminated, truncated, self._info(infos)

    def render(self):
        """The parallel env's frame (``rgb_array``) or window (``human``)."""
        return self.parallel_env.render()

    def close(self) -> None:
        self.parallel_env.close()

    # --- views -------------------------------------------------------------------------------------
    @property
    def scenario(self) -> Scenario:
        """The current episode's `Scenario`."""
        return self.parallel_env.scenario

    @property
    def positions(self) -> np.ndarray:
        """(N, 2) current robot positions (read-only)."""
        return self.parallel_env.positions

    @property
    def coverage(self) -> Coverage:
        """The current `Coverage`."""
        return self.parallel_env.coverage

    def unpack_observation(self, observation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Split joint observations into ``present (..., N_max)`` and the per-robot observations
        ``(..., N_max, D)`` (see `supply_env.envs.layouts.ObservationLayout`; with the fixed roster
        they keep their trailing presence flag)."""
        if self.observation_mode != "joint":
            raise ValueError("unpack_observation needs observation='joint'")
        obs = np.asarray(observation)
        slots = obs.reshape(*obs.shape[:-1], self.num_slots, -1)
        if self.roster == "fixed":
            return slots[..., self.parallel_env.observation_layout.presence_index], slots
        return slots[..., 0], slots[..., 1:]

    def _observation(self, observations: dict[str, np.ndarray]) -> np.ndarray:
        if self.observation_mode == "state":
            return self.parallel_env.state()
        if self.roster == "fixed":  # every possible robot is an agent, absent ones flagged
            return np.concatenate([observations[agent] for agent in self.parallel_env.possible_agents])
        agent_size = self.parallel_env.observation_layout.size
        joint = np.zeros((self.num_slots, 1 + agent_size), dtype=np.float32)
        for i, agent in enumerate(self.parallel_env.possible_agents):
            if agent in observations:
                joint[i, 0] = 1.0
                joint[i, 1:] = observations[agent]
        return joint.ravel()

    def _info(self, infos: dict[str, dict[str, Any]]) -> dict[str, Any]:
        present = self.parallel_env.present_agents
        costs = np.zeros(self.num_slots)
        costs[: len(present)] = [infos[agent]["cost"] for agent in present]
        team_info = infos[present[0]]
        out = {"team_cost": team_info["team_cost"], "costs": costs, "num_robots": len(present)}
        out.update({k: team_info[k] for k in ("team_delivered", "demand_remaining") if k in team_info})
        return out


def gym_env(**kwargs: Any) -> SupplyCoverageEnv:
    """Create the Gymnasium view (the registered ids' entry point); unknown keywords raise
    ``TypeError`` listing the accepted ones."""
    check_kwargs(kwargs, (*_PARAMETERS, "observation"), "supply_env's Gymnasium env")
    return SupplyCoverageEnv(**kwargs)


gym_env.metadata = SupplyCoverageEnv.metadata  # gymnasium.make reads the render modes from here
