"""The batched env (`supply_env.vector_env`) as a stable-baselines3 VecEnv, parameter sharing.

The same contract as `training.vec_env.ParallelEnvVecEnv` (read its module docstring), over
one `SupplyCoverageVectorEnv` instead of a list of ParallelEnvs: every robot slot of every copy
is one SB3 sub-environment (slot ``c * N + i`` is robot ``i`` of copy ``c``), ``seed(s)``
seeds copy ``c`` with ``s + c`` at the next ``reset()``, a truncated slot gets
``info["TimeLimit.truncated"]`` and ``info["terminal_observation"]`` (the vector env's
``final_obs``) so SB3 bootstraps, and SB3's ``info["episode"]`` is written for present slots.

Absent robots (the fixed roster's slots that are not in this episode's team) are padding:
their observation is all zeros and their reward 0 (the vector env's), their actions are
ignored, and ``active`` / ``transition_active`` mark them, so that
`training.vec_env.MaskedRolloutBuffer` and `training.vec_env.MaskedVecNormalize` leave them
out of learning exactly as they do for ParallelEnvVecEnv's padding. (The class derives from
ParallelEnvVecEnv only so that `training.vec_env.active_masks` finds those masks; it shares
no code with it.)

When a copy's episode ends, the vector env has already reset it (same-step autoreset): all
its slots report ``done``; the present ones carry the final observation.

``cost_transform="log"`` is `training.envs.LogCostReward` over the batch (``-log(cost + eps)``
for present slots); the shaped rewards and the centroid feature of `training.shaping` (rewards
"neighbourhood" and "difference", ``cost_transform="log_delta"``, ``obs_features="centroid"``)
are `training.shaping.BatchedShaping` over the batch. So `make_batched_vec_env` gives
the transitions `ParallelEnvVecEnv` over `training.envs.env_factories` gives for the same
arguments (fixed roster; ``tests/test_batched_vec_env.py``). `supply-env train` uses it by
default (``--vec-env``).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from supply_env.envs.vector import SupplyCoverageVectorEnv, vector_env

from .config import OBS_FEATURES, TRAINING_REWARDS, ConfigError
from .envs import batched_unsupported, vector_kwargs
from .shaping import BatchedShaping, shaping_vector_env
from .vec_env import ParallelEnvVecEnv, slot_seeds

__all__ = ["BatchedVecEnv", "batched_unsupported", "make_batched_vec_env"]

ADAPTER_TRANSFORMS = ("none", "log")
"""The values of `training.config.COST_TRANSFORMS` that `BatchedVecEnv` applies to the env's own
reward (the shaped costs and "log_delta" are a `BatchedShaping`)."""


def make_batched_vec_env(
    num_copies: int,
    scenario: str,
    max_cycles: int,
    reward: Any = "team",
    env_kwargs: dict | None = None,
    cost_transform: str = "none",
    log_eps: float = 1e-5,
    obs_features: str = "none",
) -> BatchedVecEnv:
    """`BatchedVecEnv` of ``num_copies`` copies, with `training.envs.env_factories`' arguments.

    The rewards and features of `training.shaping` that `training.envs.make_parallel_env`
    wraps around each ParallelEnv (rewards "neighbourhood" and "difference", cost_transform
    "log_delta", obs_features "centroid") are a `training.shaping.BatchedShaping`.
    """
    reason = batched_unsupported(scenario, env_kwargs)
    if reason is not None:
        raise ConfigError(f"TrainConfig.vec_env='batched': {reason}")
    if obs_features not in OBS_FEATURES:
        raise ConfigError(f"TrainConfig.obs_features must be one of {OBS_FEATURES}, got {obs_features!r}")
    kwargs = vector_kwargs(env_kwargs)
    if cost_transform == "log" and kwargs.get("reward_transform", "none") != "none":
        raise ConfigError(
            "TrainConfig.cost_transform='log' needs the env's raw cost, got env_kwargs "
            f"reward_transform={kwargs['reward_transform']!r}"
        )
    shaped_cost = None
    if reward in TRAINING_REWARDS or cost_transform == "log_delta":  # as make_parallel_env
        shaped_cost, reward = reward, "team"
    centroid = obs_features == "centroid"
    env_args: dict[str, Any] = dict(scenario=scenario, max_cycles=max_cycles, reward=reward, **kwargs)
    if shaped_cost is None and not centroid:
        return BatchedVecEnv(
            vector_env(num_envs=num_copies, **env_args), cost_transform=cost_transform, log_eps=log_eps
        )
    fields = BatchedShaping.required_fields(shaped_cost, centroid)
    venv = shaping_vector_env(fields, num_envs=num_copies, **env_args)
    try:
        shaping = BatchedShaping(venv, shaped_cost, cost_transform, log_eps, centroid)
    except ValueError as exc:
        raise ConfigError(f"TrainConfig: {exc}") from None
    # the shaped cost replaces the env's reward (LogCostReward applies to the env's reward only)
    return BatchedVecEnv(
        venv, cost_transform="none" if shaped_cost else cost_transform, log_eps=log_eps, shaping=shaping
    )


class BatchedVecEnv(ParallelEnvVecEnv):
    """One SB3 sub-environment per robot slot of a `SupplyCoverageVectorEnv`.

    :param venv: the vector env (its ``num_envs`` copies x ``num_agents`` slots become
        ``num_envs`` of this VecEnv).
    :param cost_transform: ``"none"`` (the env's reward) or ``"log"`` (``-log(cost + log_eps)``
        of the env's raw cost ``-reward``, as `training.envs.LogCostReward`).
    :param log_eps: ``eps`` of the log.
    :param shaping: a `training.shaping.BatchedShaping` of ``venv`` (shaped rewards,
        observation features), applied after ``cost_transform``; None for none.

    Attributes beyond the SB3 ``VecEnv`` API: ``active`` (slots whose current observation is
    a present robot), ``transition_active`` (slots that acted in the last step), ``venv``,
    ``agent_ids``, ``agents_per_env``.
    """

    def __init__(  # noqa: D107
        self,
        venv: SupplyCoverageVectorEnv,
        cost_transform: str = "none",
        log_eps: float = 1e-5,
        shaping: BatchedShaping | None = None,
    ):
        if not isinstance(venv, SupplyCoverageVectorEnv):
            raise TypeError(f"venv must be a SupplyCoverageVectorEnv, got {type(venv).__name__}")
        if cost_transform not in ADAPTER_TRANSFORMS:
            raise ConfigError(f"TrainConfig.cost_transform must be 'none' or 'log', got {cost_transform!r}")
        if not log_eps > 0:
            raise ConfigError(f"TrainConfig.log_eps must be > 0, got {log_eps!r}")
        if shaping is not None and shaping.venv is not venv:
            raise ValueError("shaping must be a BatchedShaping of the same venv")
        self.cost_transform = cost_transform
        self.log_eps = float(log_eps)
        self.shaping = shaping
        self.venv = venv
        self.agent_ids = list(venv.possible_agents)
        self.agents_per_env = venv.num_agents
        self.num_copies = venv.num_envs
        num_envs = self.num_copies * self.agents_per_env
        obs_space = (
            venv.single_observation_space
            if shaping is None
            else shaping.observation_space(venv.single_observation_space)
        )
        VecEnv.__init__(self, num_envs, obs_space, venv.single_action_space)
        self.active = np.zeros(num_envs, dtype=bool)
        self.transition_active = np.zeros(num_envs, dtype=bool)
        self._episode_return = np.zeros(num_envs, dtype=np.float64)
        self._episode_length = np.zeros(num_envs, dtype=np.int64)
        self._t0 = time.time()
        self._actions: np.ndarray | None = None

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed copy ``c`` with ``seed + c`` at the next ``reset()`` (returned per slot)."""
        self._seeds = slot_seeds(seed, self.num_envs, self.agents_per_env)
        return self._seeds

    def reset(self) -> np.ndarray:
        seeds = [self._seeds[c * self.agents_per_env] for c in range(self.num_copies)]
        obs, info = self.venv.reset(seed=seeds)
        if self.shaping is not None:
            obs = self.shaping.reset(obs, info)
        self._reset_seeds()
        self._reset_options()
        self.active = info["present"].reshape(-1).copy()
        self.transition_active[:] = False
        self._episode_return[:] = 0.0
        self._episode_length[:] = 0
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs.reshape(self.num_envs, -1)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() called without a pending step_async(actions)")
        actions = self._actions.reshape(self.num_copies, self.agents_per_env, 2).astype(np.float64)
        self._actions = None
        self.transition_active = self.active.copy()
        obs, rewards, terms, truncs, info = self.venv.step(actions)
        if self.cost_transform == "log":  # LogCostReward; absent slots keep their reward 0
            present = self.transition_active.reshape(rewards.shape)
            rewards = np.where(present, -np.log(np.maximum(-rewards, 0.0) + self.log_eps), 0.0)
        final_obs = info.get("final_obs")
        if self.shaping is not None:
            acted_before = self.transition_active.reshape(rewards.shape)
            obs, rewards, final_obs = self.shaping.step(obs, rewards, info, acted_before)
        flat_rewards = rewards.reshape(-1).astype(np.float32)
        acted = self.transition_active
        self._episode_return[acted] += rewards.reshape(-1)[acted]
        self._episode_length[acted] += 1
        ended = np.asarray(info.get("_final_obs", np.zeros(self.num_copies, dtype=bool)))
        dones = np.repeat(ended, self.agents_per_env)
        # the ParallelEnv's info of the step (the ended episode's for copies just reset)
        ended_info = info.get("final_info", info)
        cost = np.where(ended[:, None], ended_info["cost"], info["cost"]).reshape(-1)
        team = np.repeat(np.where(ended, ended_info["team_cost"], info["team_cost"]), self.agents_per_env)
        infos: list[dict[str, Any]] = [{"active": False} for _ in acted]
        for slot in np.flatnonzero(acted):
            infos[slot] = {"present": True, "cost": float(cost[slot]), "team_cost": float(team[slot]), "active": True}
        if np.any(ended):
            assert final_obs is not None  # the vector env gives it whenever a copy ended
            final_obs = final_obs.reshape(self.num_envs, -1)
            terminated = terms.reshape(-1)
            now = round(time.time() - self._t0, 6)
            for slot in np.flatnonzero(dones & acted):
                infos[slot]["TimeLimit.truncated"] = not bool(terminated[slot])
                infos[slot]["terminal_observation"] = final_obs[slot].copy()
                infos[slot]["episode"] = {
                    "r": float(self._episode_return[slot]),
                    "l": int(self._episode_length[slot]),
                    "t": now,
                }
            self._episode_return[dones] = 0.0
            self._episode_length[dones] = 0
        self.active = info["present"].reshape(-1).copy()
        return obs.reshape(self.num_envs, -1), flat_rewards, dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """Attribute of the vector env, once per slot."""
        return [getattr(self.venv, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        """Call a method of the vector env, once per slot."""
        return [getattr(self.venv, method_name)(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None] * self.num_copies
