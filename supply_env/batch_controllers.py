"""The QP controller (eq. 10) and Lloyd's move-to-centroid for every copy of a `ScenarioBatch`.

`supply_env.controllers.QPController` and `LloydController` (with their default settings: the
closed-form QP, Euclidean speed limit, no slack, no collision avoidance) computed for E copies
at once: one `supply_env.batch_coverage.evaluate_batch` call (the compiled ``prange`` over all
copies' partitions) and numpy over the padded ``[e, j, i]`` arrays. The closed form of the QP
is per robot (`supply_env.qp.solve_halfspace_qp`, docs/maths.md §7), so it is applied to every
robot of every copy in one call, with each robot's own copy's ``v_max``.

Every expression is the per-scenario controller's, elementwise, on the same float64 inputs,
so copy e's velocities are the controller's for ``batch.scenarios[e]`` alone, bit for bit
(``tests/test_batch_policies.py``). Padding rows (robots ``i >= num_robots[e]``) get 0.
"""

from __future__ import annotations

import numpy as np

from supply_env.batch_coverage import BatchCoverage, ScenarioBatch, evaluate_batch
from supply_env.controllers import ALPHAS, QPController
from supply_env.coverage import LOG_SAFE_RANGE, mass_weights
from supply_env.qp import limit_speed, solve_halfspace_qp

__all__ = ["qp_velocities_batch", "lloyd_velocities_batch", "hidden_batch"]


def hidden_batch(batch: ScenarioBatch) -> ScenarioBatch:
    """The Hidden Capacity copy (`Scenario.hidden`) of every copy of ``batch``, same padding."""
    return ScenarioBatch(
        [sc.hidden() for sc in batch.scenarios],
        max_robots=batch.max_robots,
        max_demands=batch.max_demands,
        max_vertices=batch.max_vertices,
    )


def _present(batch: ScenarioBatch) -> np.ndarray:
    return np.arange(batch.max_robots)[None, :] < batch.num_robots[:, None]


def _v_max(batch: ScenarioBatch) -> np.ndarray:
    return np.array([sc.v_max for sc in batch.scenarios], dtype=np.float64)


