"""Evaluation episodes run side by side as copies of one batched env (`supply_env.vector_env`).

`supply-env evaluate` runs every policy on the episodes seeded ``seed + e``. On supply_env
scenarios (fixed roster) `run_batched_episodes` steps up to ``num_envs`` of those episodes at
once: copy k of a `SupplyCoverageVectorEnv` is reset with episode k's seed, the batched
scripted policies (`supply_env.batch_policies`) act for all copies with one compiled coverage
evaluation per step, and each copy is recorded until its own episode ends. The vector env's
copy k is the ParallelEnv reset with that seed, bit for bit, and the batched policies give
the per-env policies' actions bit for bit, so every row equals the one `evaluate.run_episode`
returns for that episode alone (``tests/test_batched_episodes.py``).

A trained model acts on each copy's (N, D) observation block in its own call, the array the
per-episode harness passes, so its actions do not depend on the batch either.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from supply_env.vector import VECTOR_ENV_KWARGS

from .config import is_supply_scenario

__all__ = ["VECTOR_KWARGS", "batched_unsupported", "scripted_batched_policy", "run_batched_episodes"]

VECTOR_KWARGS = tuple(k for k in VECTOR_ENV_KWARGS if k != "scenario")
"""ParallelEnv keywords the batched env takes (it always has the fixed roster)."""


def batched_unsupported(scenario: str, env_kwargs: dict | None) -> str | None:
    """Why the batched env cannot stand in for ``make_parallel_env(scenario, ..., env_kwargs)``
    (None: it can)."""
    if not is_supply_scenario(scenario):
        return f"scenario {scenario!r} is not a supply_env scenario"
    kwargs = dict(env_kwargs or {})
    if kwargs.pop("roster", "fixed") != "fixed":
        return "the batched env has the fixed roster only (env_kwargs roster)"
    other = sorted(k for k in kwargs if k not in VECTOR_KWARGS)
    if other:
        return f"the batched env does not take env_kwargs {other}"
    return None


def vector_kwargs(env_kwargs: dict | None) -> dict[str, Any]:
    """``env_kwargs`` for `supply_env.vector_env` (the fixed roster is implied)."""
    return {k: v for k, v in (env_kwargs or {}).items() if k != "roster"}


def evaluation_vector_env(
    scenario: str, count: int, max_cycles: int, env_kwargs: dict | None, obs_features: str
) -> Any:
    """``count`` copies of the batched env standing in for ``make_parallel_env(scenario,
    max_cycles, "team", env_kwargs, obs_features=obs_features)`` (`batched_unsupported` None):
    with ``obs_features`` "centroid", observations carry the feature
    (`training.batched_shaping.CentroidFeatureVectorEnv`)."""
    import supply_env

    from .batched_shaping import CentroidFeatureVectorEnv

    kwargs = vector_kwargs(env_kwargs)
    if obs_features == "centroid":
        return CentroidFeatureVectorEnv(scenario=scenario, num_envs=count, max_cycles=max_cycles, **kwargs)
    return supply_env.vector_env(scenario=scenario, num_envs=count, max_cycles=max_cycles, **kwargs)


def scripted_batched_policy(name: str, venv: Any, tau: float | None) -> Any:
    """The batched version of `evaluate.make_scripted`'s policy ``name`` bound to ``venv``."""
    from supply_env import batch_policies

    if name == "qp":
        return batch_policies.BatchedQPPolicy(venv, hidden_capacity=False, tau=tau)
    if name == "qp-hidden":
        return batch_policies.BatchedQPPolicy(venv, hidden_capacity=True, tau=tau)
    if name == "lloyd":
        return batch_policies.BatchedLloydPolicy(venv, tau=tau)
    if name == "stationary":
        return batch_policies.BatchedStationaryPolicy(venv)
    if name == "random":
        return batch_policies.BatchedRandomPolicy(venv, seeds=[0] * venv.num_envs)
    raise ValueError(f"no batched policy {name!r}")


def run_batched_episodes(
    make_venv: Callable[[int], Any],
    make_policy: Callable[[Any], Any],
    seeds: Sequence[int],
    num_envs: int,
    on_chunk: Callable[[list[dict[str, Any]]], None] | None = None,
) -> list[dict[str, Any]]:
    """One episode per seed, ``num_envs`` at a time; rows as `evaluate.run_episode` makes them.

    Args:
        make_venv: ``E -> SupplyCoverageVectorEnv`` with E copies.
        make_policy: ``venv -> policy``; ``policy(obs (E, N, D)) -> actions (E, N, 2)``, with
            an optional ``reset(seeds)`` called with the copies' episode seeds (scripted
            randomness is drawn from the episode's seed, as in the per-episode harness).
        seeds: the episodes' reset seeds.
        num_envs: most episodes stepped together.
        on_chunk: called with the rows of every finished group of episodes.
    """
    rows: list[dict[str, Any]] = []
    venv = policy = None
    for start in range(0, len(seeds), num_envs):
        chunk = [int(s) for s in seeds[start : start + num_envs]]
        if venv is None or venv.num_envs != len(chunk):
            if venv is not None:
                venv.close()
            venv = make_venv(len(chunk))
            policy = make_policy(venv)
        assert policy is not None
        found = _run_chunk(venv, policy, chunk)
        rows.extend(found)
        if on_chunk is not None:
            on_chunk(found)
    if venv is not None:
        venv.close()
    return rows


def _run_chunk(venv: Any, policy: Any, seeds: list[int]) -> list[dict[str, Any]]:
    """The episodes of ``seeds`` as copies of ``venv`` (one copy per seed)."""
    observations, info = venv.reset(seed=seeds)
    if hasattr(policy, "reset"):
        policy.reset(seeds)
    count = len(seeds)
    team_size = info["present"].sum(axis=1)
    costs: list[list[float]] = [[float(j)] for j in info["team_cost"]]
    running = np.ones(count, dtype=bool)
    while np.any(running):
        actions = policy(observations)
        observations, _, _, _, info = venv.step(actions)
        ended = np.asarray(info.get("_final_obs", np.zeros(count, dtype=bool)))
        # the ended episode's last J (the copy is already reset), else the current one
        step_cost = np.where(ended, info["final_info"]["team_cost"], info["team_cost"]) if np.any(ended) else None
        team = info["team_cost"] if step_cost is None else step_cost
        for e in np.flatnonzero(running):
            costs[e].append(float(team[e]))
        running &= ~ended
    rows = []
    for e, seed in enumerate(seeds):
        trace = np.array(costs[e], dtype=np.float64)
        rows.append(
            {
                "seed": seed,
                "num_robots": int(team_size[e]),
                "steps": len(trace) - 1,
                "J_initial": float(trace[0]),
                "J_final": float(trace[-1]),
                "J_mean": float(np.nanmean(trace)) if np.isfinite(trace).any() else float("nan"),
            }
        )
    return rows
