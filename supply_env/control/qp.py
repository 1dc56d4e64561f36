"""The per-robot QP of eq. (10) (with eq. 12's optional slack), in closed form or with OSQP.

Pure functions on arrays: `supply_env.control.controllers` builds the rows ``a^T u >= b`` from
the coverage and `supply_env.control.safety` adds collision-avoidance rows.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp

from supply_env.utils.validation import one_of

__all__ = ["SPEED_LIMITS", "limit_speed", "solve_halfspace_qp", "solve_halfspace_qp_osqp"]

SPEED_LIMITS = ("euclidean", "box")


def limit_speed(velocities: np.ndarray, v_max: float) -> np.ndarray:
    """Scale each row of ``velocities`` (N, 2) down to Euclidean norm at most ``v_max``."""
    speed = np.linalg.norm(velocities, axis=-1, keepdims=True)
    scale = np.minimum(1.0, v_max / np.maximum(speed, np.finfo(float).tiny))
    return velocities * scale


def solve_halfspace_qp(
    a: np.ndarray,
    b: np.ndarray,
    v_max: float | np.ndarray,
    *,
    speed_limit: str = "euclidean",
    slack_weight: float | np.ndarray | None = None,
) -> np.ndarray:
    """Closed-form solution of ``min |u|^2 (+ kappa delta)  s.t.  a^T u (+ delta) >= b``, batched.

    Args:
        a: (N, 2) constraint normals.
        b: (N,) right-hand sides.
        v_max: speed limit, a number or one per robot (N,) (robots of several copies).
        speed_limit: ``"euclidean"`` (``|u|_2 <= v_max``) or ``"box"`` (``|u|_inf <= v_max``).
        slack_weight: kappa of eq. (12) (``delta >= 0`` with cost ``kappa * delta``), a
            number or one per robot (N,); None for the hard constraint of eq. (10).

    Returns:
        (N, 2) velocities, each robot's exact minimiser (the formulas are docs/maths.md §7); where
        the speed limit makes the constraint infeasible, the least-violation point (``v sign(a)``
        for the box); ``u = 0`` where ``a = 0`` (the constraint is void or infeasible).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    one_of("speed_limit", speed_limit, SPEED_LIMITS)
    # |a| and a / |a|, not |a|^2, which under/overflows long before |a| does
    norm = np.hypot(a[:, 0], a[:, 1])
    nonzero = norm > 0
    demand = np.maximum(b, 0.0)
    cap = np.inf if slack_weight is None else 0.5 * slack_weight
    if speed_limit == "euclidean":
        safe_norm = np.where(nonzero, norm, 1.0)
        # speed along a: t |a| = max(b, 0) / |a|, capped by the slack (t <= kappa / 2) and v_max
        speed = np.where(nonzero, demand / safe_norm, 0.0)
        if slack_weight is not None:
            speed = np.minimum(speed, cap * norm)
        speed = np.minimum(speed, v_max)
        # speed times the unit normal: (speed / |a|) * a overflows (inf * 0 = NaN) for a subnormal |a|
        return speed[:, None] * (a / safe_norm[:, None])
    scale = np.where(nonzero, np.abs(a).max(axis=1), 1.0)  # the box problem is invariant under
    cap = cap * scale if slack_weight is not None else np.inf
    return _box_solution(a / scale[:, None], demand / scale, v_max, cap)  # a -> a / s


def _box_solution(a: np.ndarray, demand: np.ndarray, v: float | np.ndarray, cap: np.ndarray | float) -> np.ndarray:
    """Exact minimiser under the box limit: ``u = sign(a) min(mu |a|, v)`` componentwise, with
    ``mu`` solving ``g(mu) = sum_k |a_k| min(mu |a_k|, v) = demand`` (piecewise linear: ``mu |a|^2``,
    then ``v |a_big| + mu a_small^2``; infinite when ``v |a|_1 < demand``), capped at ``cap`` (eq. 12).
    """
    # (the caller scales a to |a|_inf = 1, b and the cap with it, so nothing here overflows)
    abs_a = np.abs(a)
    a_big, a_small = abs_a.max(axis=1), abs_a.min(axis=1)
    a_sq = a_big**2 + a_small**2
    with np.errstate(divide="ignore", invalid="ignore"):  # a = 0 rows are zeroed below
        mu_first = demand / a_sq
        mu_second = (demand - v * a_big) / a_small**2
        in_first = mu_first * a_big <= v
    in_second = (a_small > 0) & (demand <= v * (a_big + a_small))
    mu = np.where(in_first, mu_first, np.where(in_second, mu_second, np.inf))
    mu = np.minimum(mu, cap)
    with np.errstate(invalid="ignore"):
        magnitude = np.minimum(mu[:, None] * abs_a, np.asarray(v)[..., None] if np.ndim(v) else v)
    magnitude = np.where(abs_a > 0, magnitude, 0.0)  # inf * 0 and a = 0
    return np.sign(a) * magnitude


