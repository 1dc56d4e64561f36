"""The environments' cost reward, in plain units or from the log costs (docs/large_arenas.md).

Both `supply_env.envs.parallel.SupplyCoverageParallelEnv` and `supply_env.envs.vector.SupplyCoverageVectorEnv`
reward robot i with ``-B_i``, ``B_i = w J_i + (1 - w) J`` (``J_i = sum_j J_i^j`` its cost, J the
team's, w the ``local_ratio``), or ``-log(1 + B_i)`` with ``reward_transform="log1p"``. On
large arenas J passes float64's range, so the log1p reward is taken from the log costs there:
``log(1 + B) = logaddexp(0, log B)`` with ``log B = logaddexp(log w + log J_i, log(1 - w) + log J)``,
which needs no J. Wherever the plain B is finite the plain arithmetic is used.
"""

from __future__ import annotations

import numpy as np

__all__ = ["REWARD_TRANSFORMS", "blended_cost"]

REWARD_TRANSFORMS = ("none", "log1p")


def _log_sum(log_values: np.ndarray, axis: int) -> np.ndarray:
    """log of the sum of exp(log_values) along ``axis`` (-inf where every term is -inf)."""
    top = np.max(log_values, axis=axis, keepdims=True)
    safe = np.where(np.isfinite(top), top, 0.0)
    with np.errstate(divide="ignore"):
        return np.squeeze(safe, axis) + np.log(np.sum(np.exp(log_values - safe), axis=axis))


def blended_cost(
    cost: np.ndarray,
    total_cost,
    log_cost: np.ndarray,
    log_total_cost,
    member: np.ndarray,
    local_ratio: float,
    transform: str,
) -> np.ndarray:
    """``B_i`` (transform "none") or ``log(1 + B_i)`` ("log1p") for every robot: (..., N).

    Args:
        cost, log_cost, member: (..., M, N) `Coverage.cost`, ``log_cost`` and ``member``
            (a leading copy axis for the vector env; padding robots and partitions are
            non-members with cost 0).
        total_cost, log_total_cost: J and log J, a float or (E,) (`Coverage.total_cost`,
            ``log_total_cost``; the env's own sums, so the rounding is theirs).
        local_ratio: w in [0, 1].
        transform: one of `REWARD_TRANSFORMS`.

    Returns:
        float64 (..., N). With "none" an entry is inf where B exceeds 1.8e308 (use "log1p").
    """
    costs = cost.sum(axis=-2)  # J_i
    team = np.asarray(total_cost, dtype=np.float64)[..., None]
    with np.errstate(over="ignore", invalid="ignore"):
        blended = local_ratio * costs + (1.0 - local_ratio) * team
    if transform != "log1p":
        return blended
    with np.errstate(over="ignore", invalid="ignore"):
        plain = np.log1p(blended)
    if np.all(np.isfinite(plain)):
        return plain
    log_own = _log_sum(np.where(member, log_cost, -np.inf), axis=-2)  # log J_i
    log_team = np.asarray(log_total_cost, dtype=np.float64)[..., None]  # log J
    with np.errstate(divide="ignore"):
        log_blend = np.logaddexp(np.log(local_ratio) + log_own, np.log(1.0 - local_ratio) + log_team)
    return np.where(np.isfinite(plain), plain, np.logaddexp(0.0, log_blend))
