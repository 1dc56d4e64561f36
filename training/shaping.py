"""Rewards that stay the paper's cost but assign credit, and local observation features (why:
docs/training.md "PPO from scratch").

Costs (eq. 9, J_i^j = 1/2 m_i^j |p_i - c_i^j|^2; arrays ``[j, i]`` as `supply_env.maths.coverage.Coverage`):

* ``"neighbourhood"`` (`neighbourhood_cost_batch`): robot i's own cost plus that of its Voronoi neighbours in each of
  its partitions. Mass pushed onto a neighbour stays in the sum, so shedding does not pay.
* ``"difference"`` (a difference reward, Wolpert & Tumer): the team cost J_{t+1}^{-i} that the
  team would have reached had robot i alone stayed where it was (every other robot making its
  move), `difference_rewards`. Robot i's reward compares the team cost with that: it is the
  part of the team's improvement that robot i's own move made, so the other robots' moves, the
  noise that drowns a robot's credit in the team reward, cancel out of it.

Rewards (`ShapedCostReward`), from a cost C (team J, or the neighbourhood cost):

* ``"log"``: ``-log(C_{t+1} + eps)``, as `training.envs.LogCostReward`;
* ``"log_delta"``: ``log(C_t + eps) - log(C_{t+1} + eps)``, the one-step improvement. It is
  the potential-based shaping of the final log cost: over an episode the rewards sum to
  ``log(C_0 + eps) - log(C_T + eps)``, so (with gamma = 1) maximising the return is
  minimising the final cost, and each step is credited with what it changed.
* with ``"difference"``, ``log(J_{t+1}^{-i} + eps) - log(J_{t+1} + eps)``: how much lower the
  team's log cost is for robot i's move than for standing still (it needs ``"log_delta"``).

Features (`CentroidFeature`), appended after the env's observation:

* ``"centroid"``: the offset from the robot to the mass-weighted mean of its cells' centroids
  (sum_j m_i^j (c_i^j - p_i) / sum_j m_i^j), in units of one step's reach v_max dt, squashed
  to ``o log(1 + |o|) / |o|`` (linear below one step, logarithmic far away), 2 entries. It is
  computed from the robot's own cells only, like the observation's per-demand centroids.

Every formula is written once, over a leading copy axis E: the ParallelEnv wrappers call
`ShapingFields` on their env's one-copy engine, `BatchedShaping` reads what it puts in a vector
env's ``info``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils import BaseParallelWrapper

from supply_env.maths.coverage import ScenarioBatch, evaluate_batch

SHAPED_TRANSFORMS = ("log", "log_delta")
"""The values of `training.config.COST_TRANSFORMS` that `ShapedCostReward` applies to a shaped cost."""

SHAPED_COSTS = ("team", "neighbourhood", "difference")
"""Costs of `ShapedCostReward` (module docstring)."""

FEATURE_SIZE = 2
"""Entries of the centroid feature."""

FEATURE_BOUND = np.float32(np.log1p(1e6))
"""Bound of each centroid feature entry (no physical offset reaches 1e6 steps)."""


# --- the formulas, over a leading copy axis -------------------------------------------------
def neighbourhood_cost_batch(
    cost: np.ndarray, member: np.ndarray, neighbours: np.ndarray, num_robots: np.ndarray
) -> np.ndarray:
    """(E, N) cost of each robot's Voronoi neighbourhood: sum over its partitions j of
    J_i^j + sum over neighbours l of i in partition j of J_l^j (0 for padding).

    The einsum's sum over neighbours is rounded differently for different lengths, so copies
    are grouped by team size and each group's arrays cut to it: one call per distinct size,
    each summing over the team's robots only, so a copy's values do not depend on the others.

    :param cost: (E, M, N) J_i^j (0 for non-members); :param member: (E, M, N) bool;
    :param neighbours: (E, M, N, N) bool (robots sharing a Voronoi edge in partition j);
    :param num_robots: (E,) each copy's team size.
    """
    out = np.zeros((cost.shape[0], cost.shape[2]))
    for n in np.unique(num_robots):
        rows = np.flatnonzero(num_robots == n)
        part = np.where(member[rows, :, :n], cost[rows, :, :n], 0.0)
        around = np.einsum("ejil,ejl->eji", neighbours[rows, :, :n, :n].astype(np.float64), part)
        out[rows, :n] = np.where(member[rows, :, :n], part + around, 0.0).sum(axis=1)
    return out


def centroid_offset_batch(
    mass: np.ndarray, centroid: np.ndarray, member: np.ndarray, positions: np.ndarray
) -> np.ndarray:
    """(E, N, 2) mass-weighted mean of c_i^j - p_i over robot i's partitions (0 without mass).

    :param mass: (E, M, N) m_i^j; :param centroid: (E, M, N, 2); :param member: (E, M, N) bool;
    :param positions: (E, N, 2).
    """
    weights = np.where(member, mass, 0.0)
    total = weights.sum(axis=1)
    offsets = np.einsum("eji,ejik->eik", weights, centroid - positions[:, None])
    safe = np.where(total > 0, total, 1.0)
    return np.where((total > 0)[..., None], offsets / safe[..., None], 0.0)


def squash(offsets: np.ndarray) -> np.ndarray:
    """``o log(1 + |o|) / |o|`` row-wise: about ``o`` for |o| << 1, logarithmic for large |o|."""
    norm = np.linalg.norm(offsets, axis=-1, keepdims=True)
    factor = np.where(norm > 0, np.log1p(norm) / np.where(norm > 0, norm, 1.0), 1.0)
    return offsets * factor


def difference_rewards(
    alone: ScenarioBatch, before: np.ndarray, after: np.ndarray, pairs: tuple, team_cost: np.ndarray, eps: float, **kw
) -> np.ndarray:
    """(K,) ``log(J^{-i} + eps) - log(J + eps)`` of K (copy e, robot i) ``pairs``: J^{-i} is the team
    cost of copy e's team after the step with robot i alone back at its position before it.

    All K counterfactual teams are one compiled call (`evaluate_batch` on ``alone``, copy e's
    scenario once per pair), each bit for bit the `coverage.evaluate` of its positions, so a
    robot that did not move gets exactly 0.

    :param before, after: (E, N, 2) positions before and after the step; :param pairs: (copy,
        robot), two (K,) int arrays; :param team_cost: (E,) J; ``kw``: `evaluate_batch`'s.
    """
    copy, robot = pairs
    positions = after[copy].copy()
    positions[np.arange(copy.size), robot] = before[copy, robot]
    alone_cost = evaluate_batch(alone, positions, **kw).total_cost
    return np.log(alone_cost + eps) - np.log(team_cost + eps)[copy]


def with_feature(space: spaces.Box) -> spaces.Box:
    """One robot's observation ``space`` with the centroid feature's entries appended."""
    return spaces.Box(
        low=np.concatenate([space.low, np.full(FEATURE_SIZE, -FEATURE_BOUND, np.float32)]),
        high=np.concatenate([space.high, np.full(FEATURE_SIZE, FEATURE_BOUND, np.float32)]),
        dtype=space.dtype,  # pyright: ignore[reportArgumentType]
    )


# --- one ParallelEnv ------------------------------------------------------------------------
class ShapedCostReward(BaseParallelWrapper):
    """Reward from the team cost J, the neighbourhood cost or the difference reward (module doc).

    :param env: a supply_env ParallelEnv (or a wrapper of one); its own reward is ignored.
    :param cost: ``"team"`` (J from ``info``), ``"neighbourhood"`` (`neighbourhood_cost_batch`) or
        ``"difference"`` (`difference_rewards`; transform ``"log_delta"`` only).
    :param transform: one of `SHAPED_TRANSFORMS`.
    :param eps: floor inside the log (> 0).

    Absent robots of a fixed roster get reward 0. ``info`` is unchanged. The rewards are a
    `BatchedShaping` of the env's one-copy engine, whose ``info_hook`` this sets.
    """

    def __init__(self, env: Any, cost: str, transform: str, eps: float):
        super().__init__(env)
        if cost not in SHAPED_COSTS:
            raise ValueError(f"cost must be one of {SHAPED_COSTS}, got {cost!r}")
        self._base: Any = self.env.unwrapped  # the supply_env ParallelEnv
        engine = self._base.engine  # its one-copy vector env
        if engine.info_hook is not None:
            raise ValueError(f"env's engine must have no info_hook (this wrapper sets it), got {engine.info_hook!r}")
        self._fields = ShapingFields(BatchedShaping.required_fields(cost, False, engine.delivery is not None))
        engine.info_hook = self._fields
        self._shaping = BatchedShaping(engine, cost, transform, eps, centroid=False)

    def _engine_info(self) -> dict[str, Any]:
        """What the engine's ``info`` holds for the shaping (the ParallelEnv does not pass it on)."""
        engine = self._base.engine
        return {"team_cost": engine.coverage.total_cost, "present": engine.present, **self._fields.last}

    def reset(self, seed: int | None = None, options: dict | None = None):
        observations, infos = self.env.reset(seed=seed, options=options)
        self._shaping.reset(np.zeros(0), self._engine_info())  # no observations: rewards only
        return observations, infos

    def step(self, actions):
        acted = self._base.engine.present
        observations, _, terminations, truncations, infos = self.env.step(actions)
        _, rewards, _ = self._shaping.step(np.zeros(0), np.zeros(acted.shape), self._engine_info(), acted)
        values = dict(zip(self._base.present_agents, rewards[0].tolist()))
        return observations, {a: values.get(a, 0.0) for a in terminations}, terminations, truncations, infos