def osqp_solve(n_var: int, q, rows, lower, upper, *, box: bool, **settings) -> Any:
    """OSQP's result for ``min w^T w + q^T x`` over ``x = (w, [delta])`` (the first two of
    ``n_var`` variables carry the quadratic cost), ``lower <= rows x <= upper``, and with
    ``box`` also ``|w_k| <= 1`` (the box speed limit in units of ``v_max``)."""
    rows, lower, upper = list(rows), list(lower), list(upper)
    if box:  # -1 <= w_k <= 1
        rows += list(np.eye(2, n_var))
        lower += [-1.0, -1.0]
        upper += [1.0, 1.0]
    solver = osqp.OSQP()
    solver.setup(
        sp.csc_matrix(np.diag([2.0, 2.0, 0.0][:n_var])),
        np.asarray(q, dtype=np.float64),
        sp.csc_matrix(np.array(rows, dtype=np.float64)),
        np.array(lower, dtype=np.float64),
        np.array(upper, dtype=np.float64),
        **settings,
    )
    return solver.solve(raise_error=False)


def solve_halfspace_qp_osqp(
    a: np.ndarray,
    b: np.ndarray,
    v_max: float,
    *,
    speed_limit: str = "euclidean",
    slack_weight: float | np.ndarray | None = None,
    eps: float = 1e-10,
) -> np.ndarray:
    """The same QP as `solve_halfspace_qp`, solved robot by robot with OSQP.

    The box limit is a set of linear constraints of the QP. The Euclidean limit is not linear;
    as in the closed form it is applied after solving (``u`` scaled down to ``v_max``), which is
    exact whenever the speed-limited problem is feasible. An infeasible box problem (OSQP
    reports primal infeasibility) falls back to the least-violation answer ``v sign(a)``.

    OSQP works on a normalised problem -- speeds in units of ``v_max`` (``u = v_max w``), the
    constraint divided by ``|a|`` -- so its tolerance ``eps`` is relative to the speed limit;
    polishing then recovers the exact active set.
    """
    one_of("speed_limit", speed_limit, SPEED_LIMITS)
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    out = np.zeros_like(a)
    # one kappa per robot allowed (the controller scales it with log-space rows)
    kappa = None if slack_weight is None else np.broadcast_to(np.asarray(slack_weight, dtype=np.float64), (len(a),))
    settings = dict(verbose=False, eps_abs=eps, eps_rel=eps, polishing=True, max_iter=200_000)
    n_var = 2 if slack_weight is None else 3  # (w, [delta])
    for i in range(len(a)):
        norm = float(np.linalg.norm(a[i]))
        if norm == 0.0:
            continue  # the convention of the closed form: u = 0
        # a^T u + delta >= b  ->  a_hat^T w + delta' >= b / (|a| v_max), delta = |a| v_max delta'
        rows = [np.r_[a[i] / norm, [1.0] * (n_var - 2)]]
        lower, upper = [b[i] / (norm * v_max)], [np.inf]
        q = np.zeros(n_var)
        if kappa is not None:
            rows.append(np.array([0.0, 0.0, 1.0]))
            lower.append(0.0)
            upper.append(np.inf)
            # kappa delta = kappa |a| v_max delta', and the objective is divided by v_max^2
            q[2] = kappa[i] * norm / v_max
        result = osqp_solve(n_var, q, rows, lower, upper, box=speed_limit == "box", **settings)
        if result.info.status_val == 1:  # solved
            out[i] = v_max * result.x[:2]
        elif speed_limit == "box" and result.info.status_val in (3, 4):  # primal infeasible
            out[i] = v_max * np.sign(a[i])  # least violation
        else:
            raise RuntimeError(f"OSQP failed for robot {i}: {result.info.status}")
    if speed_limit == "euclidean":
        out = limit_speed(out, v_max)
    return out
