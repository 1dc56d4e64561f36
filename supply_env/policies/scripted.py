"""Scripted policies for the environments: the paper's QP controller and three baselines.

Each policy wraps one `supply_env.control.controllers` controller and turns its velocities into
actions, so it drops into any RL evaluation loop::

    env = supply_env.parallel_env(scenario="paper2")
    policy = QPPolicy(env)
    observations, infos = env.reset(seed=0)
    while env.agents:
        observations, rewards, terminations, truncations, infos = env.step(policy(observations))

Policies are *privileged*: they read the environment's true state (scenario, positions, last
velocities), not the observations, so `QPPolicy` through the env reproduces `supply_env.simulate`
with a `QPController` of the same ``tau`` (by default the env's, as ``supply-env evaluate``).
The batched policies (`BatchedQPPolicy`, ...) act on every copy of a
`supply_env.envs.vector.SupplyCoverageVectorEnv` through `Controller.compute_batch`: their
actions for copy e are the single policy's on that copy, bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from supply_env.control.controllers import (
    Controller,
    LloydController,
    QPController,
    RandomController,
    StationaryController,
)
from supply_env.envs.gym import SupplyCoverageEnv
from supply_env.envs.parallel import SupplyCoverageParallelEnv
from supply_env.envs.vector import SupplyCoverageVectorEnv
from supply_env.utils.validation import instance

__all__ = [
    "ScriptedPolicy",
    "QPPolicy",
    "LloydPolicy",
    "StationaryPolicy",
    "RandomPolicy",
    "BatchedScriptedPolicy",
    "BatchedQPPolicy",
    "BatchedLloydPolicy",
    "BatchedStationaryPolicy",
    "BatchedRandomPolicy",
]


def _qp_controller(env: Any, hidden_capacity: bool, time_mode: str | None, tau: float | None) -> QPController:
    """The controller of `QPPolicy` and `BatchedQPPolicy`: the env's time model unless given."""
    mode = getattr(env, "time_mode", "paper") if time_mode is None else time_mode
    return QPController(hidden_capacity, time_mode=mode, tau=_env_tau(env, tau))


def _core_of(env: Any) -> Any:
    """The ParallelEnv behind ``env`` (a wrapper's ``unwrapped``, the Gymnasium view's ``parallel_env``)."""
    base = getattr(env, "unwrapped", env)
    return getattr(base, "parallel_env", base)


def _env_tau(env: Any, tau: float | None) -> float | None:
    """A controller's quadrature accuracy: ``tau`` if given, else the env's own (as ``supply-env evaluate``)."""
    return getattr(env, "tau", None) if tau is None else tau


class ScriptedPolicy:
    """A controller acting through an environment.

    Args:
        env: a `supply_env.envs.parallel.SupplyCoverageParallelEnv` or `supply_env.envs.gym.SupplyCoverageEnv`,
            possibly wrapped (it is reached through ``env.unwrapped``).
        controller: the `supply_env.control.controllers.Controller` that computes the velocities.

    Calling the policy returns the actions for the environment's *current* state; the
    ``observations`` argument is accepted so the policy fits RL loops, and is not used.
    """

    def __init__(self, env: Any, controller: Controller) -> None:
        base = getattr(env, "unwrapped", env)
        if isinstance(base, SupplyCoverageEnv):
            self._core, self._joint = base.parallel_env, True
        elif isinstance(base, SupplyCoverageParallelEnv):
            self._core, self._joint = base, False
        else:
            raise TypeError(
                "env must be a supply_env SupplyCoverageParallelEnv or SupplyCoverageEnv (or wrap one), "
                f"got {type(env).__name__}"
            )
        instance("controller", controller, Controller, "a supply_env.control.controllers.Controller")
        self.env = env
        self.controller = controller

    def velocities(self) -> np.ndarray:
        """(N, 2) velocities the controller commands at the current state."""
        core = self._core
        return self.controller.velocities(core.scenario, core.positions, core.velocities)

    def actions(self) -> dict[str, np.ndarray] | np.ndarray:
        """Actions for the current state: a dict per live agent, or the joint vector.

        Absent robots of a fixed roster (and empty slots of the joint vector) get zeros, which
        the env ignores; the actions are float64, so that the env reproduces
        `supply_env.simulate` exactly."""
        core = self._core
        fractions = self.velocities() / core.scenario.v_max
        if self._joint:
            joint = np.zeros((len(core.possible_agents), 2))
            joint[: len(fractions)] = fractions
            return joint.ravel()
        actions = {agent: np.zeros(2) for agent in core.agents}
        for i, agent in enumerate(core.present_agents):
            if agent in actions:
                actions[agent] = fractions[i].copy()
        return actions

    def __call__(self, observations: Any = None) -> dict[str, np.ndarray] | np.ndarray:
        """Actions for the current state (``observations`` is ignored, see the class doc)."""
        return self.actions()

    def reset(self, seed: Any = None) -> None:
        """Rewind the controller's randomness (only `RandomPolicy` has any)."""
        self.controller.reset(seed)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.controller!r})"


class QPPolicy(ScriptedPolicy):
    """The paper's minimum-energy QP controller (eq. 10) as a policy.

    Reads the true state: scenario, positions and the robots' last realised velocities (the
    QP's time derivatives model the other robots' motion with them). Through the env it
    reproduces ``supply_env.simulate(scenario, QPController(...), steps)`` step for step.

    Args:
        env: the environment (see `ScriptedPolicy`).
        hidden_capacity: the paper's Hidden Capacity baseline: the controller sees
            binarised supplies and demands (the reward still uses the true ones).
        time_mode: time-derivative model; None uses the env's ``time_mode``.
        tau: the controller's quadrature accuracy; None uses the env's ``tau`` (as
            ``supply-env evaluate``'s ``qp`` does, so both give the same numbers).
    """

    def __init__(
        self, env: Any, hidden_capacity: bool = False, *, time_mode: str | None = None, tau: float | None = None
    ) -> None:
        super().__init__(env, _qp_controller(_core_of(env), hidden_capacity, time_mode, tau))


