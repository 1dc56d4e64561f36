"""The training env as an RLlib ``MultiAgentEnv``: the robots of the episode's team are its agents.

RLlib's own ``ParallelPettingZooEnv`` exposes every possible robot slot as an agent: with the
fixed roster the absent (padding) slots of a small team would be trained on, all-zero
observations with reward 0. Here only the team's robots are agents (``info["present"]``), so
the shared policy learns from exactly the transitions the SB3 path keeps unmasked
(``vec_env.MaskedRolloutBuffer``), while the observation layout stays that of the env's
roster (the model is evaluated on the same env, ``envs.make_parallel_env``). Actions of the
absent slots are not needed: the env accepts actions of the present robots alone.

Seeds: RLlib's first reset of sub-env ``i`` of runner ``w`` (``seed + w + i``) would repeat
scenarios across runners; `SupplyMultiAgentEnv.own_seed` makes it disjoint.

This module imports ray; only the RLlib backend and its policy loader import it.
"""

from __future__ import annotations

from typing import Any

from ray.rllib.env.multi_agent_env import MultiAgentEnv  # pyright: ignore[reportMissingImports]

from .envs import ENV_ARGUMENTS, make_parallel_env


class SupplyMultiAgentEnv(MultiAgentEnv):
    """A PettingZoo ParallelEnv of ``envs.make_parallel_env`` whose agents are the present robots.

    :param env_config: RLlib's env config (an ``EnvContext``: a dict with ``worker_index``) with
        the keys of `envs.ENV_ARGUMENTS` (`envs.env_arguments`: the scenario, reward, shaping and
        observation features of the run), ``seed`` and ``copies`` (env copies per runner).
    """

    def __init__(self, env_config: dict[str, Any]):
        super().__init__()
        self.par_env = make_parallel_env(**{key: env_config[key] for key in ENV_ARGUMENTS})
        self.base_seed = int(env_config["seed"])
        self.copies = int(env_config["copies"])
        self.worker = int(getattr(env_config, "worker_index", 0) or 0)
        self.possible_agents: list[Any] = list(self.par_env.possible_agents)
        self.agents: list[Any] = list(self.possible_agents)
        self.observation_spaces = {a: self.par_env.observation_space(a) for a in self.possible_agents}
        self.action_spaces = {a: self.par_env.action_space(a) for a in self.possible_agents}

    def own_seed(self, seed: int | None) -> int | None:
        """RLlib's ``seed + worker + copy`` as this copy's disjoint ``seed + worker * copies + copy``."""
        if seed is None:
            return None
        copy = seed - self.base_seed - self.worker
        if not 0 <= copy < self.copies:  # not RLlib's scheme (a seed given by hand): take it as it is
            return seed
        return self.base_seed + self.worker * self.copies + copy

    def _present(self, infos: dict[str, dict]) -> list[Any]:
        return [a for a in self.par_env.agents if infos.get(a, {}).get("present", True)]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        observations, infos = self.par_env.reset(seed=self.own_seed(seed), options=options)
        self.agents = self._present(infos)
        return {a: observations[a] for a in self.agents}, {a: infos.get(a, {}) for a in self.agents}

    def step(self, action_dict: dict[str, Any]):
        observations, rewards, terminations, truncations, infos = self.par_env.step(action_dict)
        live: list[Any] = [a for a in self.agents if a in observations]
        ended = not self.par_env.agents
        terminated = {a: bool(terminations[a]) for a in live}
        truncated = {a: bool(truncations[a]) for a in live}
        terminated["__all__"] = ended and all(terminated[a] for a in live)
        truncated["__all__"] = ended and not terminated["__all__"]
        self.agents = [] if ended else live
        return (
            {a: observations[a] for a in live},
            {a: float(rewards[a]) for a in live},
            terminated,
            truncated,
            {a: infos.get(a, {}) for a in live},
        )

    def close(self) -> None:
        self.par_env.close()
