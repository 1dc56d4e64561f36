"""Environment factories shared by the training backends and ``evaluate.py``.

One place decides how a scenario name becomes a PettingZoo ParallelEnv, so a trained model
is evaluated on exactly the observation layout it was trained on (the keyword arguments are
saved beside the model in ``<model>.json``).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import numpy as np
from pettingzoo.utils import BaseParallelWrapper

from supply_env.envs.vector import VECTOR_ENV_KWARGS

from .config import (
    OBS_FEATURES,
    SUPPLY_SCENARIOS,
    TEST_SCENARIOS,
    TRAINING_REWARDS,
    ConfigError,
    TrainConfig,
    is_supply_scenario,
    reward_argument,
)
from .shaping import CentroidFeature, CentroidFeatureVectorEnv, ShapedCostReward


class LogCostReward(BaseParallelWrapper):
    """Reward ``-log(cost + eps)`` with ``cost = -reward`` of the wrapped env (its raw cost).

    The cost spans many decades (docs/training.md), so on a log scale a tenfold improvement is
    worth the same everywhere; ``eps`` bounds the reward where the cost reaches 0 and caps the
    gain of driving a robot's own cost far below it. ``info`` is unchanged; absent robots of a
    fixed roster keep their reward 0.
    """

    def __init__(self, env: Any, eps: float):
        super().__init__(env)
        if not eps > 0:
            raise ConfigError(f"TrainConfig.log_eps must be > 0, got {eps!r}")
        self.eps = float(eps)

    def step(self, actions):
        observations, rewards, terminations, truncations, infos = self.env.step(actions)
        rewards = {
            a: -float(np.log(max(-float(r), 0.0) + self.eps)) if infos.get(a, {}).get("present", True) else 0.0
            for a, r in rewards.items()
        }
        return observations, rewards, terminations, truncations, infos


def shaped_reward(reward: Any, cost_transform: str) -> tuple[Any, Any]:
    """``(shaped cost or None, the env's reward mode)``: the costs of `training.shaping` (rewards
    "neighbourhood" and "difference", cost_transform "log_delta") are computed from the env
    built with reward "team"."""
    if reward in TRAINING_REWARDS or cost_transform == "log_delta":
        return reward, "team"
    return None, reward


def check_raw_cost(cost_transform: str, env_kwargs: dict[str, Any]) -> None:
    """cost_transform "log" transforms the env's raw cost: no env reward_transform under it."""
    if cost_transform == "log" and env_kwargs.get("reward_transform", "none") != "none":
        raise ConfigError(
            "TrainConfig.cost_transform='log' needs the env's raw cost, got env_kwargs "
            f"reward_transform={env_kwargs['reward_transform']!r}"
        )


def make_parallel_env(
    scenario: str,
    max_cycles: int,
    reward: Any = "team",
    env_kwargs: dict | None = None,
    cost_transform: str = "none",
    log_eps: float = 1e-5,
    obs_features: str = "none",
) -> Any:
    """A new ``pettingzoo.ParallelEnv`` for ``scenario``.

    :param scenario: a name of `SUPPLY_SCENARIOS` or a scenario file's path
        (``supply_env.parallel_env``) or ``mpe2_simple_spread`` (MPE2's ``simple_spread_v3`` with N = 3 and continuous
        actions; a well-known env used to test the training plumbing).
    :param max_cycles: truncation horizon.
    :param reward: reward mode of ``supply_env.parallel_env`` (ignored by MPE2), or
        ``"neighbourhood"`` (`training.shaping.ShapedCostReward`; the env is built with "team").
    :param env_kwargs: further keywords for the env constructor.
    :param cost_transform: ``"none"``, ``"log"`` (wrap in `LogCostReward`; with reward
        "neighbourhood", `ShapedCostReward`) or ``"log_delta"`` (`ShapedCostReward`).
    :param log_eps: ``eps`` of the log.
    :param obs_features: ``"none"`` (the env's observation) or ``"centroid"``
        (`training.shaping.CentroidFeature` appended): the layout a model was trained on,
        saved in its ``model.json``.
    """
    env_kwargs = dict(env_kwargs or {})
    shaped_cost, reward = shaped_reward(reward, cost_transform)
    if shaped_cost is not None and not is_supply_scenario(scenario):
        raise ConfigError(
            f"TrainConfig.reward {shaped_cost!r} / cost_transform {cost_transform!r} need a supply_env scenario"
        )
    if obs_features not in OBS_FEATURES or (obs_features != "none" and not is_supply_scenario(scenario)):
        raise ConfigError(
            f"TrainConfig.obs_features must be one of {OBS_FEATURES} (features need a supply_env scenario), "
            f"got {obs_features!r} on {scenario!r}"
        )
    if is_supply_scenario(scenario):
        import supply_env

        check_raw_cost(cost_transform, env_kwargs)
        env = supply_env.parallel_env(scenario=scenario, max_cycles=max_cycles, reward=reward, **env_kwargs)
    elif scenario == "mpe2_simple_spread":
        from mpe2 import simple_spread_v3

        kwargs = {"N": 3, "continuous_actions": True, **env_kwargs}
        env = simple_spread_v3.parallel_env(max_cycles=max_cycles, **kwargs)
    else:
        raise ConfigError(f"scenario must be one of {SUPPLY_SCENARIOS + TEST_SCENARIOS}, got {scenario!r}")
    if obs_features == "centroid":
        env = CentroidFeature(env)
    if shaped_cost is not None:
        env = ShapedCostReward(env, shaped_cost, cost_transform, log_eps)
    elif cost_transform == "log":
        env = LogCostReward(env, log_eps)
    elif cost_transform != "none":
        raise ConfigError(f"TrainConfig.cost_transform must be 'none' or 'log', got {cost_transform!r}")
    return env