class CentroidFeature(BaseParallelWrapper):
    """Append the centroid feature (module docstring, `ShapingFields`) to each observation.

    Absent robots (fixed roster: an all-zero observation) get zeros. The observation space
    grows by `FEATURE_SIZE` entries, bounded by `FEATURE_BOUND` in each.
    """

    def __init__(self, env: Any):
        super().__init__(env)
        self._space = with_feature(env.observation_space(env.possible_agents[0]))

    def observation_space(self, agent: str) -> spaces.Box:
        return self._space

    def _features(self) -> dict[str, np.ndarray]:
        base: Any = self.env.unwrapped  # the supply_env ParallelEnv (its engine's coverage)
        values = ShapingFields(("centroid_feature",))(base.engine)["centroid_feature"][0]
        return {a: values[i] for i, a in enumerate(base.present_agents)}

    def _extend(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        features = self._features()
        zeros = np.zeros(FEATURE_SIZE)
        return {
            a: np.concatenate([obs, features.get(a, zeros)]).astype(self._space.dtype)
            for a, obs in observations.items()
        }

    def reset(self, seed: int | None = None, options: dict | None = None):
        observations, infos = self.env.reset(seed=seed, options=options)
        return self._extend(observations), infos

    def step(self, actions):
        observations, rewards, terminations, truncations, infos = self.env.step(actions)
        return self._extend(observations), rewards, terminations, truncations, infos


# --- every copy of a vector env -------------------------------------------------------------
class ShapingFields:
    """The vector env's ``info_hook`` for the shaping: the per-copy quantities it reads.

    :param fields: any of ``"positions"`` ((E, N, 2) robot positions), ``"neighbourhood_cost"``
        ((E, N) `neighbourhood_cost_batch`, 0 for absent robots), ``"centroid_feature"``
        ((E, N, 2) `centroid_offset_batch` / (v_max dt), `squash`ed, clipped to `FEATURE_BOUND`,
        0 for absent robots), ``"scenarios"`` (a `ScenarioBatch` snapshot of the copies'
        scenarios: with delivery, what remains).

    Set as ``venv.info_hook``, the fields are in ``info`` after ``reset`` and ``step``, and in
    ``info["final_info"]`` (the state an episode ended in) after an autoreset. ``last`` holds the
    latest call's fields.
    """

    FIELDS = ("positions", "neighbourhood_cost", "centroid_feature", "scenarios")

    def __init__(self, fields: tuple[str, ...] = ()) -> None:
        unknown = sorted(set(fields) - set(self.FIELDS))
        if unknown:
            raise ValueError(f"fields must be among {self.FIELDS}, got {unknown}")
        self.fields = tuple(fields)
        self.last: dict[str, Any] = {}

    def __call__(self, venv: Any) -> dict[str, Any]:
        cov, present = venv.coverage, venv.present
        out: dict[str, Any] = {}
        if "positions" in self.fields:
            out["positions"] = np.array(venv.positions)
        if "scenarios" in self.fields:  # a copy: delivery and autoresets change the env's batch in place
            out["scenarios"] = venv.scenario_batch.take(np.arange(venv.num_envs))
        if "neighbourhood_cost" in self.fields:
            out["neighbourhood_cost"] = neighbourhood_cost_batch(
                cov.cost, cov.member, cov.neighbours, present.sum(axis=1)
            )
        if "centroid_feature" in self.fields:
            offsets = centroid_offset_batch(cov.mass, cov.centroid, cov.member, np.asarray(venv.positions))
            step = (venv.v_max * venv.dt)[:, None, None]  # one step's reach v_max dt of each copy
            values = np.clip(squash(offsets / step), -float(FEATURE_BOUND), float(FEATURE_BOUND))
            out["centroid_feature"] = np.where(present[..., None], values, 0.0)
        self.last = out
        return out


def shaping_vector_env(fields: tuple[str, ...] = (), **env_kwargs: Any) -> Any:
    """A `supply_env.vector_env` (``env_kwargs``) whose ``info`` holds the `ShapingFields` ``fields``."""
    from supply_env.envs.vector import vector_env

    venv = vector_env(**env_kwargs)
    venv.info_hook = ShapingFields(fields)
    return venv


class CentroidFeatureVectorEnv:
    """A vector env whose observations end with the centroid feature, as `CentroidFeature`'s.

    Wraps a `supply_env.vector_env` (composition: every attribute but the observations and
    their spaces is the vector env's): each robot's observation (E, N, D + 2) is the vector
    env's followed by ``info["centroid_feature"]``, the same float32 numbers the ParallelEnv
    wrapper gives (zeros for absent robots). Rewards are the vector env's own. For evaluating
    a model trained with ``obs_features: centroid`` (`training.evaluate.run_episodes`).
    """

    def __init__(self, **env_kwargs: Any) -> None:
        self.venv = shaping_vector_env(("centroid_feature",), **env_kwargs)
        self._shaping = BatchedShaping(self.venv, None, "log", 1.0, centroid=True)  # the feature only
        self.single_observation_space = self._shaping.observation_space(self.venv.single_observation_space)
        e, n, d = self.venv.num_envs, self.venv.num_agents, self.single_observation_space.shape[0]
        low, high = self.single_observation_space.low, self.single_observation_space.high
        self.observation_space = spaces.Box(
            np.broadcast_to(low, (e, n, d)), np.broadcast_to(high, (e, n, d)), dtype=np.float32
        )

    def __getattr__(self, name: str) -> Any:
        if name == "venv":  # not set yet (unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.venv, name)

    def reset(self, seed: Any = None, options: Any = None) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.venv.reset(seed=seed, options=options)
        return self._shaping.reset(obs, info), info

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        obs, rewards, terminations, truncations, info = self.venv.step(actions)
        obs = self._shaping.step(obs, rewards, info, self.venv.present)[0]
        return obs, rewards, terminations, truncations, info

    def close(self) -> None:
        self.venv.close()


class BatchedShaping:
    """`training.shaping.ShapedCostReward` and `CentroidFeature` for every copy of a vector env.

    :param venv: the vector env; its ``info_hook`` must be `ShapingFields` with what the
        shaping reads (`required_fields`; `shaping_vector_env`).
    :param cost: None (the adapter's own reward) or one of `SHAPED_COSTS`.
    :param transform: one of `SHAPED_TRANSFORMS` (with ``cost``).
    :param eps: floor inside the log (> 0).
    :param centroid: append the centroid feature to the observations.

    Call `reset` with the vector env's reset and `step` with each step's results; they return
    the observations, rewards and final observations the ParallelEnv wrappers would give.
    """

    def __init__(self, venv: Any, cost: str | None, transform: str, eps: float, centroid: bool):
        if cost is not None and cost not in SHAPED_COSTS:
            raise ValueError(f"cost must be None or one of {SHAPED_COSTS}, got {cost!r}")
        if cost is not None and transform not in SHAPED_TRANSFORMS:
            raise ValueError(f"transform must be one of {SHAPED_TRANSFORMS}, got {transform!r}")
        if cost == "difference" and transform != "log_delta":
            raise ValueError(f"cost 'difference' needs transform 'log_delta', got {transform!r}")
        if not eps > 0:
            raise ValueError(f"eps must be > 0, got {eps!r}")
        required = self.required_fields(cost, centroid, delivery=venv.delivery is not None)
        hook = getattr(venv, "info_hook", None)
        held = hook.fields if isinstance(hook, ShapingFields) else ()
        missing = sorted(set(required) - set(held))
        if missing:
            raise ValueError(f"venv must be a shaping_vector_env with fields {missing}, got {held}")
        self.venv, self.cost, self.transform, self.eps, self.centroid = venv, cost, transform, float(eps), centroid
        self._previous = np.zeros((venv.num_envs, venv.num_agents))  # log cost after the last step
        self._before = np.zeros((venv.num_envs, venv.num_agents, 2))  # positions ("difference")
        self._pairs = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
        self._alone: ScenarioBatch | None = None

    @staticmethod
    def required_fields(cost: str | None, centroid: bool, delivery: bool = False) -> tuple[str, ...]:
        """The `ShapingFields` this shaping reads (``delivery``: the vector env hands over supply,
        so the difference reward's counterfactual teams need each step's scenarios)."""
        difference = ("positions", "scenarios") if delivery else ("positions",)
        fields = {"difference": difference, "neighbourhood": ("neighbourhood_cost",)}.get(cost or "", ())
        return fields + (("centroid_feature",) if centroid else ())

    def observation_space(self, space: spaces.Box) -> spaces.Box:
        """``space`` (one robot's) with the centroid feature's entries, as `CentroidFeature`'s."""
        return with_feature(space) if self.centroid else space

    def reset(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """The first observations (E, N, D'); starts every copy's reward state."""
        self._start(info, np.ones(self.venv.num_envs, dtype=bool))
        return self._extend(obs, info)

    def step(
        self, obs: np.ndarray, rewards: np.ndarray, info: dict[str, Any], acted: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """``(obs, rewards, final_obs)`` of a step of the vector env.

        :param obs, rewards, info: what ``venv.step`` returned; :param acted: (E, N) the slots
            that were present before the step. ``final_obs`` is None when no copy ended.
        """
        ended = np.asarray(info.get("_final_obs", np.zeros(self.venv.num_envs, dtype=bool)))
        final = info["final_info"] if np.any(ended) else info  # the step's end, before any reset
        if self.cost is not None:
            rewards = np.where(acted, self._rewards(final, acted), 0.0)
        self._start(info, ended)
        final_obs = self._extend(info["final_obs"], final) if np.any(ended) else None
        return self._extend(obs, info), rewards, final_obs

    # --- internals ---------------------------------------------------------------------------
    def _log_costs(self, info: dict[str, Any]) -> np.ndarray:
        """(E, N) log(C + eps) of `ShapedCostReward`'s cost C (team or neighbourhood)."""
        if self.cost == "team":
            team = np.log(info["team_cost"] + self.eps)
            return np.broadcast_to(team[:, None], self._previous.shape)
        return np.log(info["neighbourhood_cost"] + self.eps)

    def _rewards(self, final: dict[str, Any], acted: np.ndarray) -> np.ndarray:
        if self.cost == "difference":
            copy, robot = self._pairs
            if "scenarios" in final:  # delivery: the supplies after this step's handover, as J's
                self._alone = final["scenarios"].take(copy)
            assert self._alone is not None  # built by _start
            out = np.zeros(acted.shape)
            kw = {"tau": self.venv.tau, "num_threads": self.venv.num_threads}
            out[copy, robot] = difference_rewards(
                self._alone, self._before, final["positions"], self._pairs, final["team_cost"], self.eps, **kw
            )
            return out
        now = self._log_costs(final)
        return -now if self.transform == "log" else self._previous - now

    def _start(self, info: dict[str, Any], copies: np.ndarray) -> None:
        """Reward state after the step (or reset); ``copies`` (E,) bool began a new episode."""
        if self.cost == "difference":
            self._before = info["positions"].copy()
            if np.any(copies):  # new teams: the counterfactual batch, copy e once per robot
                copy, robot = np.nonzero(info["present"])
                self._pairs = (copy, robot)
                self._alone = self.venv.scenario_batch.take(copy)
        elif self.cost is not None:
            self._previous = self._log_costs(info).copy()

    def _extend(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        if not self.centroid:
            return obs
        return np.concatenate([obs, info["centroid_feature"]], axis=-1).astype(obs.dtype)
