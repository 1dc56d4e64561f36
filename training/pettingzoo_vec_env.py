"""A PettingZoo ParallelEnv that is not supply_env (MPE2) -> stable-baselines3 VecEnv.

The slots, seeding, bootstrapping and masking of `training.vec_env.SupplyVecEnv` over a loop of
ParallelEnvs: slot ``c * A + a`` is agent ``possible_agents[a]`` of copy ``c``. Unlike SuperSuit's
vec env it seeds copy ``c`` with ``s + c``, marks ``TimeLimit.truncated`` so SB3 bootstraps, and
pads agents that are not live or not present. A copy resets when its ``agents`` list is empty,
and every slot of it then reports ``done``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from .vec_env import MaskedVecEnv


class ParallelEnvVecEnv(MaskedVecEnv):
    """One SB3 sub-environment per agent slot of ``len(env_fns)`` PettingZoo ParallelEnvs.

    :param env_fns: callables each returning a new ``pettingzoo.ParallelEnv``. All copies must
        have the same ``possible_agents``, and every agent the same observation and action
        space (a requirement of parameter sharing); a mismatch raises ``ValueError``.

    Attributes beyond the SB3 ``VecEnv`` API: the masks of `MaskedVecEnv`, ``envs``,
    ``agent_ids`` (``possible_agents``), ``agents_per_env``.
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
        observations, infos = self.envs[c].reset(seed=seed, options=options or None)
        self._load_copy(c, observations, self._present(self.envs[c].agents, infos))
        base = c * self.agents_per_env
        for a, agent in enumerate(self.agent_ids):
            self.reset_infos[base + a] = dict(infos.get(agent, {}))
        self._episode_return[self._copy_slots(c)] = 0.0
        self._episode_length[self._copy_slots(c)] = 0
        return infos

    # -- SB3 VecEnv API --------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        for c in range(len(self.envs)):
            first = c * self.agents_per_env
            self._reset_copy(c, self._seeds[first], self._options[first])
        self._reset_seeds()
        self._reset_options()
        self.transition_active[:] = False
        return self._obs.copy()

    def step_wait(self) -> VecEnvStepReturn:
        shape = self.action_space.shape or ()  # a Box: never None
        actions = self._take_actions().reshape(self.num_envs, *shape).astype(self.action_space.dtype)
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
                    info["episode"] = self._episode(slot)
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

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [env.render() for env in self.envs]
