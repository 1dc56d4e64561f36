"""PettingZoo ParallelEnv -> stable-baselines3 VecEnv with parameter sharing, and masking.

Every agent *slot* of ``num_copies`` ParallelEnvs becomes one SB3 sub-environment, so one
SB3 policy is shared by all robots (parameter sharing). Slot ``c * A + a`` is agent
``possible_agents[a]`` of copy ``c`` (``A = len(possible_agents)``).

Why not SuperSuit's ``pettingzoo_env_to_vec_env_v1`` + ``concat_vec_envs_v1``? It has three
traps for SB3, all handled here (and tested in ``tests/test_training.py``):

1. SB3 calls ``VecEnv.seed(seed)``; SuperSuit's vec env lacks it. Here ``seed(s)`` seeds copy
   ``c`` with ``s + c`` at the next ``reset()`` (all slots of a copy share one env seed); later
   automatic resets are unseeded and continue each env's own ``np_random`` stream.
2. SuperSuit folds truncation into ``done`` without ``TimeLimit.truncated``, so SB3 treats the
   time limit as a terminal state and does not bootstrap. Here every slot that ends with
   ``truncated and not terminated`` gets ``info["TimeLimit.truncated"] = True`` and
   ``info["terminal_observation"]``, which is exactly what SB3's ``collect_rollouts`` needs to
   add ``gamma * V(terminal_observation)`` to the last reward.
3. Variable team sizes (paper scenario 1 draws N in [5, 15]): either ``agents`` a subset of
   ``possible_agents`` (supply_env's ``roster="variable"``), or every possible agent live with the
   absent ones flagged ``info[agent]["present"] = False`` (supply_env's default fixed roster).
   SB3 has a fixed number of sub-environments, so the slots of agents that are not live or not
   present are padding, the same in both cases:
   zero observation, zero reward, their actions are ignored, and they are *excluded from
   learning*: ``MaskedRolloutBuffer`` drops them from every minibatch (SB3's own buffer would
   train the policy and the value function on the padding) and ``MaskedVecNormalize`` keeps
   them out of the running observation / return statistics.

The adapter also writes SB3's ``info["episode"] = {"r", "l", "t"}`` for active slots only (so
no ``VecMonitor`` is needed, and padded slots do not pollute ``ep_rew_mean``), and
``info["active"]`` (whether the slot acted in this step) for every slot.

Episode boundaries: a copy resets when its ``agents`` list is empty; every slot of that copy
then reports ``done = True`` (inactive ones without ``terminal_observation``, so nothing is
bootstrapped for them). A slot whose agent leaves mid-episode reports ``done`` once and is
padding until its copy resets.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Generator, Iterable, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.type_aliases import RolloutBufferSamples
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

__all__ = [
    "ParallelEnvVecEnv",
    "MaskedRolloutBuffer",
    "MaskedVecNormalize",
    "attach_active_mask",
    "active_masks",
    "slot_seeds",
]


def slot_seeds(seed: int | None, num_slots: int, agents_per_env: int) -> list[int | None]:
    """SB3's ``VecEnv.seed`` for robot-slot sub-envs: slot ``s`` belongs to copy
    ``s // agents_per_env``, which is seeded ``seed + copy``. Without a seed one is drawn as
    SB3's own ``DummyVecEnv.seed`` draws it."""
    if seed is None:
        seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
    return [seed + slot // agents_per_env for slot in range(num_slots)]


class ParallelEnvVecEnv(VecEnv):
    """One SB3 sub-environment per agent slot of ``len(env_fns)`` PettingZoo ParallelEnvs.

    :param env_fns: callables each returning a new ``pettingzoo.ParallelEnv``. All copies must
        have the same ``possible_agents``, and every agent the same observation and action
        space (a requirement of parameter sharing); a mismatch raises ``ValueError``.

    Attributes beyond the SB3 ``VecEnv`` API:

    * ``active`` -- ``(num_envs,)`` bool, slots whose *current* observation is a live agent.
    * ``transition_active`` -- ``(num_envs,)`` bool, slots that acted in the last ``step``
      (the mask of the transition SB3 stores in its rollout buffer after that step).
    * ``envs``, ``agent_ids`` (``possible_agents``), ``agents_per_env``.
    """

    def __init__(self, env_fns: Sequence[Callable[[], Any]]):
        if len(env_fns) == 0:
            raise ValueError("env_fns must contain at least one environment factory, got none")
        self.envs = [fn() for fn in env_fns]
        if len({id(env) for env in self.envs}) != len(self.envs):
            raise ValueError("env_fns returned the same environment instance twice; each must build a new one")
        self.agent_ids = list(self.envs[0].possible_agents)
        self.agents_per_env = len(self.agent_ids)
        obs_space = self.envs[0].observation_space(self.agent_ids[0])
        act_space = self.envs[0].action_space(self.agent_ids[0])
        if not isinstance(obs_space, spaces.Box) or not isinstance(act_space, spaces.Box):
            raise ValueError(
                f"ParallelEnvVecEnv supports Box observation and action spaces, got {obs_space} and {act_space}"
            )
        for c, env in enumerate(self.envs):
            if list(env.possible_agents) != self.agent_ids:
                raise ValueError(f"env copy {c} has possible_agents {env.possible_agents}, expected {self.agent_ids}")
            for agent in self.agent_ids:
                if env.observation_space(agent) != obs_space or env.action_space(agent) != act_space:
                    raise ValueError(
                        f"parameter sharing needs identical spaces for every agent; agent {agent!r} of copy {c} "
                        f"has {env.observation_space(agent)} / {env.action_space(agent)}, "
                        f"expected {obs_space} / {act_space}"
                    )
        self._slot = {agent: a for a, agent in enumerate(self.agent_ids)}
        num_envs = len(self.envs) * self.agents_per_env
        super().__init__(num_envs, obs_space, act_space)

        self._obs = np.zeros((num_envs, *obs_space.shape), dtype=obs_space.dtype)
        self.active = np.zeros(num_envs, dtype=bool)
        self.transition_active = np.zeros(num_envs, dtype=bool)
        self._episode_return = np.zeros(num_envs, dtype=np.float64)
        self._episode_length = np.zeros(num_envs, dtype=np.int64)
        self._t0 = time.time()
        self._actions: np.ndarray | None = None

    # -- helpers ---------------------------------------------------------------------------
    def _copy_slots(self, c: int) -> slice:
        return slice(c * self.agents_per_env, (c + 1) * self.agents_per_env)

    def _load_copy(self, c: int, observations: dict[str, np.ndarray], agents: Iterable[str]) -> None:
        """Write copy ``c``'s observations into the buffer; padding slots get zeros."""
        base = c * self.agents_per_env
        self._obs[self._copy_slots(c)] = 0
        self.active[self._copy_slots(c)] = False
        for agent in agents:
            slot = base + self._slot[agent]
            self._obs[slot] = observations[agent]
            self.active[slot] = True

    @staticmethod
    def _present(agents: Iterable[str], infos: dict[str, dict]) -> list[str]:
        """The live agents that take part in the episode (absent ones of a fixed roster report
        ``info["present"] = False``; envs without the key have every live agent present)."""
        return [agent for agent in agents if infos.get(agent, {}).get("present", True)]

    def _reset_copy(self, c: int, seed: int | None, options: dict | None) -> dict[str, dict]:
        kwargs: dict[str, Any] = {"seed": seed}
        if options:
            kwargs["options"] = options
        observations, infos = self.envs[c].reset(**kwargs)
        self._load_copy(c, observations, self._present(self.envs[c].agents, infos))
        base = c * self.agents_per_env
        for a, agent in enumerate(self.agent_ids):
            self.reset_infos[base + a] = dict(infos.get(agent, {}))
        self._episode_return[self._copy_slots(c)] = 0.0
        self._episode_length[self._copy_slots(c)] = 0
        return infos

    # -- SB3 VecEnv API --------------------------------------------------------------------
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed copy ``c`` with ``seed + c`` at the next ``reset()`` (returned per slot)."""
        self._seeds = slot_seeds(seed, self.num_envs, self.agents_per_env)
        return self._seeds

    def reset(self) -> np.ndarray:
        for c in range(len(self.envs)):
            first = c * self.agents_per_env
            self._reset_copy(c, self._seeds[first], self._options[first])
        self._reset_seeds()
        self._reset_options()
        self.transition_active[:] = False
        return self._obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() called without a pending step_async(actions)")
        shape = self.action_space.shape or ()  # a Box: never None
        actions = self._actions.reshape(self.num_envs, *shape).astype(self.action_space.dtype)
        self._actions = None
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        self.transition_active = self.active.copy()

        for c, env in enumerate(self.envs):
            base = c * self.agents_per_env
            # every live agent acts (an absent one's action is ignored by the env); only the
            # slots that were active before the step report a transition
            acting = [agent for agent in env.agents if self.transition_active[base + self._slot[agent]]]
            observations, rew, terminated, truncated, env_infos = env.step(
                {agent: actions[base + self._slot[agent]] for agent in env.agents}
            )
            for agent in acting:
                slot = base + self._slot[agent]
                info = dict(env_infos.get(agent, {}))
                rewards[slot] = rew[agent]
                self._episode_return[slot] += float(rew[agent])
                self._episode_length[slot] += 1
                term, trunc = bool(terminated[agent]), bool(truncated[agent])
                if term or trunc:
                    dones[slot] = True
                    info["TimeLimit.truncated"] = trunc and not term
                    info["terminal_observation"] = np.asarray(observations[agent], dtype=self.observation_space.dtype)
                    info["episode"] = {
                        "r": float(self._episode_return[slot]),
                        "l": int(self._episode_length[slot]),
                        "t": round(time.time() - self._t0, 6),
                    }
                infos[slot] = info

            if not env.agents:  # episode over for the whole copy: auto-reset (unseeded)
                dones[self._copy_slots(c)] = True
                self._reset_copy(c, None, None)
            else:
                self._load_copy(c, observations, self._present(env.agents, env_infos))

        for slot in range(self.num_envs):
            infos[slot]["active"] = bool(self.transition_active[slot])
        return self._obs.copy(), rewards, dones, infos

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def _copies(self, indices: VecEnvIndices) -> list[Any]:
        return [self.envs[slot // self.agents_per_env] for slot in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """Attribute of the ParallelEnv copy that owns each slot."""
        return [getattr(env, attr_name) for env in self._copies(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for env in {id(e): e for e in self._copies(indices)}.values():
            setattr(env, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        """Call a method once per slot on the copy that owns it."""
        return [getattr(env, method_name)(*method_args, **method_kwargs) for env in self._copies(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [env.render() for env in self.envs]


def active_masks(venv: VecEnv) -> tuple[np.ndarray, np.ndarray]:
    """``(active, transition_active)`` of the innermost VecEnv; all True if it has no mask."""
    inner = venv.unwrapped
    if isinstance(inner, ParallelEnvVecEnv):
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
