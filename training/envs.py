"""Environment factories shared by ``train.py`` and ``evaluate.py``.

One place decides how a scenario name becomes a PettingZoo ParallelEnv, so a trained model
is evaluated on exactly the observation layout it was trained on (the keyword arguments are
saved beside the model in ``<model>.json``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from supply_env.training.config import SUPPLY_SCENARIOS, TEST_SCENARIOS, ConfigError


def make_parallel_env(scenario: str, max_cycles: int, reward: str = "team", env_kwargs: dict | None = None) -> Any:
    """A new ``pettingzoo.ParallelEnv`` for ``scenario``.

    :param scenario: ``paper1``/``paper2``/``hardware1``/``hardware2`` (``supply_env.parallel_env``)
        or ``mpe2_simple_spread`` (MPE2's ``simple_spread_v3`` with N = 3 and continuous
        actions; a well-known env used to test the training plumbing).
    :param max_cycles: truncation horizon.
    :param reward: reward mode of ``supply_env.parallel_env`` (ignored by MPE2).
    :param env_kwargs: further keywords for the env constructor.
    """
    env_kwargs = dict(env_kwargs or {})
    if scenario in SUPPLY_SCENARIOS:
        import supply_env

        return supply_env.parallel_env(scenario=scenario, max_cycles=max_cycles, reward=reward, **env_kwargs)
    if scenario == "mpe2_simple_spread":
        from mpe2 import simple_spread_v3

        kwargs = {"N": 3, "continuous_actions": True, **env_kwargs}
        return simple_spread_v3.parallel_env(max_cycles=max_cycles, **kwargs)
    raise ConfigError(f"scenario must be one of {SUPPLY_SCENARIOS + TEST_SCENARIOS}, got {scenario!r}")


def env_factories(num_copies: int, scenario: str, max_cycles: int, reward: str,
                  env_kwargs: dict | None) -> list[Callable[[], Any]]:
    """``num_copies`` factories for ``ParallelEnvVecEnv`` (each builds a new env)."""
    return [lambda: make_parallel_env(scenario, max_cycles, reward, env_kwargs) for _ in range(num_copies)]
