"""The QP controller (eq. 10) and Lloyd's move-to-centroid for every copy of a `ScenarioBatch`.

Function views of `supply_env.controllers.QPController.compute_batch` and
`LloydController.compute_batch`, where the one implementation lives: copy e's velocities are
the controller's for ``batch.scenarios[e]`` alone, bit for bit; padding rows (robots
``i >= num_robots[e]``) get 0.
"""

from __future__ import annotations

import numpy as np

from supply_env.batch_coverage import BatchCoverage, ScenarioBatch
from supply_env.controllers import LloydController, QPController, hidden_batch

__all__ = ["qp_velocities_batch", "lloyd_velocities_batch", "hidden_batch"]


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
    gain = alpha_gain if alpha == "linear" else None
    controller = QPController(time_mode=time_mode, tau=tau, alpha=alpha, alpha_gain=gain)
    return _run(controller, batch, positions, previous_velocities, seen, num_threads)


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
    return _run(LloydController(tau=tau, gain=gain), batch, positions, None, seen, num_threads)


def _run(controller, batch, positions, previous_velocities, seen, num_threads) -> tuple[np.ndarray, BatchCoverage]:
    out = controller.compute_batch(batch, positions, previous_velocities, seen=seen, num_threads=num_threads)
    assert out.coverage is not None  # known capacities: the evaluation of ``seen``
    return out.velocities, out.coverage
