"""The environment's engine: E copies stepped together as arrays with a leading copy axis.

The one implementation of the environment; `supply_env.envs.parallel.SupplyCoverageParallelEnv`
is a dict view of one copy without autoreset. Contract, use and tests: docs/vector_env.md.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Unpack

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode

from supply_env.control.delivery import all_met, deliver, with_quantities
from supply_env.control.motion import step_positions_batch
from supply_env.envs.config import ENV_KWARGS, EnvKwargs, EnvOptions, EnvSettings, reset_scenario
from supply_env.envs.layouts import EpisodeArrays, build_observations_batch, build_state_batch
from supply_env.envs.rewards import blended_cost
from supply_env.maths.coverage import BatchCoverage, ScenarioBatch, evaluate_batch
from supply_env.problem.scenario import Scenario
from supply_env.utils.validation import check_kwargs, positive_int

__all__ = ["SupplyCoverageVectorEnv", "vector_env", "VECTOR_ENV_KWARGS"]

#: The ParallelEnv arguments a vector env takes (roster is always "fixed", no rendering): `EnvKwargs`.
VECTOR_ENV_KWARGS = ENV_KWARGS


class SupplyCoverageVectorEnv:
    """E copies of the fixed-roster environment, stepped as arrays.

    Every copy's partitions are evaluated in one compiled call (`evaluate_batch`). Copy ``e``
    depends only on its own seed and actions: reset with ``seed + e`` it runs the episodes of a
    ParallelEnv reset with ``seed + e``, whatever E and the other copies are.

    Autoreset (``autoreset=True``, the default): gymnasium's same-step mode
    (`gymnasium.vector.AutoresetMode.SAME_STEP`, stated in ``metadata["autoreset_mode"]``). In the
    step that ends a copy's episode, that copy is reset at once: the returned observation is the
    first of its next episode, and ``info["final_obs"]``, ``info["final_info"]`` hold the ended
    episode's last observation and info (``info["_final_obs"]`` marks which copies ended), so a
    learner can bootstrap from the final observation at a truncation. Rewards, terminations and
    truncations are those of the ending step. With ``autoreset=False`` an ended copy keeps its
    last state until the caller resets it with `reset_at` (as VMAS leaves it to the caller).

    Args:
        num_envs: E, the number of copies.
        num_threads: threads of the compiled coverage loop (default: numba's, i.e.
            ``NUMBA_NUM_THREADS`` or the number of cores).
        autoreset: reset a copy in the step that ends its episode (default True); False
            leaves it to `reset_at`.
        **env_kwargs: `supply_env.envs.config.EnvKwargs`, the arguments of
            `supply_env.envs.parallel.SupplyCoverageParallelEnv` with the same meaning and
            defaults, but ``roster`` (always ``"fixed"``) and ``render_mode``.

    Arrays (N = ``num_agents``, the family's largest team; D = ``single_observation_space``'s
    size, with the presence flag last):

    - ``reset(seed=None, options=None) -> (obs, info)``: ``obs`` (E, N, D) float32. ``seed`` an
      int gives copy e the seed ``seed + e`` (or a sequence of E seeds / None);
      ``options={"scenario": Scenario}`` starts every copy on that scenario.
    - ``reset_at(index, seed=None, scenario=None) -> (obs, info)``: reset copy ``index`` only.
    - ``step(actions) -> (obs, rewards, terminations, truncations, info)``: ``actions``
      (E, N, 2), a velocity per robot slot as a fraction of ``v_max`` (absent slots are
      accepted and ignored); ``rewards`` (E, N) float64 (0 for absent slots);
      ``terminations``, ``truncations`` (E, N) bool, equal across a copy's slots.
    - ``info``: ``"present"`` (E, N) bool, ``"cost"`` (E, N) each robot's ``J_i`` (0 when
      absent), ``"team_cost"`` (E,) ``J``; with ``delivery`` also ``"delivered"`` (E, N),
      ``"team_delivered"`` and ``"demand_remaining"`` (E,); after an episode end (autoreset)
      also ``"final_obs"`` (E, N, D), ``"final_info"`` (the same keys) and the masks
      ``"_final_obs"``, ``"_final_info"`` (E,) of the copies that ended (rows of the others
      repeat the current values).
    - ``state() -> (E, S)`` float32, every copy's global state (`StateLayout`).

    Attributes in the style of ``gymnasium.vector.VectorEnv`` and VMAS: ``num_envs``,
    ``num_agents`` (= ``n_agents``, ``max_num_agents``), ``possible_agents``,
    ``single_observation_space``, ``single_action_space``, ``observation_space``,
    ``action_space`` (batched), ``state_space``, ``observation_layout``, ``state_layout``,
    ``settings`` (`supply_env.envs.config.EnvSettings`), ``metadata["autoreset_mode"]``; and
    the true state: ``positions``, ``velocities`` (E, N, 2), ``present`` (E, N), ``coverage``
    (`BatchCoverage`), ``scenarios``, ``num_steps``, ``np_randoms`` (each copy's generator).
    """

    metadata = {
        "name": "supply_coverage_vector_v0",
        "autoreset_mode": AutoresetMode.SAME_STEP,
        "render_modes": [],
    }
    render_mode = None  # no rendering (gymnasium's VectorEnv and SB3 read this attribute)

    def __init__(
        self,
        *,
        num_envs: int = 64,
        num_threads: int | None = None,
        autoreset: bool = True,
        **env_kwargs: Unpack[EnvKwargs],
    ) -> None:
        check_kwargs(env_kwargs, VECTOR_ENV_KWARGS, "SupplyCoverageVectorEnv()")
        count = positive_int("num_envs", num_envs)
        assert count is not None  # (not allow_none)
        self.num_envs: int = count
        if num_threads is not None:
            positive_int("num_threads", num_threads)
        self.num_threads = num_threads
        if not isinstance(autoreset, (bool, np.bool_)):
            raise TypeError(f"autoreset must be a bool, got {autoreset!r}")
        self.autoreset = bool(autoreset)
        self.settings = settings = EnvSettings.create(**env_kwargs)
        self.num_agents = self.n_agents = self.max_num_agents = settings.max_robots
        self.possible_agents = [f"robot_{i}" for i in range(self.num_agents)]
        self.observation_layout = settings.observation_layout
        self.state_layout = settings.state_layout
        obs_low, obs_high = self.observation_layout.bounds()
        self.single_observation_space = spaces.Box(obs_low, obs_high, dtype=np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        e, n, d = self.num_envs, self.num_agents, self.observation_layout.size
        self.observation_space = spaces.Box(
            np.broadcast_to(obs_low, (e, n, d)), np.broadcast_to(obs_high, (e, n, d)), dtype=np.float32
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(e, n, 2), dtype=np.float64)
        state_low, state_high = self.state_layout.bounds()
        self.state_space = spaces.Box(state_low, state_high, dtype=np.float32)
        self.tau = settings.tau
        self.max_cycles = settings.max_cycles
        self.reward = settings.reward
        self.reward_transform = settings.reward_transform
        self.terminate_below_cost = settings.terminate_below_cost
        self.time_mode = settings.time_mode
        self.delivery = settings.delivery

        self.np_randoms: list[np.random.Generator | None] = [None] * e
        self._batch: ScenarioBatch | None = None
        self._episode = EpisodeArrays.empty(e, n, settings.max_demands, self.observation_layout.num_resources)
        # hidden_capacity: what the observations see, `Scenario.hidden` of each copy (eq. 5's
        # partitions unchanged, cells weighted by 1[s > 0], 1[d > 0]); else the true arrays.
        self._seen_episode = (
            EpisodeArrays.empty(e, n, settings.max_demands, self.observation_layout.num_resources)
            if settings.hidden_capacity
            else self._episode
        )
        self._seen_batch: ScenarioBatch | None = None
        self._seen_coverage: BatchCoverage | None = None
        self._positions = np.zeros((e, n, 2))
        self._velocities = np.zeros((e, n, 2))
        self._dt = np.ones(e)
        self._steps = np.zeros(e, dtype=np.int64)
        self._given = np.zeros((e, n))  # units each robot handed over in the last step (delivery)
        self._team_given = np.zeros(e)
        self._present = np.zeros((e, n), dtype=bool)
        # Per copy, one Scenario object per distinct region: keep_inside_batch shares their call.
        self._regions: list[Scenario] = []
        self._region_of: dict[bytes, Scenario] = {}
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
        scenario = reset_scenario(options)
        self._reset_copies(np.arange(self.num_envs), seeds, scenario)
        return self._observations(), self._info()

    def reset_at(
        self, index: int, seed: int | None = None, scenario: Scenario | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset copy ``index`` only (seeded with ``seed`` if given, on ``scenario`` if given,
        else on the next draw of its generator); returns every copy's ``(obs, info)``.

        With E > 1 the first reset must be `reset` (every copy needs a scenario)."""
        if isinstance(index, (bool, np.bool_)) or not isinstance(index, (int, np.integer)):
            raise TypeError(f"index must be an int, got {index!r}")
        if not 0 <= index < self.num_envs:
            raise ValueError(f"index must lie in [0, {self.num_envs}), got {index}")
        if seed is not None and (isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer))):
            raise TypeError(f"seed must be an int or None, got {seed!r}")
        if scenario is not None and not isinstance(scenario, Scenario):
            raise TypeError(f"scenario must be a Scenario, got {type(scenario).__name__}")
        if self._coverage is None and self.num_envs > 1:
            raise RuntimeError("reset_at() called before reset(); reset every copy first")
        self._reset_copies(np.array([int(index)]), [seed], scenario)
        return self._observations(), self._info()

    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Move every copy's robots; returns ``(obs, rewards, terminations, truncations, info)``."""
        if self._coverage is None or self._batch is None:
            raise RuntimeError("step() called before reset()")
        present = self._present
        fractions = self._action_array(actions, present)
        previous = self._positions
        # supply_env.control.motion.step_positions of every copy: p + dt (v_max a), kept in the region
        commanded = self._episode.v_max[:, None, None] * fractions
        self._positions = step_positions_batch(self._regions, previous, commanded, self._dt, present)
        self._velocities = (self._positions - previous) / self._dt[:, None, None]
        met = self._deliver()
        self._steps += 1
        self._evaluate_all()
        cov = self._coverage
        assert cov is not None  # set by _evaluate_all
        team = cov.total_cost
        assert cov.log_cost is not None  # every BatchCoverage from evaluate_batch has it
        # (E, N): -(w J_i + (1 - w) J), or log1p of it (`supply_env.envs.rewards`)
        ratio = self.settings.local_ratio
        blended = blended_cost(
            cov.cost, team, cov.log_cost, cov.log_total_cost, cov.member, ratio, self.reward_transform
        )
        if self.delivery is not None and self.delivery.reward_weight > 0:  # the documented delivery term
            given = ratio * self._given + (1.0 - ratio) * self._team_given[:, None]
            blended = blended - self.delivery.reward_weight * given
        rewards = np.where(present, -blended, 0.0)
        if self.terminate_below_cost is None:
            terminated = np.zeros(self.num_envs, dtype=bool)
        else:
            terminated = team <= self.terminate_below_cost
        if self.delivery is not None and self.delivery.terminate_when_met:
            terminated = terminated | met
        if self.max_cycles is None:
            truncated = np.zeros(self.num_envs, dtype=bool)
        else:
            truncated = self._steps >= self.max_cycles
        observations, info = self._observations(), self._info()
        shape = (self.num_envs, self.num_agents)
        terminations = np.repeat(terminated[:, None], shape[1], axis=1)
        truncations = np.repeat(truncated[:, None], shape[1], axis=1)
        ended = terminated | truncated
        if self.autoreset and np.any(ended):
            observations, info = self._autoreset(np.flatnonzero(ended), observations, info)
        return observations, rewards, terminations, truncations, info

    def state(self) -> np.ndarray:
        """(E, S) float32: every copy's global state (`supply_env.envs.layouts.StateLayout`)."""
        if self._coverage is None:
            raise RuntimeError("state() called before reset()")
        return build_state_batch(self.state_layout, self._episode, self._positions, self._velocities, self._coverage)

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
        return self._present.copy()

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
        """Each copy's current `Scenario` (with ``delivery``, the quantities that remain)."""
        if self._batch is None:
            raise RuntimeError("no scenarios before reset()")
        return list(self._batch.scenarios)

    @property
    def num_steps(self) -> np.ndarray:
        """(E,) steps taken in each copy's current episode."""
        return _readonly(self._steps)

    def __repr__(self) -> str:
        return f"SupplyCoverageVectorEnv(num_envs={self.num_envs}, scenario={self.settings.source.label!r})"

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

    def _reset_copies(self, copies: np.ndarray, seeds: Sequence[int | None], scenario: Scenario | None) -> None:
        """Start the next episode of ``copies`` (seeding those given a seed) and evaluate them."""
        for e, s in zip(copies, seeds):
            if s is not None or self.np_randoms[e] is None:
                self.np_randoms[e], _ = seeding.np_random(s)
        if scenario is not None:
            self.settings.check_fits(scenario)
        scenarios = [self._draw(e) if scenario is None else scenario for e in copies]
        if self._batch is None:  # the first reset: every copy (reset_at refuses otherwise)
            self._batch = self._pack(scenarios, None)
            if self.settings.hidden_capacity:
                self._seen_batch = self._pack([sc.hidden() for sc in scenarios], None)
        for e, sc in zip(copies, scenarios):
            self._start_episode(e, sc)
        if len(copies) == self.num_envs:
            self._evaluate_all()
        else:
            assert self._coverage is not None  # reset_at needs a first reset when E > 1
            fresh = self._evaluate(self._batch.take(copies), self._positions[copies], self._seen_batch is None)
            self._coverage = _scatter(self._coverage, fresh, copies)
            if self._seen_batch is not None:
                assert self._seen_coverage is not None
                fresh = self._evaluate(self._seen_batch.take(copies), self._positions[copies], True)
                self._seen_coverage = _scatter(self._seen_coverage, fresh, copies)

    def _draw(self, e: int) -> Scenario:
        rng = self.np_randoms[e]
        assert rng is not None  # seeded by _reset_copies
        return self.settings.draw(rng)

    def _start_episode(self, e: int, scenario: Scenario) -> None:
        n = scenario.num_robots
        self._hold(e, scenario)
        self._positions[e] = 0.0
        self._positions[e, :n] = scenario.positions
        self._velocities[e] = 0.0
        self._dt[e] = scenario.dt
        self._steps[e] = 0
        self._given[e] = 0.0
        self._team_given[e] = 0.0
        self._present[e] = np.arange(self.num_agents) < n
        region = self._region_of.setdefault(scenario.region.tobytes(), scenario)
        if len(self._regions) < self.num_envs:  # the first reset fills the copies in order
            self._regions.append(region)
        else:
            self._regions[e] = region

    def _hold(self, e: int, scenario: Scenario) -> None:
        """Copy ``e``'s arrays hold ``scenario`` (and, with ``hidden_capacity``, its hidden view)."""
        assert self._batch is not None  # built by the first reset
        self._batch = self._placed(self._batch, e, scenario)
        self._episode.set(e, scenario)
        if self._seen_batch is not None:
            hidden = scenario.hidden()
            self._seen_batch = self._placed(self._seen_batch, e, hidden)
            self._seen_episode.set(e, hidden)

    def _placed(self, batch: ScenarioBatch, e: int, scenario: Scenario) -> ScenarioBatch:
        """``batch`` with copy ``e`` holding ``scenario``: set in place, or packed anew when its
        region needs wider vertex padding."""
        if len(scenario.region) <= batch.max_vertices:
            batch.set(e, scenario)
            return batch
        held = list(batch.scenarios)
        held[e] = scenario
        return self._pack(held, len(scenario.region))

    def _pack(self, scenarios: list[Scenario], max_vertices: int | None) -> ScenarioBatch:
        return ScenarioBatch(
            scenarios, max_robots=self.num_agents, max_demands=self.settings.max_demands, max_vertices=max_vertices
        )

    def _evaluate_all(self) -> None:
        """Every copy's coverage (and, with ``hidden_capacity``, that of the hidden copies)."""
        assert self._batch is not None  # built by reset
        self._coverage = self._evaluate(self._batch, self._positions, self._seen_batch is None)
        if self._seen_batch is not None:
            self._seen_coverage = self._evaluate(self._seen_batch, self._positions, True)

    def _deliver(self) -> np.ndarray:
        """With ``delivery``: every copy hands over supply at its new positions and keeps what
        remains as its scenario. Returns (E,) bool, every demand of the copy met."""
        met = np.zeros(self.num_envs, dtype=bool)
        if self.delivery is None:
            return met
        assert self._batch is not None  # built by reset
        for e, scenario in enumerate(self._batch.scenarios):
            n = scenario.num_robots
            handover = deliver(scenario, self._positions[e, :n], self.delivery)
            scenario = with_quantities(scenario, handover)
            self._hold(e, scenario)
            given = handover.given.sum(axis=1)
            self._given[e] = 0.0
            self._given[e, :n] = given
            self._team_given[e] = given.sum()
            met[e] = all_met(scenario)
        return met

    def _evaluate(self, batch: ScenarioBatch, positions: np.ndarray, observed: bool) -> BatchCoverage:
        """`evaluate_batch` of ``batch``; ``observed``: the observations read this coverage, so
        with ``step_features`` it carries the pairwise derivatives (with ``hidden_capacity``
        only the hidden copies' does: the true one serves the rewards and ``info``)."""
        steps = self.settings.step_features and observed
        return evaluate_batch(
            batch, positions, derivatives=steps, pairwise=steps, tau=self.tau, num_threads=self.num_threads
        )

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
        finite = np.isfinite(out)
        if not finite.all():
            e, i = np.argwhere(~finite.all(axis=-1))[0]
            raise ValueError(f"action of copy {e}, robot_{i} must be finite, got {out[e, i].tolist()}")
        # Scale onto the unit disk only where needed, so in-disk actions pass through bit-exact.
        norm = np.hypot(out[..., 0], out[..., 1])
        over = norm > 1.0
        out[over] /= norm[over, None]
        return out

    def _observations(self) -> np.ndarray:
        seen = self._seen_coverage if self.settings.hidden_capacity else self._coverage
        assert seen is not None
        return build_observations_batch(
            self.observation_layout,
            self._seen_episode,
            self._positions,
            self._velocities,
            seen,
            comm_radius=self.settings.comm_radius,
            elapsed=self._steps / self.max_cycles if self.max_cycles is not None else np.zeros(self.num_envs),
        )

    def _info(self) -> dict[str, Any]:
        present, cov = self._present, self._coverage
        assert cov is not None
        info = {
            "present": present.copy(),
            "cost": np.where(present, cov.cost.sum(axis=1), 0.0),
            "team_cost": cov.total_cost.copy(),
        }
        if self.delivery is not None:
            assert self._batch is not None  # built by reset
            info["delivered"] = self._given.copy()
            info["team_delivered"] = self._team_given.copy()
            info["demand_remaining"] = np.array([float(sc.demands.sum()) for sc in self._batch.scenarios])
        if self.info_hook is not None:
            info.update(self.info_hook(self))
        return info

    def _autoreset(self, ended: np.ndarray, observations: np.ndarray, info: dict[str, Any]):
        """Same-step autoreset of the copies ``ended``: their next episode starts now."""
        self._reset_copies(ended, [None] * len(ended), None)
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[ended] = True
        new_info = self._info()
        new_info.update(final_obs=observations, _final_obs=mask, final_info=info, _final_info=mask.copy())
        return self._observations(), new_info