ENV_ARGUMENTS = ("scenario", "max_cycles", "reward", "env_kwargs", "cost_transform", "log_eps", "obs_features")
"""The keywords of `make_parallel_env` a training run sets (`env_arguments`)."""


def env_arguments(cfg: TrainConfig) -> dict[str, Any]:
    """`make_parallel_env`'s keywords for the training env of ``cfg``, whichever backend trains:
    the scenario, its reward and shaping, and the observation features."""
    values = {name: getattr(cfg, name) for name in ENV_ARGUMENTS}
    return values | {"reward": reward_argument(cfg.reward), "env_kwargs": dict(cfg.env_kwargs)}


def env_factories(num_copies: int, *args: Any, **kwargs: Any) -> list[Callable[[], Any]]:
    """``num_copies`` factories for ``ParallelEnvVecEnv``, each a new ``make_parallel_env(*args, **kwargs)``."""
    return [functools.partial(make_parallel_env, *args, **kwargs) for _ in range(num_copies)]


VECTOR_KWARGS = tuple(k for k in VECTOR_ENV_KWARGS if k != "scenario")
"""ParallelEnv keywords the vector env takes (it always has the fixed roster)."""


def batched_unsupported(scenario: str, env_kwargs: dict | None) -> str | None:
    """Why the vector env (`supply_env.vector_env`, all copies in one batch) cannot stand in for
    ``make_parallel_env(scenario, ..., env_kwargs)`` (None: it can)."""
    if not is_supply_scenario(scenario):
        return f"scenario {scenario!r} is not a supply_env scenario"
    kwargs = dict(env_kwargs or {})
    if kwargs.pop("roster", "fixed") != "fixed":
        return "the batched env has the fixed roster only (env_kwargs roster)"
    other = sorted(k for k in kwargs if k not in VECTOR_KWARGS)
    if other:
        return f"the batched env does not take env_kwargs {other}"
    return None


def make_vector_env(scenario: str, count: int, max_cycles: int, env_kwargs: dict | None, obs_features: str) -> Any:
    """``count`` copies of the vector env standing in for ``make_parallel_env(scenario,
    max_cycles, "team", env_kwargs, obs_features=obs_features)`` (`batched_unsupported` None):
    with ``obs_features`` "centroid", observations carry the feature
    (`training.shaping.CentroidFeatureVectorEnv`)."""
    import supply_env

    kwargs = {k: v for k, v in (env_kwargs or {}).items() if k != "roster"}  # the fixed roster is implied
    if obs_features == "centroid":
        return CentroidFeatureVectorEnv(scenario=scenario, num_envs=count, max_cycles=max_cycles, **kwargs)
    return supply_env.vector_env(scenario=scenario, num_envs=count, max_cycles=max_cycles, **kwargs)
