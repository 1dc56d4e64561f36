"""Scripted policies for the batched env: every copy's actions from one compiled evaluate.

The policies of `supply_env.policies` for all copies of a `SupplyCoverageVectorEnv` at once;
``policy()`` returns the actions (E, N, 2) for the env's current state:

* `BatchedQPPolicy` -- `QPPolicy`, the paper's QP controller (eq. 10), known or hidden
  capacities (`supply_env.batch_controllers.qp_velocities_batch`);
* `BatchedLloydPolicy` -- `LloydPolicy` (`lloyd_velocities_batch`);
* `BatchedStationaryPolicy`, `BatchedRandomPolicy` -- the two references (no coverage work;
  the random one keeps one generator per copy, as E `RandomPolicy`s would).

Each reads the vector env's true state (scenarios, positions, last velocities) as the
per-env policies read the ParallelEnv's, evaluates every copy in one compiled call and turns
the velocities into actions (``u / v_max``) with numpy over the batch, so its actions for copy
e are the ones the per-env policy gives that copy's ParallelEnv, bit for bit
(``tests/test_batch_policies.py``). Absent robot slots get 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from supply_env.batch_controllers import lloyd_velocities_batch, qp_velocities_batch
from supply_env.batch_coverage import ScenarioBatch
from supply_env.controllers import RandomController
from supply_env.coverage import TIME_MODES
from supply_env.validation import one_of, optional_positive_number
from supply_env.vector import SupplyCoverageVectorEnv

__all__ = [
    "BatchedScriptedPolicy",
    "BatchedQPPolicy",
    "BatchedLloydPolicy",
    "BatchedStationaryPolicy",
    "BatchedRandomPolicy",
]


class BatchedScriptedPolicy:
    """Base class: a controller acting on every copy of a vector env.

    Args:
        venv: the `SupplyCoverageVectorEnv` (the policy reads its true state).
        hidden_capacity: the controller sees binarised capacities (`Scenario.hidden`).

    Subclasses implement `velocities` ((E, N, 2), absent slots 0).
    """

    def __init__(self, venv: SupplyCoverageVectorEnv, hidden_capacity: bool = False) -> None:
        if not isinstance(venv, SupplyCoverageVectorEnv):
            raise TypeError(f"venv must be a SupplyCoverageVectorEnv, got {type(venv).__name__}")
        if not isinstance(hidden_capacity, (bool, np.bool_)):
            raise TypeError(f"hidden_capacity must be a bool, got {hidden_capacity!r}")
        self.venv = venv
        self.hidden_capacity = bool(hidden_capacity)
        self._hidden: ScenarioBatch | None = None
        self._hidden_of: list = []

    def velocities(self) -> np.ndarray:
        """(E, N, 2) commanded velocities at the env's current state."""
        raise NotImplementedError

    def __call__(self, observations: Any = None) -> np.ndarray:
        """Actions (E, N, 2) for the current state (``observations`` is ignored)."""
        fractions = self.velocities() / self.venv.v_max[:, None, None]  # ScriptedPolicy.actions
        fractions[~self.venv.present] = 0.0
        return fractions

    def reset(self, seeds: Any = None) -> None:
        """Rewind any randomness (only `BatchedRandomPolicy` has any)."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(num_envs={self.venv.num_envs}, hidden_capacity={self.hidden_capacity})"

    def _seen_batch(self) -> ScenarioBatch | None:
        """None (the env's own batch), or its hidden-capacity copy kept in step with it."""
        if not self.hidden_capacity:
            return None
        batch = self.venv.scenario_batch
        current = batch.scenarios
        if self._hidden is None:
            self._hidden = ScenarioBatch(
                [sc.hidden() for sc in current],
                max_robots=batch.max_robots,
                max_demands=batch.max_demands,
                max_vertices=batch.max_vertices,
            )
            self._hidden_of = list(current)
        for e, sc in enumerate(current):  # copies reset since the last call
            if sc is not self._hidden_of[e]:
                self._hidden.set(e, sc.hidden())
                self._hidden_of[e] = sc
        return self._hidden


class BatchedQPPolicy(BatchedScriptedPolicy):
    """`supply_env.policies.QPPolicy` (the QP controller of eq. 10) for every copy.

    Args:
        venv: the vector env.
        hidden_capacity: the Hidden Capacity baseline (the controller sees binarised supplies
            and demands; the reward still uses the true ones).
        time_mode: time-derivative model; None uses the env's ``time_mode``.
        tau: the controller's quadrature accuracy (None: `evaluate`'s default, as `QPPolicy`).
    """

    def __init__(
        self,
        venv: SupplyCoverageVectorEnv,
        hidden_capacity: bool = False,
        *,
        time_mode: str | None = None,
        tau: float | None = None,
    ) -> None:
        super().__init__(venv, hidden_capacity)
        self.time_mode = one_of("time_mode", venv.time_mode if time_mode is None else time_mode, TIME_MODES)
        self.tau = optional_positive_number("tau", tau)

    def velocities(self) -> np.ndarray:
        venv = self.venv
        u, _ = qp_velocities_batch(
            venv.scenario_batch,
            np.array(venv.positions),
            np.array(venv.velocities),
            seen=self._seen_batch(),
            time_mode=self.time_mode,
            tau=self.tau,
            num_threads=venv.num_threads,
        )
        return u


class BatchedLloydPolicy(BatchedScriptedPolicy):
    """`supply_env.policies.LloydPolicy` for every copy.

    Args:
        venv: the vector env.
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
        super().__init__(venv, hidden_capacity)
        self.tau = optional_positive_number("tau", tau)
        self.gain = optional_positive_number("gain", gain)

    def velocities(self) -> np.ndarray:
        venv = self.venv
        u, _ = lloyd_velocities_batch(
            venv.scenario_batch,
            np.array(venv.positions),
            seen=self._seen_batch(),
            tau=self.tau,
            gain=self.gain,
            num_threads=venv.num_threads,
        )
        return u


class BatchedStationaryPolicy(BatchedScriptedPolicy):
    """Every robot of every copy stays put (zero actions)."""

    def __init__(self, venv: SupplyCoverageVectorEnv) -> None:
        super().__init__(venv)

    def velocities(self) -> np.ndarray:
        return np.zeros((self.venv.num_envs, self.venv.num_agents, 2))


class BatchedRandomPolicy(BatchedScriptedPolicy):
    """E `RandomPolicy`s: velocities uniform on the speed disk, one generator per copy.

    Args:
        venv: the vector env.
        seeds: one seed per copy (int, SeedSequence or Generator), or None for fresh entropy;
            `reset(seeds)` re-seeds them (e.g. with each copy's episode seed).
    """

    def __init__(self, venv: SupplyCoverageVectorEnv, seeds: Sequence[Any] | None = None) -> None:
        super().__init__(venv)
        if seeds is None:
            seeds = [np.random.SeedSequence() for _ in range(venv.num_envs)]
        self._controllers = [RandomController(s) for s in self._check_seeds(seeds)]

    def _check_seeds(self, seeds: Sequence[Any]) -> list[Any]:
        seeds = list(seeds)
        if len(seeds) != self.venv.num_envs:
            raise ValueError(f"seeds must hold num_envs = {self.venv.num_envs} seeds, got {len(seeds)}")
        return seeds

    def reset(self, seeds: Any = None) -> None:
        """Rewind every copy's generator (None) or re-seed them (one seed per copy)."""
        if seeds is None:
            for controller in self._controllers:
                controller.reset()
            return
        for controller, seed in zip(self._controllers, self._check_seeds(seeds)):
            controller.reset(seed)

    def velocities(self) -> np.ndarray:
        # no coverage work: the draws are per copy, as RandomController makes them
        venv = self.venv
        out = np.zeros((venv.num_envs, venv.num_agents, 2))
        positions = np.array(venv.positions)
        for e, (controller, scenario) in enumerate(zip(self._controllers, venv.scenarios)):
            n = scenario.num_robots
            out[e, :n] = controller.velocities(scenario, positions[e, :n])
        return out