def _scatter(full: BatchCoverage, part: BatchCoverage, rows: np.ndarray) -> BatchCoverage:
    """``full`` with copies ``rows`` replaced by ``part``'s (every array field both hold)."""
    fields = {}
    for field in dataclasses.fields(full):
        array, fresh = getattr(full, field.name), getattr(part, field.name)
        if isinstance(array, np.ndarray) and isinstance(fresh, np.ndarray):
            fields[field.name] = array.copy()
            fields[field.name][rows] = fresh
    return dataclasses.replace(full, **fields)


def _readonly(array: np.ndarray) -> np.ndarray:
    view = array.view()
    view.setflags(write=False)
    return view


def vector_env(
    scenario: str | Scenario | Callable[[np.random.Generator], Scenario] = "paper1",
    num_envs: int = 64,
    *,
    num_threads: int | None = None,
    autoreset: bool = True,
    **options: Unpack[EnvOptions],
) -> SupplyCoverageVectorEnv:
    """E = ``num_envs`` copies of the environment as one `SupplyCoverageVectorEnv`.

    ``num_threads`` and ``autoreset`` are the vector env's; the other arguments (`EnvOptions`)
    are the ParallelEnv's (`supply_env.envs.parallel.SupplyCoverageParallelEnv`), with the same
    meaning and defaults; the roster is always fixed. Any other keyword raises ``TypeError``
    listing the accepted ones.
    """
    check_kwargs(options, _VECTOR_ENV_PARAMETERS, "vector_env()")
    return SupplyCoverageVectorEnv(
        num_envs=num_envs, num_threads=num_threads, autoreset=autoreset, scenario=scenario, **options
    )


_VECTOR_ENV_PARAMETERS = ("scenario", "num_envs", "num_threads", "autoreset", *VECTOR_ENV_KWARGS[1:])
