"""The shaping of `training.shaping` over the batched env: every copy's rewards and features at once.

`training.shaping` defines the shaped rewards (``ShapedCostReward``: log or one-step log
improvement of the team or neighbourhood cost, and the difference reward) and the centroid
feature (``CentroidFeature``) as wrappers of one ParallelEnv. Here the same numbers are computed
on the arrays of a `supply_env.vector_env` (E copies, N robot slots), for
`training.batched_vec_env.BatchedVecEnv`:

* `neighbourhood_cost_batch` and `centroid_offset_batch` are `training.shaping`'s
  `neighbourhood_cost` and `centroid_offset` with a leading copy axis (the same einsum
  contractions; padding robots and partitions are non-members and add exact zeros; the
  neighbourhood sums are grouped by team size to round as a copy alone does);
* the difference reward's counterfactual teams (robot i of copy e alone standing still) of all
  present robots of all copies are one `evaluate_batch` call on a batch holding copy e's
  scenario once per present robot (`counterfactual_positions`);
* `ShapingVectorEnv` is the vector env with the per-copy quantities the shaping reads added to
  its ``info`` (positions, neighbourhood cost, centroid feature). Because ``info`` is built
  before the same-step autoreset, ``info["final_info"]`` holds them for the state an episode
  ended in, which the ParallelEnv wrappers read before the copy is reset.

`BatchedShaping` keeps the state between steps (the previous log costs, the positions before
the step, the counterfactual batch) and turns a step of the vector env into the shaped rewards
and the extended observations. ``tests/test_batched_vec_env.py`` checks that the two adapters
give the same transitions.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from supply_env.batch_coverage import ScenarioBatch, evaluate_batch
from supply_env.vector import SupplyCoverageVectorEnv

from .shaping import COST_TRANSFORMS, SHAPED_COSTS, CentroidFeature, squash

__all__ = [
    "BatchedShaping",
    "CentroidFeatureVectorEnv",
    "ShapingVectorEnv",
    "centroid_offset_batch",
    "counterfactual_positions",
    "neighbourhood_cost_batch",
]

#: Bound of each centroid feature entry, as `training.shaping.CentroidFeature`'s space.
FEATURE_BOUND = np.float32(np.log1p(1e6))


def neighbourhood_cost_batch(
    cost: np.ndarray, member: np.ndarray, neighbours: np.ndarray, num_robots: np.ndarray
) -> np.ndarray:
    """(E, N) `training.shaping.neighbourhood_cost` of every copy, bit for bit (0 for padding).

    The einsum's sum over neighbours is rounded differently for different lengths, so copies
    are grouped by team size and each group's arrays cut to it: one call per distinct size,
    each summing over the same robots as `neighbourhood_cost` of a copy alone.

    :param cost: (E, M, N) J_i^j; :param member: (E, M, N) bool; :param neighbours:
        (E, M, N, N) bool (robots sharing a Voronoi edge in partition j); :param num_robots:
        (E,) each copy's team size.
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
    """(E, N, 2) `training.shaping.centroid_offset` of every copy (0 without mass).

    :param mass: (E, M, N) m_i^j; :param centroid: (E, M, N, 2); :param member: (E, M, N) bool;
    :param positions: (E, N, 2).
    """
    weights = np.where(member, mass, 0.0)
    total = weights.sum(axis=1)
    offsets = np.einsum("eji,ejik->eik", weights, centroid - positions[:, None])
    safe = np.where(total > 0, total, 1.0)
    return np.where((total > 0)[..., None], offsets / safe[..., None], 0.0)


def counterfactual_positions(before: np.ndarray, after: np.ndarray, copy: np.ndarray, robot: np.ndarray) -> np.ndarray:
    """(K, N, 2) the teams of `training.shaping.counterfactual_costs` for K (copy, robot) pairs.

    Row k is copy ``copy[k]``'s team after the step, with robot ``robot[k]`` back at its
    position before the step.

    :param before, after: (E, N, 2) positions before and after the step; :param copy, robot:
        (K,) int.
    """
    positions = after[copy].copy()
    positions[np.arange(copy.size), robot] = before[copy, robot]
    return positions


class ShapingVectorEnv(SupplyCoverageVectorEnv):
    """`supply_env.vector.SupplyCoverageVectorEnv` whose ``info`` also holds what the shaping reads.

    :param fields: any of ``"positions"`` ((E, N, 2) robot positions), ``"neighbourhood_cost"``
        ((E, N) `neighbourhood_cost_batch`, 0 for absent robots), ``"centroid_feature"``
        ((E, N, 2) the squashed, clipped centroid offset of `training.shaping.CentroidFeature`,
        0 for absent robots).
    :param env_kwargs: the vector env's arguments.

    The fields are in ``info`` after ``reset`` and ``step``, and in ``info["final_info"]`` (the
    state an episode ended in) after an autoreset.
    """

    FIELDS = ("positions", "neighbourhood_cost", "centroid_feature")

    def __init__(self, *, fields: tuple[str, ...] = (), **env_kwargs: Any) -> None:
        unknown = sorted(set(fields) - set(self.FIELDS))
        if unknown:
            raise ValueError(f"fields must be among {self.FIELDS}, got {unknown}")
        self.fields = tuple(fields)
        super().__init__(**env_kwargs)

    def _info(self) -> dict[str, Any]:
        info = super()._info()
        cov, present = self.coverage, info["present"]
        if "positions" in self.fields:
            info["positions"] = self._positions.copy()
        if "neighbourhood_cost" in self.fields:
            team_size = self._episode.num_robots
            info["neighbourhood_cost"] = neighbourhood_cost_batch(cov.cost, cov.member, cov.neighbours, team_size)
        if "centroid_feature" in self.fields:
            step = self._episode.v_max * self._dt  # one step's reach v_max dt of each copy
            offsets = centroid_offset_batch(cov.mass, cov.centroid, cov.member, self._positions)
            bound = float(FEATURE_BOUND)
            values = np.clip(squash(offsets / step[:, None, None]), -bound, bound)
            info["centroid_feature"] = np.where(present[..., None], values, 0.0)
        return info