class LloydPolicy(ScriptedPolicy):
    """Lloyd-style move to the mass-weighted centroid of the robot's cells.

    Args:
        env: the environment (see `ScriptedPolicy`).
        hidden_capacity: compute the centroids with binarised capacities.
        tau: quadrature accuracy (None: the env's ``tau``, as `QPPolicy`).
        gain: proportional gain in 1/s (None: ``1 / dt``, i.e. jump to the centroid when in reach).
    """

    def __init__(
        self, env: Any, hidden_capacity: bool = False, *, tau: float | None = None, gain: float | None = None
    ) -> None:
        super().__init__(env, LloydController(hidden_capacity, tau=_env_tau(_core_of(env), tau), gain=gain))


class StationaryPolicy(ScriptedPolicy):
    """Every robot stays put (zero actions): the do-nothing reference."""

    def __init__(self, env: Any) -> None:
        super().__init__(env, StationaryController())


class RandomPolicy(ScriptedPolicy):
    """Velocities uniform on the speed disk, independently per robot and step.

    Robots in no partition stay put (as for every controller). All randomness comes from
    ``seed`` (None: fresh OS entropy); `reset` rewinds to it.

    Args:
        env: the environment (see `ScriptedPolicy`).
        seed: int, ``np.random.SeedSequence`` or ``np.random.Generator``, or None.
    """

    def __init__(self, env: Any, seed: Any = None) -> None:
        seed = np.random.SeedSequence() if seed is None else seed
        super().__init__(env, RandomController(seed))


class BatchedScriptedPolicy:
    """A controller acting on every copy of a vector env (`ScriptedPolicy` over the batch).

    Args:
        venv: the `SupplyCoverageVectorEnv` (the policy reads its true state: scenarios,
            positions, last velocities).
        controller: the `supply_env.control.controllers.Controller`; its `Controller.compute_batch`
            computes the velocities of all copies.
    """

    def __init__(self, venv: SupplyCoverageVectorEnv, controller: Controller) -> None:
        instance("venv", venv, SupplyCoverageVectorEnv, "a SupplyCoverageVectorEnv", show_type=True)
        instance("controller", controller, Controller, "a supply_env.control.controllers.Controller")
        self.venv = venv
        self.controller = controller

    def velocities(self) -> np.ndarray:
        """(E, N, 2) commanded velocities at the env's current state (absent slots 0)."""
        venv = self.venv
        positions, velocities = np.array(venv.positions), np.array(venv.velocities)
        return self.controller.compute_batch(
            venv.scenario_batch, positions, velocities, num_threads=venv.num_threads
        ).velocities

    def __call__(self, observations: Any = None) -> np.ndarray:
        """Actions (E, N, 2) for the current state (``observations`` is ignored)."""
        fractions = self.velocities() / self.venv.v_max[:, None, None]  # ScriptedPolicy.actions
        fractions[~self.venv.present] = 0.0
        return fractions

    def reset(self, seeds: Any = None) -> None:
        """Rewind any randomness (only `BatchedRandomPolicy` has any)."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(num_envs={self.venv.num_envs}, {self.controller!r})"


class BatchedQPPolicy(BatchedScriptedPolicy):
    """`QPPolicy` (the QP controller of eq. 10) for every copy of the vector env ``venv``; the
    other arguments are `QPPolicy`'s."""

    def __init__(
        self,
        venv: SupplyCoverageVectorEnv,
        hidden_capacity: bool = False,
        *,
        time_mode: str | None = None,
        tau: float | None = None,
    ) -> None:
        super().__init__(venv, _qp_controller(venv, hidden_capacity, time_mode, tau))


class BatchedLloydPolicy(BatchedScriptedPolicy):
    """`LloydPolicy` for every copy of the vector env ``venv``; the other arguments are
    `LloydPolicy`'s."""

    def __init__(
        self,
        venv: SupplyCoverageVectorEnv,
        hidden_capacity: bool = False,
        *,
        tau: float | None = None,
        gain: float | None = None,
    ) -> None:
        super().__init__(venv, LloydController(hidden_capacity, tau=_env_tau(venv, tau), gain=gain))


class BatchedStationaryPolicy(BatchedScriptedPolicy):
    """Every robot of every copy stays put (zero actions)."""

    def __init__(self, venv: SupplyCoverageVectorEnv) -> None:
        super().__init__(venv, StationaryController())


class BatchedRandomPolicy(BatchedScriptedPolicy):
    """E `RandomPolicy`s: velocities uniform on the speed disk, one generator per copy.

    Args:
        venv: the vector env.
        seeds: one seed per copy (int, SeedSequence or Generator), or None for fresh entropy;
            `reset(seeds)` re-seeds them (e.g. with each copy's episode seed).
    """

    def __init__(self, venv: SupplyCoverageVectorEnv, seeds: Sequence[Any] | None = None) -> None:
        super().__init__(venv, StationaryController())  # replaced by one RandomController per copy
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
        # no coverage work: copy e's draws come from copy e's generator, as RandomController's
        venv = self.venv
        out = np.zeros((venv.num_envs, venv.num_agents, 2))
        positions = np.array(venv.positions)
        for e, (controller, scenario) in enumerate(zip(self._controllers, venv.scenarios)):
            n = scenario.num_robots
            out[e, :n] = controller.velocities(scenario, positions[e, :n])
        return out

    def __repr__(self) -> str:
        return f"{type(self).__name__}(num_envs={self.venv.num_envs})"
