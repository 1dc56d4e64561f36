"""supply_env as a stable-baselines3 VecEnv with parameter sharing, and the masking of padding.

`SupplyVecEnv` (built by `make_supply_vec_env`) holds all copies in one
`SupplyCoverageVectorEnv`; slot ``c * N + i`` is robot ``i`` of copy ``c``, one SB3
sub-environment each. Absent robots of the fixed roster are padding, excluded from learning by
`MaskedRolloutBuffer` and from the statistics by `MaskedVecNormalize`; truncated slots carry
``TimeLimit.truncated`` and ``terminal_observation`` so SB3 bootstraps. With
``roster="variable"`` the presence flag is dropped, giving what that ParallelEnv gives
(``tests/test_sb3_vec_env.py``). The shaping is a `training.shaping.BatchedShaping`; the
contract: docs/training.md and docs/vector_env.md.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Generator, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.type_aliases import RolloutBufferSamples
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from supply_env.control.delivery import as_delivery
from supply_env.envs.parallel import ROSTERS
from supply_env.envs.vector import SupplyCoverageVectorEnv, vector_env

from .config import OBS_FEATURES, ConfigError, is_supply_scenario
from .envs import VECTOR_KWARGS, check_raw_cost, shaped_reward
from .shaping import BatchedShaping, shaping_vector_env

ADAPTER_TRANSFORMS = ("none", "log")
"""The values of `training.config.COST_TRANSFORMS` that `SupplyVecEnv` applies to the env's own
reward (the shaped costs and "log_delta" are a `BatchedShaping`)."""


def slot_seeds(seed: int | None, num_slots: int, agents_per_env: int) -> list[int | None]:
    """SB3's ``VecEnv.seed`` for robot-slot sub-envs: slot ``s`` belongs to copy
    ``s // agents_per_env``, which is seeded ``seed + copy``. Without a seed one is drawn as
    SB3's own ``DummyVecEnv.seed`` draws it."""
    if seed is None:
        seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
    return [seed + slot // agents_per_env for slot in range(num_slots)]


class MaskedVecEnv(VecEnv):
    """A VecEnv of agent slots, some of them padding: the masks `active_masks` reads.

    ``active`` -- ``(num_envs,)`` bool, slots whose *current* observation is a live agent;
    ``transition_active`` -- ``(num_envs,)`` bool, slots that acted in the last ``step`` (the
    mask of the transition SB3 stores in its rollout buffer after that step).
    """

    active: np.ndarray
    transition_active: np.ndarray
    agents_per_env: int

    def __init__(self, num_envs: int, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        super().__init__(num_envs, observation_space, action_space)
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

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def _take_actions(self) -> np.ndarray:
        """The actions of the pending ``step_async``."""
        if self._actions is None:
            raise RuntimeError("step_wait() called without a pending step_async(actions)")
        actions, self._actions = self._actions, None
        return actions

    def _episode(self, slot: int) -> dict[str, Any]:
        """SB3's ``info["episode"]`` of the episode slot ``slot`` has just ended."""
        return {
            "r": float(self._episode_return[slot]),
            "l": int(self._episode_length[slot]),
            "t": round(time.time() - self._t0, 6),
        }

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


def make_supply_vec_env(
    num_copies: int,
    scenario: str,
    max_cycles: int,
    reward: Any = "team",
    env_kwargs: dict | None = None,
    cost_transform: str = "none",
    log_eps: float = 1e-5,
    obs_features: str = "none",
) -> SupplyVecEnv:
    """`SupplyVecEnv` of ``num_copies`` copies standing in for ``num_copies`` ParallelEnvs of
    `training.envs.make_parallel_env` with the same arguments (a supply_env ``scenario``; its
    `training.shaping` wrappers are a `training.shaping.BatchedShaping` here).
    """
    if not is_supply_scenario(scenario):
        raise ConfigError(f"TrainConfig.scenario: the supply_env adapter needs a supply_env scenario, got {scenario!r}")
    if obs_features not in OBS_FEATURES:
        raise ConfigError(f"TrainConfig.obs_features must be one of {OBS_FEATURES}, got {obs_features!r}")
    kwargs = dict(env_kwargs or {})
    roster = kwargs.pop("roster", "fixed")
    if roster not in ROSTERS:
        raise ConfigError(f"TrainConfig.env_kwargs roster must be one of {ROSTERS}, got {roster!r}")
    other = sorted(k for k in kwargs if k not in VECTOR_KWARGS)
    if other:
        raise ConfigError(f"TrainConfig.env_kwargs: training does not take {other} (they render or are unknown)")
    check_raw_cost(cost_transform, kwargs)
    shaped_cost, reward = shaped_reward(reward, cost_transform)
    centroid = obs_features == "centroid"
    env_args: dict[str, Any] = dict(scenario=scenario, max_cycles=max_cycles, reward=reward, **kwargs)
    if shaped_cost is None and not centroid:
        venv = vector_env(num_envs=num_copies, **env_args)
        return SupplyVecEnv(venv, cost_transform=cost_transform, log_eps=log_eps, roster=roster)
    fields = BatchedShaping.required_fields(
        shaped_cost, centroid, delivery=as_delivery(kwargs.get("delivery")) is not None
    )
    venv = shaping_vector_env(fields, num_envs=num_copies, **env_args)
    try:
        shaping = BatchedShaping(venv, shaped_cost, cost_transform, log_eps, centroid)
    except ValueError as exc:
        raise ConfigError(f"TrainConfig: {exc}") from None
    # the shaped cost replaces the env's reward (LogCostReward applies to the env's reward only)
    transform = "none" if shaped_cost else cost_transform
    return SupplyVecEnv(venv, cost_transform=transform, log_eps=log_eps, shaping=shaping, roster=roster)


class SupplyVecEnv(MaskedVecEnv):
    """One SB3 sub-environment per robot slot of a `SupplyCoverageVectorEnv`.

    :param venv: the vector env (its ``num_envs`` copies x ``num_agents`` slots become
        ``num_envs`` of this VecEnv).
    :param cost_transform: ``"none"`` (the env's reward) or ``"log"`` (``-log(cost + log_eps)``
        of the env's raw cost ``-reward``, as `training.envs.LogCostReward`).
    :param log_eps: ``eps`` of the log.
    :param shaping: a `training.shaping.BatchedShaping` of ``venv`` (shaped rewards,
        observation features), applied after ``cost_transform``; None for none.
    :param roster: ``"fixed"`` (observations end with the presence flag) or ``"variable"``
        (the flag dropped: the observation layout of ``roster="variable"``'s ParallelEnv).

    Attributes beyond the SB3 ``VecEnv`` API: the masks of `MaskedVecEnv`, ``venv``,
    ``agent_ids``, ``agents_per_env``, ``num_copies``.
    """

    def __init__(  # noqa: D107
        self,
        venv: SupplyCoverageVectorEnv,
        cost_transform: str = "none",
        log_eps: float = 1e-5,
        shaping: BatchedShaping | None = None,
        roster: str = "fixed",
    ):
        if not isinstance(venv, SupplyCoverageVectorEnv):
            raise TypeError(f"venv must be a SupplyCoverageVectorEnv, got {type(venv).__name__}")
        if cost_transform not in ADAPTER_TRANSFORMS:
            raise ConfigError(f"TrainConfig.cost_transform must be 'none' or 'log', got {cost_transform!r}")
        if not log_eps > 0:
            raise ConfigError(f"TrainConfig.log_eps must be > 0, got {log_eps!r}")
        if roster not in ROSTERS:
            raise ValueError(f"roster must be one of {ROSTERS}, got {roster!r}")
        if shaping is not None and shaping.venv is not venv:
            raise ValueError("shaping must be a BatchedShaping of the same venv")
        self.cost_transform = cost_transform
        self.log_eps = float(log_eps)
        self.shaping = shaping
        self.roster = roster
        self.venv = venv
        self.agent_ids = list(venv.possible_agents)
        self.agents_per_env = venv.num_agents
        self.num_copies = venv.num_envs
        num_envs = self.num_copies * self.agents_per_env
        space = venv.single_observation_space
        # the variable roster's observation is the fixed one without its last entry, the flag
        self._features = venv.observation_layout.features_size if roster == "variable" else space.shape[0]
        space = spaces.Box(space.low[: self._features], space.high[: self._features], dtype=space.dtype)
        obs_space = space if shaping is None else shaping.observation_space(space)
        super().__init__(num_envs, obs_space, venv.single_action_space)

    def _roster(self, obs: np.ndarray) -> np.ndarray:
        """``obs`` (E, N, D) in this roster's layout."""
        return obs if self.roster == "fixed" else obs[..., : self._features]

    def reset(self) -> np.ndarray:
        seeds = [self._seeds[c * self.agents_per_env] for c in range(self.num_copies)]
        obs, info = self.venv.reset(seed=seeds)
        obs = self._roster(obs)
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

    def step_wait(self) -> VecEnvStepReturn:
        actions = self._take_actions().reshape(self.num_copies, self.agents_per_env, 2).astype(np.float64)
        self.transition_active = self.active.copy()
        obs, rewards, terms, truncs, info = self.venv.step(actions)
        if self.cost_transform == "log":  # LogCostReward; absent slots keep their reward 0
            present = self.transition_active.reshape(rewards.shape)
            rewards = np.where(present, -np.log(np.maximum(-rewards, 0.0) + self.log_eps), 0.0)
        obs, final_obs = self._roster(obs), info.get("final_obs")
        final_obs = None if final_obs is None else self._roster(final_obs)
        if self.shaping is not None:
            if final_obs is not None:  # the shaping extends the final observations it is given
                info = {**info, "final_obs": final_obs}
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
            for slot in np.flatnonzero(dones & acted):
                infos[slot]["TimeLimit.truncated"] = not bool(terminated[slot])
                infos[slot]["terminal_observation"] = final_obs[slot].copy()
                infos[slot]["episode"] = self._episode(int(slot))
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

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None] * self.num_copies


def active_masks(venv: VecEnv) -> tuple[np.ndarray, np.ndarray]:
    """``(active, transition_active)`` of the innermost VecEnv; all True if it has no mask."""
    inner = venv.unwrapped
    if isinstance(inner, MaskedVecEnv):
        return inner.active, inner.transition_active
    ones = np.ones(venv.num_envs, dtype=bool)
    return ones, ones


class MaskedVecNormalize(VecNormalize):
    """``VecNormalize`` whose running statistics ignore padded (inactive) slots.

    Observations of inactive slots stay exactly zero after normalisation, the observation
    statistics are updated with live slots only, and the return statistics (for reward
    scaling) with slots that acted. Everything else (clipping, saving, loading) is SB3's.
    """

    def _update_obs(self, obs: np.ndarray, live: np.ndarray) -> None:
        if self.training and self.norm_obs and live.any():
            self.obs_rms.update(obs[live])

    def _wrapped(self) -> VecEnv:
        if self.venv is None:  # VecNormalize leaves it None only between unpickling and set_venv
            raise RuntimeError("MaskedVecNormalize has no wrapped VecEnv; call set_venv(venv)")
        return self.venv

    def _normalized(self, obs: np.ndarray, live: np.ndarray) -> np.ndarray:
        normalized = self.normalize_obs(obs)
        assert isinstance(normalized, np.ndarray)  # Box observations in, Box observations out
        normalized[~live] = 0.0
        return normalized

    def step_wait(self) -> VecEnvStepReturn:
        venv = self._wrapped()
        obs, rewards, dones, infos = venv.step_wait()
        if not isinstance(obs, np.ndarray):
            raise TypeError("MaskedVecNormalize supports Box observations only")
        live, acted = active_masks(venv)
        self.old_obs = obs
        self.old_reward = rewards
        self._update_obs(obs, live)
        obs = self._normalized(obs, live)
        if self.training:
            self.returns = self.returns * self.gamma + rewards
            if acted.any():
                self.ret_rms.update(self.returns[acted])
        rewards = self.normalize_reward(rewards)
        for idx, done in enumerate(dones):
            if done and "terminal_observation" in infos[idx]:
                infos[idx]["terminal_observation"] = self.normalize_obs(infos[idx]["terminal_observation"])
        self.returns[dones] = 0
        return obs, rewards, dones, infos

    def reset(self) -> np.ndarray:
        venv = self._wrapped()
        obs = venv.reset()
        if not isinstance(obs, np.ndarray):
            raise TypeError("MaskedVecNormalize supports Box observations only")
        live, _ = active_masks(venv)
        self.old_obs = obs
        self.returns = np.zeros(self.num_envs)
        self._update_obs(obs, live)
        return self._normalized(obs, live)


class MaskedRolloutBuffer(RolloutBuffer):
    """SB3 ``RolloutBuffer`` that leaves padded (inactive) transitions out of every minibatch.

    SB3's buffer has no notion of padding: it would fit the value function to the padding's
    zero rewards and push the policy on actions that did nothing. Here each ``add`` records
    the mask returned by ``active_source()`` (set by ``attach_active_mask``; ``None`` means
    every transition is active, i.e. SB3's behaviour), and ``get`` permutes and batches the
    active transitions only. GAE is computed by SB3 as usual; an active slot's chain never
    crosses into padding because every episode boundary sets ``done`` (see the module
    docstring), so its advantages are exactly those of an unpadded run.
    """

    active_source: Callable[[], np.ndarray] | None = None

    def reset(self) -> None:
        super().reset()
        self.active = np.ones((self.buffer_size, self.n_envs), dtype=bool)

    def add(self, *args, **kwargs) -> None:
        if self.active_source is not None:
            self.active[self.pos] = self.active_source()
        super().add(*args, **kwargs)

    @property
    def num_active(self) -> int:
        return int(self.active.sum())

    def get(self, batch_size: int | None = None) -> Generator[RolloutBufferSamples, None, None]:
        assert self.full, "the rollout buffer must be full before sampling"
        if not self.generator_ready:
            for name in ("observations", "actions", "values", "log_probs", "advantages", "returns"):
                setattr(self, name, self.swap_and_flatten(getattr(self, name)))
            self._flat_active = self.active.swapaxes(0, 1).reshape(-1)
            self.generator_ready = True
        candidates = np.flatnonzero(self._flat_active)
        if candidates.size == 0:
            raise RuntimeError("the rollout contains no active transition (every slot was padding)")
        indices = candidates[np.random.permutation(candidates.size)]
        if batch_size is None:
            batch_size = indices.size
        for start in range(0, indices.size, batch_size):
            yield self._get_samples(indices[start : start + batch_size])


def attach_active_mask(model: Any) -> None:
    """Make ``model.rollout_buffer`` (a ``MaskedRolloutBuffer``) read the env's transition mask.

    Call after building or loading a model and after every ``set_env``; the buffer is not
    saved with the model, so the link has to be made again.
    """
    buffer = model.rollout_buffer
    if not isinstance(buffer, MaskedRolloutBuffer):
        raise TypeError(f"model.rollout_buffer is {type(buffer).__name__}, expected MaskedRolloutBuffer")
    venv = model.get_env()
    buffer.active_source = lambda: active_masks(venv)[1].copy()