def qp_velocities_batch(
    batch: ScenarioBatch,
    positions: np.ndarray,
    previous_velocities: np.ndarray,
    *,
    seen: ScenarioBatch | None = None,
    time_mode: str = "paper",
    tau: float | None = None,
    alpha: str = "cbrt",
    alpha_gain: float = 1.0,
    num_threads: int | None = None,
) -> tuple[np.ndarray, BatchCoverage]:
    """`QPController.compute` of every copy: velocities (E, N, 2) and the coverage used.

    Args:
        batch: the true scenarios (their ``v_max``).
        positions, previous_velocities: (E, N, 2).
        seen: the scenarios the controller sees (`hidden_batch` for the Hidden Capacity
            baseline); None: ``batch``.
        time_mode, tau: as `QPController`.
        alpha, alpha_gain: ``"cbrt"`` (the paper's, ``-alpha(-J) = cbrt(J)``) or
            ``"linear"`` (``alpha_gain * J``).
        num_threads: threads of the compiled evaluation.

    Returns:
        ``(u, coverage)``: ``u[e]`` is ``QPController(...).velocities`` of copy e; ``coverage``
        is the evaluation of ``seen`` (with derivatives).

    Raises:
        FloatingPointError: a non-finite constraint (naming the copy and robot), as the
            controller raises.
    """
    if alpha not in ALPHAS:
        raise ValueError(f"alpha must be one of {ALPHAS}, got {alpha!r}")
    seen = batch if seen is None else seen
    cov = evaluate_batch(
        seen, positions, previous_velocities, derivatives=True, time_mode=time_mode, tau=tau, num_threads=num_threads
    )
    assert cov.dcost_dp is not None and cov.dcost_dt is not None and cov.log_mass is not None  # derivatives=True
    member = cov.member
    with np.errstate(over="ignore", invalid="ignore"):  # copies beyond float64 are redone below
        # eq. (10) left side: -sum_j dJ_i^j/dp_i (QPController.constraint, summed over the partition axis)
        a = -np.sum(np.where(member[..., None], cov.dcost_dp, 0.0), axis=1)  # (E, N, 2)
        decay = np.cbrt(cov.cost) if alpha == "cbrt" else alpha_gain * cov.cost
        # eq. (10) right side: sum_j -alpha(-J_i^j) + dJ_i^j/dt
        b = np.sum(np.where(member, decay + cov.dcost_dt, 0.0), axis=1)  # (E, N)
    # Copies with a cell mass beyond exp(+-LOG_SAFE_RANGE) (large arenas): their rows come from
    # QPController.constraint, which builds them from the log fields (docs/maths.md §11.2);
    # the closed form's answer does not change under its positive row scaling.
    extreme = np.isfinite(cov.log_mass) & (np.abs(cov.log_mass) > LOG_SAFE_RANGE)
    wide_copies = np.flatnonzero(np.any(extreme, axis=(1, 2)))
    if wide_copies.size:
        controller = QPController(
            time_mode=time_mode, tau=tau, alpha=alpha, alpha_gain=alpha_gain if alpha == "linear" else None
        )
        for e in wide_copies:
            n_e = int(seen.num_robots[e])
            con = controller.constraint(seen.scenarios[e], positions[e, :n_e], previous_velocities[e, :n_e])
            a[e], b[e] = 0.0, 0.0
            a[e, :n_e], b[e, :n_e] = con.a, con.b
    present = _present(batch)
    finite = np.isfinite(a).all(axis=-1) & np.isfinite(b)
    if not np.all(finite | ~present):
        e, i = np.argwhere(~finite & present)[0]
        raise FloatingPointError(f"copy {int(e)}: non-finite QP constraint for robot {int(i)}")
    e_count, n = present.shape
    v_max = np.broadcast_to(_v_max(batch)[:, None], (e_count, n)).reshape(-1)
    # the closed form is per robot: all robots of all copies in one call, each with its v_max
    u = solve_halfspace_qp(a.reshape(-1, 2), b.reshape(-1), v_max).reshape(e_count, n, 2)  # pyright: ignore
    assigned = np.any(member, axis=1)  # (E, N)
    return np.where(assigned[..., None], u, 0.0), cov


def lloyd_velocities_batch(
    batch: ScenarioBatch,
    positions: np.ndarray,
    *,
    seen: ScenarioBatch | None = None,
    tau: float | None = None,
    gain: float | None = None,
    num_threads: int | None = None,
) -> tuple[np.ndarray, BatchCoverage]:
    """`LloydController.compute` of every copy: velocities (E, N, 2) and the coverage used.

    ``seen`` as in `qp_velocities_batch`; ``gain`` None is ``1 / dt`` of each copy.
    """
    seen = batch if seen is None else seen
    cov = evaluate_batch(seen, positions, tau=tau, num_threads=num_threads)
    assert cov.log_mass is not None  # every BatchCoverage from evaluate_batch has it
    mass = mass_weights(cov.member, cov.mass, cov.log_mass)  # (E, M, N), finite on any arena
    total = mass.sum(axis=1)  # (E, N)
    weighted = np.einsum("ejn,ejnk->enk", mass, cov.centroid)
    moving = total > 0
    target = np.where(moving[..., None], weighted / np.where(moving, total, 1.0)[..., None], positions)
    dt = np.array([sc.dt for sc in batch.scenarios], dtype=np.float64)
    step_gain = (1.0 / dt)[:, None, None] if gain is None else gain
    u = limit_speed(step_gain * (target - positions), _v_max(batch)[:, None, None])  # pyright: ignore
    u[~_present(batch)] = 0.0
    return u, cov
