"""Rewards that stay the paper's cost but assign credit, and local observation features.

Two things a learner from scratch lacks on paper scenario 1 (ppo.yml): *credit* -- with the
team cost as every robot's reward, one robot's good move is drowned by fourteen others', and
with its own cost a robot profits from pushing its cell's mass onto its neighbours -- and a
*direction* -- the observation holds each cell's centroid and log-mass separately, so the
mass-weighted direction that lowers the robot's cost is a nonlinear function of it.

Costs (eq. 9, J_i^j = 1/2 m_i^j |p_i - c_i^j|^2; arrays ``[j, i]`` as `supply_env.coverage.Coverage`):

* ``neighbourhood_cost``: robot i's own cost plus that of its Voronoi neighbours in each of
  its partitions. Mass pushed onto a neighbour stays in the sum, so shedding does not pay.
* ``"difference"`` (a difference reward, Wolpert & Tumer): the team cost J_{t+1}^{-i} that the
  team would have reached had robot i alone stayed where it was (every other robot making its
  move), `counterfactual_costs`. Robot i's reward compares the team cost with that: it is the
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
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils import BaseParallelWrapper

from supply_env.batch_coverage import ScenarioBatch, evaluate_batch

from .config import OBS_FEATURES  # values of obs_features: the env's layout, or CentroidFeature appended

__all__ = [
    "SHAPED_TRANSFORMS",
    "OBS_FEATURES",
    "CentroidFeature",
    "ShapedCostReward",
    "centroid_offset",
    "counterfactual_costs",
    "neighbourhood_cost",
    "squash",
]

SHAPED_TRANSFORMS = ("log", "log_delta")
"""The values of `training.config.COST_TRANSFORMS` that `ShapedCostReward` applies to a shaped cost."""

SHAPED_COSTS = ("team", "neighbourhood", "difference")
"""Costs of `ShapedCostReward` (module docstring)."""


def neighbourhood_cost(cost: np.ndarray, member: np.ndarray, neighbours: np.ndarray) -> np.ndarray:
    """(N,) cost of each robot's Voronoi neighbourhood: sum over its partitions j of
    J_i^j + sum over neighbours l of i in partition j of J_l^j.

    :param cost: (M, N) J_i^j (0 for non-members).
    :param member: (M, N) bool.
    :param neighbours: (M, N, N) bool, robots sharing a Voronoi edge in partition j.
    """
    cost = np.where(member, cost, 0.0)
    around = np.einsum("jil,jl->ji", neighbours.astype(np.float64), cost)
    return np.where(member, cost + around, 0.0).sum(axis=0)


def centroid_offset(mass: np.ndarray, centroid: np.ndarray, member: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """(N, 2) mass-weighted mean of c_i^j - p_i over robot i's partitions (0 without mass).

    :param mass: (M, N) m_i^j; :param centroid: (M, N, 2); :param member: (M, N) bool;
    :param positions: (N, 2).
    """
    weights = np.where(member, mass, 0.0)
    total = weights.sum(axis=0)
    offsets = np.einsum("ji,jik->ik", weights, centroid - positions[None])
    safe = np.where(total > 0, total, 1.0)
    return np.where((total > 0)[:, None], offsets / safe[:, None], 0.0)


def counterfactual_costs(batch: ScenarioBatch, before: np.ndarray, after: np.ndarray, tau: float | None) -> np.ndarray:
    """(N,) team cost J had robot i alone stayed at ``before[i]`` while the others moved to ``after``.

    All N counterfactual teams are evaluated in one compiled call (`evaluate_batch` on
    ``batch``, N copies of the episode's scenario), each bit for bit the `coverage.evaluate` of
    its positions, so a robot that did not move gets exactly the team cost of ``after``.

    :param batch: `ScenarioBatch` of N copies of the scenario; :param before, after: (N, 2)
    positions before and after the step; :param tau: the env's quadrature accuracy.
    """
    n = before.shape[0]
    positions = np.broadcast_to(after, (n, n, 2)).copy()
    positions[np.arange(n), np.arange(n)] = before
    return evaluate_batch(batch, positions, tau=tau, num_threads=1).total_cost


def squash(offsets: np.ndarray) -> np.ndarray:
    """``o log(1 + |o|) / |o|`` row-wise: about ``o`` for |o| << 1, logarithmic for large |o|."""
    norm = np.linalg.norm(offsets, axis=-1, keepdims=True)
    factor = np.where(norm > 0, np.log1p(norm) / np.where(norm > 0, norm, 1.0), 1.0)
    return offsets * factor


def _present_flags(infos: dict[str, dict]) -> dict[str, bool]:
    return {a: bool(info.get("present", True)) for a, info in infos.items()}


class ShapedCostReward(BaseParallelWrapper):
    """Reward from the team cost J, the neighbourhood cost or the difference reward (module doc).

    :param env: a supply_env ParallelEnv (or a wrapper of one); its own reward is ignored.
    :param cost: ``"team"`` (J from ``info``), ``"neighbourhood"`` (`neighbourhood_cost`) or
        ``"difference"`` (`counterfactual_costs`; transform ``"log_delta"`` only).
    :param transform: one of `SHAPED_TRANSFORMS`.
    :param eps: floor inside the log (> 0).

    Absent robots of a fixed roster get reward 0. ``info`` is unchanged.
    """

    def __init__(self, env: Any, cost: str, transform: str, eps: float):
        super().__init__(env)
        if cost not in SHAPED_COSTS:
            raise ValueError(f"cost must be one of {SHAPED_COSTS}, got {cost!r}")
        if transform not in SHAPED_TRANSFORMS:
            raise ValueError(f"transform must be one of {SHAPED_TRANSFORMS}, got {transform!r}")
        if cost == "difference" and transform != "log_delta":
            raise ValueError(f"cost 'difference' needs transform 'log_delta', got {transform!r}")
        if not eps > 0:
            raise ValueError(f"eps must be > 0, got {eps!r}")
        self.cost, self.transform, self.eps = cost, transform, float(eps)
        self._previous: dict[str, float] = {}
        self._positions = np.zeros((0, 2))  # before the step ("difference")
        self._batch: ScenarioBatch | None = None

    def _log_costs(self, infos: dict[str, dict]) -> dict[str, float]:
        base: Any = self.env.unwrapped  # the supply_env ParallelEnv (its coverage, positions)
        if self.cost == "team":
            team = next(iter(infos.values()))["team_cost"]
            return {a: float(np.log(team + self.eps)) for a in base.present_agents}
        cov = base.coverage
        values = neighbourhood_cost(cov.cost, cov.member, cov.neighbours)
        return {a: float(np.log(values[i] + self.eps)) for i, a in enumerate(base.present_agents)}

    def _difference(self, infos: dict[str, dict]) -> dict[str, float]:
        """log(J^{-i} + eps) - log(J + eps) per present robot (the step's difference rewards)."""
        base: Any = self.env.unwrapped
        scenario = base.scenario
        if self._batch is None or self._batch.scenarios[0] is not scenario:
            self._batch = ScenarioBatch([scenario] * scenario.num_robots)
        alone = counterfactual_costs(self._batch, self._positions, np.asarray(base.positions), base.tau)
        team = np.log(next(iter(infos.values()))["team_cost"] + self.eps)
        return {a: float(np.log(alone[i] + self.eps) - team) for i, a in enumerate(base.present_agents)}

    def reset(self, seed: int | None = None, options: dict | None = None):
        observations, infos = self.env.reset(seed=seed, options=options)
        if self.cost == "difference":
            base: Any = self.env.unwrapped  # the supply_env ParallelEnv (its positions)
            self._positions = np.array(base.positions)
        else:
            self._previous = self._log_costs(infos)
        return observations, infos

    def step(self, actions):
        observations, _, terminations, truncations, infos = self.env.step(actions)
        if self.cost == "difference":
            gains = self._difference(infos) if infos else {}
            base: Any = self.env.unwrapped
            self._positions = np.array(base.positions)
            present = _present_flags(infos)
            rewards = {a: gains.get(a, 0.0) if present.get(a, True) else 0.0 for a in terminations}
            return observations, rewards, terminations, truncations, infos
        now = self._log_costs(infos)
        present = _present_flags(infos)
        rewards = {}
        for agent in terminations:
            if not present.get(agent, True) or agent not in now:
                rewards[agent] = 0.0
            elif self.transform == "log":
                rewards[agent] = -now[agent]
            else:
                rewards[agent] = self._previous[agent] - now[agent]
        self._previous = now
        return observations, rewards, terminations, truncations, infos


class CentroidFeature(BaseParallelWrapper):
    """Append the squashed mass-weighted centroid offset (module docstring) to each observation.

    Absent robots (fixed roster: an all-zero observation) get zeros. The observation space
    grows by 2 entries, bounded by ``log(1 + 1e6)`` in each (no physical offset reaches 1e6 steps).
    """

    SIZE = 2

    def __init__(self, env: Any):
        super().__init__(env)
        base_space = env.observation_space(env.possible_agents[0])
        bound = np.float32(np.log1p(1e6))
        self._space = spaces.Box(
            low=np.concatenate([base_space.low, np.full(self.SIZE, -bound, np.float32)]),
            high=np.concatenate([base_space.high, np.full(self.SIZE, bound, np.float32)]),
            dtype=base_space.dtype,
        )

    def observation_space(self, agent: str) -> spaces.Box:
        return self._space

    def _features(self) -> dict[str, np.ndarray]:
        base: Any = self.env.unwrapped  # the supply_env ParallelEnv (its coverage, positions)
        cov, scenario = base.coverage, base.scenario
        step = float(scenario.v_max) * float(scenario.dt)
        values = squash(centroid_offset(cov.mass, cov.centroid, cov.member, np.asarray(base.positions)) / step)
        bound = float(self._space.high[-1])
        return {a: np.clip(values[i], -bound, bound) for i, a in enumerate(base.present_agents)}

    def _extend(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        features = self._features()
        zeros = np.zeros(self.SIZE)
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
