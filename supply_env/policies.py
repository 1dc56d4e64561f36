"""Scripted policies for the environments: the paper's QP controller and three baselines.

Each policy wraps one `supply_env.controllers` controller and turns its velocities into
actions, so it drops into any RL evaluation loop::

    env = supply_env.parallel_env(scenario="paper2")
    policy = QPPolicy(env)
    observations, infos = env.reset(seed=0)
    while env.agents:
        observations, rewards, terminations, truncations, infos = env.step(policy(observations))

With the PettingZoo env a policy returns ``{agent: action}``; with the single-agent
Gymnasium view (`supply_env.gym_env.SupplyCoverageEnv`, e.g. from ``gymnasium.make``) it
returns the joint action vector. Policies are *privileged*: they read the environment's true
state (scenario, positions, last velocities) through ``env.unwrapped`` rather than the
observations, exactly as the controllers in `supply_env.simulate` do, so rolling out
`QPPolicy` through the environment reproduces `supply_env.simulate` with a `QPController`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from supply_env.controllers import (
    Controller,
    LloydController,
    QPController,
    RandomController,
    StationaryController,
)
from supply_env.env import SupplyCoverageParallelEnv
from supply_env.gym_env import SupplyCoverageEnv

__all__ = ["ScriptedPolicy", "QPPolicy", "LloydPolicy", "StationaryPolicy", "RandomPolicy"]


class ScriptedPolicy:
    """A controller acting through an environment.

    Args:
        env: a `supply_env.env.SupplyCoverageParallelEnv` or `supply_env.gym_env.SupplyCoverageEnv`,
            possibly wrapped (it is reached through ``env.unwrapped``).
        controller: the `supply_env.controllers.Controller` that computes the velocities.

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
        if not isinstance(controller, Controller):
            raise TypeError(f"controller must be a supply_env.controllers.Controller, got {controller!r}")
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
        tau: the controller's quadrature accuracy; None uses `evaluate`'s default (more
            accurate and slower than the env's; pass ``env.tau`` to trade accuracy for speed).
    """

    def __init__(
        self, env: Any, hidden_capacity: bool = False, *, time_mode: str | None = None, tau: float | None = None
    ) -> None:
        base = getattr(env, "unwrapped", env)
        core = getattr(base, "parallel_env", base)
        mode = getattr(core, "time_mode", "paper") if time_mode is None else time_mode
        super().__init__(env, QPController(hidden_capacity, time_mode=mode, tau=tau))


class LloydPolicy(ScriptedPolicy):
    """Lloyd-style move to the mass-weighted centroid of the robot's cells.

    Args:
        env: the environment (see `ScriptedPolicy`).
        hidden_capacity: compute the centroids with binarised capacities.
        tau: quadrature accuracy (None: `evaluate`'s default).
        gain: proportional gain in 1/s (None: ``1 / dt``, i.e. jump to the centroid when in reach).
    """

    def __init__(
        self, env: Any, hidden_capacity: bool = False, *, tau: float | None = None, gain: float | None = None
    ) -> None:
        super().__init__(env, LloydController(hidden_capacity, tau=tau, gain=gain))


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
