"""Many copies of the environment stepped together: arrays with a leading batch axis.

`SupplyCoverageVectorEnv` runs E copies of `supply_env.env.SupplyCoverageParallelEnv` (fixed
roster) as one object. Every step moves all copies, evaluates every copy's partitions in one
compiled call (`supply_env.batch_coverage.evaluate_batch`) and builds every observation and
reward with numpy over the batch (`supply_env.layouts.build_observations_batch`): there is no
Python loop over copies or robots in a step, only over the copies whose episode just ended
(their next scenario is drawn) and over distinct region shapes (the boundary projection).

Copy ``e`` reset with ``seed + e`` produces the same observations, rewards, costs and positions
as a ParallelEnv reset with ``seed + e``, bit for bit, episode after episode
(``tests/test_vector_env.py``).

Use::

    import supply_env
    venv = supply_env.vector_env(scenario="paper2", num_envs=64)
    obs, info = venv.reset(seed=0)                      # obs (64, N_max, D) float32
    actions = np.random.default_rng(0).uniform(-1, 1, (64, venv.num_agents, 2))
    obs, rewards, terminations, truncations, info = venv.step(actions)

Autoreset: gymnasium's same-step mode (`gymnasium.vector.AutoresetMode.SAME_STEP`, stated in
``metadata["autoreset_mode"]``). In the step that ends a copy's episode, that copy is reset at
once: the returned observation is the first of its next episode, and ``info["final_obs"]``,
``info["final_info"]`` hold the ended episode's last observation and info (``info["_final_obs"]``
marks which copies ended), so a learner can bootstrap from the final observation at a
truncation. Rewards, terminations and truncations are those of the ending step.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium import logger, spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode

from supply_env.batch_coverage import BatchCoverage, ScenarioBatch, evaluate_batch
from supply_env.env import SupplyCoverageParallelEnv
from supply_env.layouts import EpisodeArrays, Frame, build_observations_batch, build_state_batch
from supply_env.motion import keep_inside
from supply_env.rewards import blended_cost
from supply_env.scenario import Scenario
from supply_env.validation import check_kwargs, positive_int

__all__ = ["SupplyCoverageVectorEnv", "vector_env", "VECTOR_ENV_KWARGS"]

#: The ParallelEnv arguments a vector env takes (roster is always "fixed", no rendering).
VECTOR_ENV_KWARGS = (
    "scenario",
    "max_cycles",
    "reward",
    "reward_transform",
    "num_neighbours",
    "tau",
    "time_mode",
    "terminate_below_cost",
    "max_robots",
    "max_demands",
)


class SupplyCoverageVectorEnv:
    """E copies of the fixed-roster ParallelEnv, stepped as arrays (see the module docstring).

    Args:
        num_envs: E, the number of copies.
        num_threads: threads of the compiled coverage loop (default: numba's, i.e.
            ``NUMBA_NUM_THREADS`` or the number of cores).
        **env_kwargs: `supply_env.env.SupplyCoverageParallelEnv`'s arguments ``scenario``,
            ``max_cycles``, ``reward``, ``reward_transform``, ``num_neighbours``, ``tau``,
            ``time_mode``, ``terminate_below_cost``, ``max_robots``, ``max_demands``, with the
            same meaning and defaults (``roster`` is always ``"fixed"``).

    Arrays (N = ``num_agents``, the family's largest team; D = ``single_observation_space``'s
    size, with the presence flag last):

    - ``reset(seed=None, options=None) -> (obs, info)``: ``obs`` (E, N, D) float32. ``seed`` an
      int gives copy e the seed ``seed + e`` (or a sequence of E seeds / None).
    - ``step(actions) -> (obs, rewards, terminations, truncations, info)``: ``actions``
      (E, N, 2), a velocity per robot slot as a fraction of ``v_max`` (absent slots are
      accepted and ignored); ``rewards`` (E, N) float64 (0 for absent slots);
      ``terminations``, ``truncations`` (E, N) bool, equal across a copy's slots.
    - ``info``: ``"present"`` (E, N) bool, ``"cost"`` (E, N) each robot's ``J_i`` (0 when
      absent), ``"team_cost"`` (E,) ``J``; after an episode end also ``"final_obs"`` (E, N, D),
      ``"final_info"`` (the same three keys) and the masks ``"_final_obs"``, ``"_final_info"``
      (E,) of the copies that ended (rows of the others repeat the current values).
    - ``state() -> (E, S)`` float32, the ParallelEnv's `state` of every copy.

    Attributes in the style of ``gymnasium.vector.VectorEnv`` and VMAS: ``num_envs``,
    ``num_agents`` (= ``n_agents``, ``max_num_agents``), ``possible_agents``,
    ``single_observation_space``, ``single_action_space``, ``observation_space``,
    ``action_space`` (batched), ``state_space``, ``observation_layout``, ``state_layout``,
    ``metadata["autoreset_mode"]``; and the true state: ``positions``, ``velocities``
    (E, N, 2), ``present`` (E, N), ``coverage`` (`BatchCoverage`), ``scenarios``, ``num_steps``.
    """

    metadata = {
        "name": "supply_coverage_vector_v0",
        "autoreset_mode": AutoresetMode.SAME_STEP,
        "render_modes": [],
    }
    render_mode = None  # no rendering (gymnasium's VectorEnv and SB3 read this attribute)

    def __init__(self, *, num_envs: int = 64, num_threads: int | None = None, **env_kwargs: Any) -> None:
        check_kwargs(env_kwargs, VECTOR_ENV_KWARGS, "SupplyCoverageVectorEnv()")
        count = positive_int("num_envs", num_envs)
        assert count is not None  # (not allow_none)
        self.num_envs: int = count
        if num_threads is not None:
            positive_int("num_threads", num_threads)
        self.num_threads = num_threads
        # One ParallelEnv validates the arguments and defines spaces, layouts and the episode
        # source; the vector env reproduces its step over the batch.
        self._template = SupplyCoverageParallelEnv(roster="fixed", **env_kwargs)
        template = self._template
        self.possible_agents = list(template.possible_agents)
        self.num_agents = self.n_agents = self.max_num_agents = len(self.possible_agents)
        self.observation_layout = template.observation_layout
        self.state_layout = template.state_layout
        self.single_observation_space = template.observation_space(self.possible_agents[0])
        self.single_action_space = template.action_space(self.possible_agents[0])
        e, n, d = self.num_envs, self.num_agents, self.observation_layout.size
        low, high = self.single_observation_space.low, self.single_observation_space.high
        self.observation_space = spaces.Box(
            np.broadcast_to(low, (e, n, d)), np.broadcast_to(high, (e, n, d)), dtype=np.float32
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(e, n, 2), dtype=np.float64)
        self.state_space = template.state_space
        self.tau = template.tau
        self.max_cycles = template.max_cycles
        self.reward = template.reward
        self.reward_transform = template.reward_transform
        self.terminate_below_cost = template.terminate_below_cost
        self.time_mode = template.time_mode

        self._rngs: list[np.random.Generator | None] = [None] * e
        self._batch: ScenarioBatch | None = None
        self._episode = EpisodeArrays.empty(
            e, n, self.observation_layout.num_demand_slots, self.observation_layout.num_resources
        )
        self._positions = np.zeros((e, n, 2))
        self._velocities = np.zeros((e, n, 2))
        self._dt = np.ones(e)
        self._steps = np.zeros(e, dtype=np.int64)
        self._region_group = np.zeros(e, dtype=np.int64)
        self._region_ids: dict[bytes, int] = {}
        self._region_scenario: list[Scenario] = []
        self._coverage: BatchCoverage | None = None
        self.info_hook: Callable[[SupplyCoverageVectorEnv], Mapping[str, Any]] | None = None
        """Called with the env whenever its ``info`` is built (after reset and every step, before
        a same-step autoreset, so ``info["final_info"]`` has its entries for the state an episode
        ended in); its entries are added to ``info``. For wrappers that read more of the state."""

    # --- gymnasium-style API ---------------------------------------------------------------
    def reset(
        self, seed: int | Sequence[int | None] | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every copy; returns ``(obs (E, N, D), info)``."""
        seeds = self._seeds(seed)
        if options:
            logger.warn(f"reset() ignores options {sorted(options)}")
        for e, s in enumerate(seeds):
            if s is not None or self._rngs[e] is None:
                self._rngs[e], _ = seeding.np_random(s)
        scenarios = [self._draw(e) for e in range(self.num_envs)]
        if self._batch is None:
            self._batch = ScenarioBatch(
                scenarios, max_robots=self.num_agents, max_demands=self.observation_layout.num_demand_slots
            )
        for e, sc in enumerate(scenarios):
            self._start_episode(e, sc)
        self._coverage = self._evaluate(self._batch, self._positions)
        return self._observations(), self._info()

    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Move every copy's robots; returns ``(obs, rewards, terminations, truncations, info)``."""
        if self._coverage is None or self._batch is None:
            raise RuntimeError("step() called before reset()")
        present = self.present
        fractions = self._action_array(actions, present)
        previous = self._positions
        # supply_env.motion.step_positions of every copy: p + dt (v_max a), kept in the region
        commanded = self._episode.v_max[:, None, None] * fractions
        proposed = previous + self._dt[:, None, None] * commanded
        self._positions = self._keep_inside(proposed, present)
        self._velocities = (self._positions - previous) / self._dt[:, None, None]
        self._steps += 1
        cov = self._coverage = self._evaluate(self._batch, self._positions)
        team = cov.total_cost
        assert cov.log_cost is not None  # every BatchCoverage from evaluate_batch has it
        # (E, N): the ParallelEnv's reward arithmetic (`supply_env.rewards`), over the batch
        blended = blended_cost(
            cov.cost,
            team,
            cov.log_cost,
            cov.log_total_cost,
            cov.member,
            self._template._local_ratio,
            self.reward_transform,
        )
        rewards = np.where(present, -blended, 0.0)
        if self.terminate_below_cost is None:
            terminated = np.zeros(self.num_envs, dtype=bool)
        else:
            terminated = team <= self.terminate_below_cost
        if self.max_cycles is None:
            truncated = np.zeros(self.num_envs, dtype=bool)
        else:
            truncated = self._steps >= self.max_cycles
        observations, info = self._observations(), self._info()
        shape = (self.num_envs, self.num_agents)
        terminations = np.broadcast_to(terminated[:, None], shape).copy()
        truncations = np.broadcast_to(truncated[:, None], shape).copy()
        ended = terminated | truncated
        if np.any(ended):
            observations, info = self._autoreset(np.flatnonzero(ended), observations, info)
        return observations, rewards, terminations, truncations, info

    def state(self) -> np.ndarray:
        """(E, S) float32: every copy's global state (`supply_env.layouts.StateLayout`)."""
        if self._coverage is None:
            raise RuntimeError("state() called before reset()")
        cov = self._coverage
        return build_state_batch(
            self.state_layout,
            self._episode,
            self._positions,
            self._velocities,
            cov.member,
            cov.centroid,
            cov.mass,
            cov.cost,
            log_mass=cov.log_mass,
            log_cost=cov.log_cost,
        )

    def close(self) -> None:
        """Nothing to release (no rendering, no subprocesses)."""

    # --- the true state (read-only views) ----------------------------------------------------
    @property
    def positions(self) -> np.ndarray:
        """(E, N, 2) robot positions; rows of absent robots are 0."""
        return _readonly(self._positions)

    @property
    def velocities(self) -> np.ndarray:
        """(E, N, 2) velocities of the last step."""
        return _readonly(self._velocities)

    @property
    def present(self) -> np.ndarray:
        """(E, N) bool: the robot slot takes part in its copy's episode."""
        return np.arange(self.num_agents)[None, :] < self._episode.num_robots[:, None]

    @property
    def coverage(self) -> BatchCoverage:
        """The `BatchCoverage` of the current positions."""
        if self._coverage is None:
            raise RuntimeError("no coverage before reset()")
        return self._coverage

    @property
    def scenario_batch(self) -> ScenarioBatch:
        """The copies' scenarios packed for `evaluate_batch` (do not modify)."""
        if self._batch is None:
            raise RuntimeError("no scenarios before reset()")
        return self._batch

    @property
    def dt(self) -> np.ndarray:
        """(E,) each copy's time step."""
        return _readonly(self._dt)

    @property
    def v_max(self) -> np.ndarray:
        """(E,) each copy's speed limit."""
        return _readonly(self._episode.v_max)

    @property
    def scenarios(self) -> list[Scenario]:
        """Each copy's current `Scenario`."""
        if self._batch is None:
            raise RuntimeError("no scenarios before reset()")
        return list(self._batch.scenarios)

    @property
    def num_steps(self) -> np.ndarray:
        """(E,) steps taken in each copy's current episode."""
        return _readonly(self._steps)

    def __repr__(self) -> str:
        return f"SupplyCoverageVectorEnv(num_envs={self.num_envs}, scenario={self._template._source.label!r})"

    # --- internals ---------------------------------------------------------------------------
    def _seeds(self, seed) -> list[int | None]:
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, (bool, np.bool_)):
            return [int(seed) + e for e in range(self.num_envs)]
        if isinstance(seed, Sequence) and not isinstance(seed, str):
            if len(seed) != self.num_envs:
                raise ValueError(f"seed as a sequence must have num_envs = {self.num_envs} entries, got {len(seed)}")
            return list(seed)
        raise TypeError(f"seed must be an int, a sequence of {self.num_envs} ints or None, got {seed!r}")

    def _draw(self, e: int) -> Scenario:
        rng = self._rngs[e]
        assert rng is not None  # seeded by reset
        scenario = self._template._source.draw(rng)
        if not isinstance(scenario, Scenario):
            raise TypeError(f"scenario callable must return a Scenario, got {type(scenario).__name__}")
        self._template._check_fits(scenario)
        return scenario

    def _start_episode(self, e: int, scenario: Scenario) -> None:
        n = scenario.num_robots
        assert self._batch is not None  # built by the first reset
        self._batch.set(e, scenario)
        self._episode.set(e, scenario, Frame.of(scenario))
        self._positions[e] = 0.0
        self._positions[e, :n] = scenario.positions
        self._velocities[e] = 0.0
        self._dt[e] = scenario.dt
        self._steps[e] = 0
        key = scenario.region.tobytes()
        if key not in self._region_ids:
            self._region_ids[key] = len(self._region_scenario)
            self._region_scenario.append(scenario)
        self._region_group[e] = self._region_ids[key]

    def _evaluate(self, batch: ScenarioBatch, positions: np.ndarray) -> BatchCoverage:
        return evaluate_batch(batch, positions, tau=self.tau, num_threads=self.num_threads)

    def _keep_inside(self, proposed: np.ndarray, present: np.ndarray) -> np.ndarray:
        """`supply_env.motion.keep_inside` for every copy: one call per distinct region (each
        point is projected on its own, so copies sharing a region share the call)."""
        moved = proposed.copy()
        moved[~present] = 0.0
        for group in np.unique(self._region_group):
            rows = present & (self._region_group == group)[:, None]
            moved[rows] = keep_inside(self._region_scenario[group], proposed[rows])
        return moved

    def _action_array(self, actions, present: np.ndarray) -> np.ndarray:
        """(E, N, 2) float64 actions scaled onto the unit disk; absent slots read 0."""
        if np.iscomplexobj(actions):
            raise TypeError("actions must be real, got a complex array")
        try:
            out = np.array(actions, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            shape = (self.num_envs, self.num_agents, 2)
            raise TypeError(f"actions must be a numeric array of shape {shape}, got {type(actions).__name__}") from exc
        if out.shape != (self.num_envs, self.num_agents, 2):
            raise ValueError(f"actions must have shape {(self.num_envs, self.num_agents, 2)}, got shape {out.shape}")
        out[~present] = 0.0
        bad = ~np.all(np.isfinite(out), axis=-1)
        if np.any(bad):
            e, i = np.argwhere(bad)[0]
            raise ValueError(f"action of copy {e}, robot_{i} must be finite, got {out[e, i].tolist()}")
        # as SupplyCoverageParallelEnv: scale onto the unit disk only where needed
        norm = np.hypot(out[..., 0], out[..., 1])
        over = norm > 1.0
        out[over] /= norm[over, None]
        return out

    def _observations(self) -> np.ndarray:
        cov = self._coverage
        assert cov is not None
        return build_observations_batch(
            self.observation_layout,
            self._episode,
            self._positions,
            self._velocities,
            cov.member,
            cov.centroid,
            cov.mass,
            cov.cost,
            cov.neighbours,
            log_mass=cov.log_mass,
            log_cost=cov.log_cost,
        )

    def _info(self) -> dict[str, Any]:
        present, cov = self.present, self._coverage
        assert cov is not None
        info = {
            "present": present,
            "cost": np.where(present, cov.cost.sum(axis=1), 0.0),
            "team_cost": cov.total_cost.copy(),
        }
        if self.info_hook is not None:
            info.update(self.info_hook(self))
        return info

    def _autoreset(self, ended: np.ndarray, observations: np.ndarray, info: dict[str, Any]):
        """Same-step autoreset of the copies ``ended``: their next episode starts now."""
        for e in ended:
            self._start_episode(e, self._draw(e))
        assert self._batch is not None and self._coverage is not None
        fresh = self._evaluate(self._batch.take(ended), self._positions[ended])
        self._coverage = _scatter(self._coverage, fresh, ended)
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[ended] = True
        new_info = self._info()
        new_info.update(final_obs=observations, _final_obs=mask, final_info=info, _final_info=mask.copy())
        return self._observations(), new_info


def _scatter(full: BatchCoverage, part: BatchCoverage, rows: np.ndarray) -> BatchCoverage:
    """``full`` with copies ``rows`` replaced by ``part``'s (fields without derivatives)."""
    fields = {}
    for name in (
        "member",
        "mass",
        "centroid",
        "cost",
        "total_cost",
        "neighbours",
        "degenerate",
        "num_points",
        "log_mass",
        "log_cost",
        "log_total_cost",
    ):
        array = getattr(full, name).copy()
        array[rows] = getattr(part, name)
        fields[name] = array
    return BatchCoverage(**fields, time_mode=full.time_mode)


def _readonly(array: np.ndarray) -> np.ndarray:
    view = array.view()
    view.setflags(write=False)
    return view


def vector_env(scenario: Any = "paper1", num_envs: int = 64, **env_kwargs: Any) -> SupplyCoverageVectorEnv:
    """E = ``num_envs`` copies of the environment as one `SupplyCoverageVectorEnv`.

    ``env_kwargs`` are the ParallelEnv's (`supply_env.env.SupplyCoverageParallelEnv`) plus
    ``num_threads``; the roster is always fixed.
    """
    return SupplyCoverageVectorEnv(scenario=scenario, num_envs=num_envs, **env_kwargs)
