"""Scripted policies for the batched env: every copy's actions from one compiled evaluate.

`BatchedLloydPolicy` is `supply_env.policies.LloydPolicy` (the `LloydController`: move to the
mass-weighted centroid of the robot's cells) for all copies of a `SupplyCoverageVectorEnv`
at once. It evaluates every copy with `supply_env.batch_coverage.evaluate_batch` and turns the
controller's velocities into actions with numpy over the batch, so its actions for copy e are
the ones `LloydPolicy` gives that copy's ParallelEnv, bit for bit
(``tests/test_batch_policies.py``).
"""

from __future__ import annotations

import numpy as np

from supply_env.batch_coverage import ScenarioBatch, evaluate_batch
from supply_env.coverage import mass_weights
from supply_env.qp import limit_speed
from supply_env.validation import optional_positive_number
from supply_env.vector import SupplyCoverageVectorEnv

__all__ = ["BatchedLloydPolicy"]


class BatchedLloydPolicy:
    """`LloydPolicy` for every copy of a vector env: ``policy()`` returns actions (E, N, 2).

    Args:
        venv: the `SupplyCoverageVectorEnv` (the policy reads its true state).
        hidden_capacity: compute the centroids with binarised capacities (`Scenario.hidden`).
        tau: quadrature accuracy (None: `evaluate`'s default, as `LloydPolicy`).
        gain: proportional gain in 1/s (None: ``1 / dt``).
    """

    def __init__(
        self,
        venv: SupplyCoverageVectorEnv,
        hidden_capacity: bool = False,
        *,
        tau: float | None = None,
        gain: float | None = None,
    ) -> None:
        if not isinstance(venv, SupplyCoverageVectorEnv):
            raise TypeError(f"venv must be a SupplyCoverageVectorEnv, got {type(venv).__name__}")
        if not isinstance(hidden_capacity, (bool, np.bool_)):
            raise TypeError(f"hidden_capacity must be a bool, got {hidden_capacity!r}")
        self.venv = venv
        self.hidden_capacity = bool(hidden_capacity)
        self.tau = optional_positive_number("tau", tau)
        self.gain = optional_positive_number("gain", gain)
        self._hidden: ScenarioBatch | None = None
        self._hidden_of: list = []

    def __call__(self, observations=None) -> np.ndarray:
        """Actions (E, N, 2) for the current state (``observations`` is ignored)."""
        venv = self.venv
        batch = self._seen_batch()
        positions = np.array(venv.positions)
        cov = evaluate_batch(batch, positions, tau=self.tau, num_threads=venv.num_threads)
        # LloydController.compute, over the batch
        assert cov.log_mass is not None  # every BatchCoverage from evaluate_batch has it
        mass = mass_weights(cov.member, cov.mass, cov.log_mass)  # (E, M, N), finite on any arena
        total = mass.sum(axis=1)  # (E, N)
        weighted = np.einsum("ejn,ejnk->enk", mass, cov.centroid)
        moving = total > 0
        target = np.where(moving[..., None], weighted / np.where(moving, total, 1.0)[..., None], positions)
        v_max = venv.v_max[:, None, None]
        gain = (1.0 / venv.dt)[:, None, None] if self.gain is None else self.gain
        u = limit_speed(gain * (target - positions), v_max)  # pyright: ignore  (v_max broadcasts per copy)
        fractions = u / v_max
        fractions[~venv.present] = 0.0
        return fractions

    def _seen_batch(self) -> ScenarioBatch:
        """The vector env's batch, or its hidden-capacity copy kept in step with it."""
        batch = self.venv.scenario_batch
        if not self.hidden_capacity:
            return batch
        current = batch.scenarios
        if self._hidden is None:
            self._hidden = ScenarioBatch(
                [sc.hidden() for sc in current], max_robots=batch.max_robots, max_demands=batch.max_demands
            )
            self._hidden_of = list(current)
        for e, sc in enumerate(current):  # copies reset since the last call
            if sc is not self._hidden_of[e]:
                self._hidden.set(e, sc.hidden())
                self._hidden_of[e] = sc
        return self._hidden