def with_feature(space: spaces.Box) -> spaces.Box:
    """One robot's observation ``space`` with the centroid feature's entries, as `CentroidFeature`'s."""
    size = CentroidFeature.SIZE
    return spaces.Box(
        low=np.concatenate([space.low, np.full(size, -FEATURE_BOUND, np.float32)]),
        high=np.concatenate([space.high, np.full(size, FEATURE_BOUND, np.float32)]),
        dtype=space.dtype,  # pyright: ignore[reportArgumentType]
    )


class CentroidFeatureVectorEnv(ShapingVectorEnv):
    """A vector env whose observations end with the centroid feature, as `CentroidFeature`'s.

    For evaluating a model trained with ``obs_features: centroid`` on the batched env
    (`training.evaluate.run_episodes`): each robot's observation (E, N, D + 2) is the vector
    env's followed by ``info["centroid_feature"]``, the same float32 numbers the ParallelEnv
    wrapper gives (zeros for absent robots). Rewards are the vector env's own.
    """

    def __init__(self, **env_kwargs: Any) -> None:
        super().__init__(fields=("centroid_feature",), **env_kwargs)
        self.single_observation_space = with_feature(self.single_observation_space)
        e, n, d = self.num_envs, self.num_agents, self.single_observation_space.shape[0]
        low, high = self.single_observation_space.low, self.single_observation_space.high
        self.observation_space = spaces.Box(
            np.broadcast_to(low, (e, n, d)), np.broadcast_to(high, (e, n, d)), dtype=np.float32
        )

    @staticmethod
    def _extend(obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        return np.concatenate([obs, info["centroid_feature"]], axis=-1).astype(np.float32)

    def reset(self, seed: Any = None, options: Any = None) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = super().reset(seed=seed, options=options)
        return self._extend(obs, info), info

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        obs, rewards, terminations, truncations, info = super().step(actions)
        return self._extend(obs, info), rewards, terminations, truncations, info


class BatchedShaping:
    """`training.shaping.ShapedCostReward` and `CentroidFeature` for every copy of a `ShapingVectorEnv`.

    :param venv: the vector env; its ``fields`` must include what the shaping reads
        (`required_fields`).
    :param cost: None (the adapter's own reward) or one of `training.shaping.SHAPED_COSTS`.
    :param transform: one of `training.shaping.COST_TRANSFORMS` (with ``cost``).
    :param eps: floor inside the log (> 0).
    :param centroid: append the centroid feature to the observations.

    Call `reset` with the vector env's reset and `step` with each step's results; they return
    the observations, rewards and final observations the ParallelEnv wrappers would give.
    """

    def __init__(self, venv: ShapingVectorEnv, cost: str | None, transform: str, eps: float, centroid: bool):
        if cost is not None and cost not in SHAPED_COSTS:
            raise ValueError(f"cost must be None or one of {SHAPED_COSTS}, got {cost!r}")
        if cost is not None and transform not in COST_TRANSFORMS:
            raise ValueError(f"transform must be one of {COST_TRANSFORMS}, got {transform!r}")
        if cost == "difference" and transform != "log_delta":
            raise ValueError(f"cost 'difference' needs transform 'log_delta', got {transform!r}")
        if not eps > 0:
            raise ValueError(f"eps must be > 0, got {eps!r}")
        missing = sorted(set(self.required_fields(cost, centroid)) - set(venv.fields))
        if missing:
            raise ValueError(f"venv must be a ShapingVectorEnv with fields {missing}, got fields {venv.fields}")
        self.venv, self.cost, self.transform, self.eps, self.centroid = venv, cost, transform, float(eps), centroid
        self._previous = np.zeros((venv.num_envs, venv.num_agents))  # log cost after the last step
        self._before = np.zeros((venv.num_envs, venv.num_agents, 2))  # positions ("difference")
        self._pairs = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
        self._alone: ScenarioBatch | None = None

    @staticmethod
    def required_fields(cost: str | None, centroid: bool) -> tuple[str, ...]:
        """The `ShapingVectorEnv` fields this shaping reads."""
        fields = {"difference": ("positions",), "neighbourhood": ("neighbourhood_cost",)}.get(cost or "", ())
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
            positions = counterfactual_positions(self._before, final["positions"], copy, robot)
            assert self._alone is not None  # built by _start
            alone = evaluate_batch(self._alone, positions, tau=self.venv.tau, num_threads=self.venv.num_threads)
            team = np.log(final["team_cost"] + self.eps)
            out = np.zeros(acted.shape)
            out[copy, robot] = np.log(alone.total_cost + self.eps) - team[copy]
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
