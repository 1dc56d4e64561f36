"""Environment factories shared by ``train.py`` and ``evaluate.py``.

One place decides how a scenario name becomes a PettingZoo ParallelEnv, so a trained model
is evaluated on exactly the observation layout it was trained on (the keyword arguments are
saved beside the model in ``<model>.json``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from pettingzoo.utils import BaseParallelWrapper

from .config import OBS_FEATURES, SUPPLY_SCENARIOS, TEST_SCENARIOS, TRAINING_REWARDS, ConfigError, is_supply_scenario
from .shaping import CentroidFeature, ShapedCostReward


class LogCostReward(BaseParallelWrapper):
    """Reward ``-log(cost + eps)`` with ``cost = -reward`` of the wrapped env (its raw cost).

    supply_env's reward is minus the paper's cost, unscaled, and that cost spans many decades
    (on paper scenario 1 the team cost J runs from about 1e-3 for settled teams to 1e5 for
    robots stuck with a heavy cell). A learner on the raw value only sees the largest costs;
    on a log scale a tenfold improvement is worth the same everywhere, which is what the
    final-cost metric needs. ``eps`` bounds the reward where the cost reaches 0 (a robot in
    no partition, or exactly at its centroid), and caps the gain of driving a robot's own cost
    far below ``eps`` (e.g. by leaving its cell's mass to the others). ``info`` is unchanged
    (it carries the raw ``cost`` and ``team_cost``). Absent robots of a fixed roster
    (``info["present"]`` False) keep their reward 0: they have no cost to transform.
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

    :param scenario: ``paper1``/``paper2``/``hardware1``/``hardware2`` or a scenario file's path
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
    shaped_cost = None
    if reward in TRAINING_REWARDS or cost_transform == "log_delta":
        if not is_supply_scenario(scenario):
            raise ConfigError(
                f"TrainConfig.reward {reward!r} / cost_transform {cost_transform!r} need a supply_env scenario"
            )
        shaped_cost, reward = reward, "team"
    if obs_features not in OBS_FEATURES or (obs_features != "none" and not is_supply_scenario(scenario)):
        raise ConfigError(
            f"TrainConfig.obs_features must be one of {OBS_FEATURES} (features need a supply_env scenario), "
            f"got {obs_features!r} on {scenario!r}"
        )
    if is_supply_scenario(scenario):
        import supply_env

        if cost_transform == "log" and env_kwargs.get("reward_transform", "none") != "none":
            raise ConfigError(
                "TrainConfig.cost_transform='log' needs the env's raw cost, got env_kwargs "
                f"reward_transform={env_kwargs['reward_transform']!r}"
            )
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


def env_factories(
    num_copies: int,
    scenario: str,
    max_cycles: int,
    reward: Any,
    env_kwargs: dict | None,
    cost_transform: str = "none",
    log_eps: float = 1e-5,
    obs_features: str = "none",
) -> list[Callable[[], Any]]:
    """``num_copies`` factories for ``ParallelEnvVecEnv`` (each builds a new env)."""
    return [
        lambda: make_parallel_env(scenario, max_cycles, reward, env_kwargs, cost_transform, log_eps, obs_features)
        for _ in range(num_copies)
    ]
