"""Deterministic closed-loop simulation of a controller on a scenario.

One step (``dt = scenario.dt``), for single-integrator robots (eq. 4, the paper's model)::

    u_t     = controller.velocities(scenario, p_t, v_{t-1})        # v_{-1} = 0
    p_{t+1} = step_positions(scenario, p_t, u_t)                   # p_t + dt u_t, kept in Q
    v_t     = (p_{t+1} - p_t) / dt                                 # what the robots really did

``v_t`` is what the next step's controller receives as ``previous_velocities`` (the QP's time
derivatives model the other robots' motion with it); it differs from ``u_t`` only for a
robot whose step was projected back into the region, or for unicycle robots.

With `Unicycle` dynamics the planar command ``u_t`` is turned into the paper's steering law
(section V, with atan2, docs/maths.md §9)::

    v     = k_v [cos th, sin th] u_t
    omega = k_omega atan2([-sin th, cos th] u_t, [cos th, sin th] u_t)
    p_{t+1} = p_t + dt v [cos th, sin th]   (kept in Q),   th_{t+1} = th_t + dt omega

The reported cost is always ``J`` of eq. (9) with the *true* capacities, whatever the
controller sees (the Hidden Capacity baseline sees binarised ones).

With ``delivery=`` (`supply_env.delivery.Delivery`, beyond the paper) the quantities change
too: after the move to ``p_{t+1}`` each robot within reach of a demand hands over supply
(`supply_env.delivery.deliver`), and step ``t + 1``'s controller and cost see the remaining
supplies and demands. The trajectory records them at every step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from supply_env.controllers import Controller
from supply_env.coverage import evaluate
from supply_env.delivery import Delivery, as_delivery, deliver, with_quantities
from supply_env.motion import BOUNDARY_MARGIN, keep_inside, project_to_region, step_positions
from supply_env.scenario import Scenario
from supply_env.validation import instance, optional_positive_number, positive_int, positive_number

# step_positions, project_to_region and BOUNDARY_MARGIN live in supply_env.motion (re-exported here)
__all__ = [
    "Trajectory",
    "Unicycle",
    "simulate",
    "step_positions",
    "project_to_region",
    "pairwise_min_distance",
    "BOUNDARY_MARGIN",
]


@dataclass(frozen=True)
class Unicycle:
    """Unicycle robots driven by the paper's steering law (section V; atan2, docs/maths.md §9).

    Args:
        k_v: linear-velocity gain (dimensionless; 1 keeps ``|v| <= |u| <= v_max``).
        k_omega: angular gain in 1/s (heading error decays like ``exp(-k_omega t)`` for small
            errors; keep ``k_omega * dt < 2`` for a stable discrete update).
        initial_headings: (N,) headings in radians at t = 0; None: all 0 (facing +x).
    """

    k_v: float = 1.0
    k_omega: float = 2.0
    initial_headings: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("k_v", "k_omega"):
            positive_number(f"Unicycle.{name}", getattr(self, name))

    def headings(self, num_robots: int) -> np.ndarray:
        """(N,) initial headings."""
        if self.initial_headings is None:
            return np.zeros(num_robots)
        headings = np.asarray(self.initial_headings, dtype=np.float64)
        if headings.shape != (num_robots,) or not np.all(np.isfinite(headings)):
            raise ValueError(f"Unicycle.initial_headings must be {num_robots} finite angles, got {headings!r}")
        return headings

    def commands(self, headings: np.ndarray, desired: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Steering law: linear speeds ``v`` (N,) and turn rates ``omega`` (N,) for the
        desired planar velocities (N, 2)."""
        forward = np.stack([np.cos(headings), np.sin(headings)], axis=1)
        left = np.stack([-np.sin(headings), np.cos(headings)], axis=1)
        along = np.einsum("nk,nk->n", forward, desired)
        across = np.einsum("nk,nk->n", left, desired)
        # atan2, not atan(across / along): the ratio loses the quadrant (a command behind the
        # robot would turn it the wrong way) and divides by zero for a sideways command
        return self.k_v * along, self.k_omega * np.arctan2(across, along)


@dataclass(frozen=True)
class Trajectory:
    """A simulated episode of ``steps`` steps.

    Attributes:
        scenario: the (true) scenario simulated.
        positions: (steps + 1, N, 2) positions, ``positions[0]`` the initial ones.
        velocities: (steps, N, 2) realised velocities ``(p_{t+1} - p_t) / dt``.
        commands: (steps, N, 2) the controller's commanded velocities ``u_t``.
        total_cost: (steps + 1,) ``J`` of eq. (9) with the true capacities at each step.
        headings: (steps + 1, N) unicycle headings, or None for single integrators.
        tau: quadrature accuracy of ``total_cost`` (None: `evaluate`'s default).
        supplies: (steps + 1, N, K) what the robots carry at each step, with delivery (else None).
        demands: (steps + 1, M, K) what the demands still ask for at each step, with delivery
            (else None); ``total_cost[t]`` is eq. (9) on ``supplies[t]``, ``demands[t]``.
        delivery: the `supply_env.delivery.Delivery` simulated, or None.
    """

    scenario: Scenario
    positions: np.ndarray
    velocities: np.ndarray
    commands: np.ndarray
    total_cost: np.ndarray
    headings: np.ndarray | None = None
    tau: float | None = None
    supplies: np.ndarray | None = None
    demands: np.ndarray | None = None
    delivery: Delivery | None = None

    @property
    def steps(self) -> int:
        """Number of steps simulated."""
        return len(self.velocities)

    @property
    def times(self) -> np.ndarray:
        """(steps + 1,) time of every recorded state, in seconds."""
        return self.scenario.dt * np.arange(self.steps + 1)

    @property
    def final_cost(self) -> float:
        """``J`` at the last step."""
        return float(self.total_cost[-1])

    @property
    def demand_remaining(self) -> np.ndarray:
        """(steps + 1,) total demand still unmet at each step (constant without delivery)."""
        if self.demands is None:
            return np.full(self.steps + 1, float(self.scenario.demands.sum()))
        return self.demands.sum(axis=(1, 2))

    @property
    def time_to_meet(self) -> float:
        """Time (s) of the first step at which every demand is met; inf if never."""
        met = np.flatnonzero(self.demand_remaining <= 0.0)
        return float(met[0] * self.scenario.dt) if met.size else float("inf")

    def min_distance(self) -> np.ndarray:
        """(steps + 1,) smallest distance between any two robots at each step (inf if N = 1)."""
        return pairwise_min_distance(self.positions)


def pairwise_min_distance(positions: np.ndarray) -> np.ndarray:
    """Smallest pairwise distance per frame of (..., N, 2) positions (inf for N < 2)."""
    positions = np.asarray(positions, dtype=np.float64)
    n = positions.shape[-2]
    if n < 2:
        return np.full(positions.shape[:-2], np.inf)
    diff = positions[..., :, None, :] - positions[..., None, :, :]
    dist = np.sqrt(np.einsum("...k,...k->...", diff, diff))
    upper = np.triu_indices(n, k=1)
    return dist[..., upper[0], upper[1]].min(axis=-1)


def simulate(
    scenario: Scenario,
    controller: Controller,
    steps: int,
    *,
    tau: float | None = None,
    dynamics: Unicycle | None = None,
    seed=None,
    cost_every: int = 1,
    delivery: Delivery | None = None,
) -> Trajectory:
    """Run ``controller`` on ``scenario`` for ``steps`` steps of ``scenario.dt``.

    Deterministic: the controller is `reset` first (``seed`` is passed on; None rewinds a
    `RandomController` to its construction state), and everything else is a pure function
    of the inputs.

    Args:
        scenario: the true scenario; the robots start at ``scenario.positions``.
        controller: any `supply_env.controllers.Controller`.
        steps: number of steps (>= 0).
        tau: quadrature accuracy of the reported cost (None: `evaluate`'s default). When it
            equals the controller's ``tau`` and the controller evaluated the true scenario
            anyway (known capacities), that evaluation's ``total_cost`` is reused.
        dynamics: None for single integrators (eq. 4), or a `Unicycle`.
        seed: passed to ``controller.reset``.
        cost_every: evaluate ``J`` at least every this many steps (and always at the first
            and last step); entries not evaluated are NaN. Steps where the controller already
            evaluated the true scenario (known capacities, same ``tau``) are always recorded, so
            this only saves work for hidden capacities, random or stationary robots. The
            trajectory itself does not depend on it.
        delivery: None (the paper: fixed quantities) or a `supply_env.delivery.Delivery`
            (also True or a mapping of its fields): supplies are handed over and demands used
            up after every move; the controller and the cost see the current quantities.

    Returns:
        A `Trajectory`.
    """
    steps = positive_int("steps", steps, minimum=0)
    instance("controller", controller, Controller, "a supply_env.controllers.Controller")
    instance("scenario", scenario, Scenario, "a supply_env.Scenario", show_type=True)
    tau = optional_positive_number("tau", tau)
    instance("dynamics", dynamics, Unicycle, "None or a Unicycle", allow_none=True)
    cost_every = positive_int("cost_every", cost_every, minimum=1)
    delivery = as_delivery(delivery)
    n, dt = scenario.num_robots, scenario.dt
    controller.reset(seed)
    initial = scenario
    supplies = demands = None
    if delivery is not None:
        supplies = np.empty((steps + 1, *scenario.supplies.shape))
        demands = np.empty((steps + 1, *scenario.demands.shape))
        supplies[0], demands[0] = scenario.supplies, scenario.demands

    positions = np.empty((steps + 1, n, 2))
    realised = np.empty((steps, n, 2))
    commands = np.empty((steps, n, 2))
    cost = np.full(steps + 1, np.nan)
    headings = None
    if dynamics is not None:
        headings = np.empty((steps + 1, n))
        headings[0] = dynamics.headings(n)
    positions[0] = scenario.positions
    previous = np.zeros((n, 2))

    for t in range(steps):
        p = positions[t]
        out = controller.compute(scenario, p, previous)
        if out.coverage is not None and out.tau == tau:  # the controller's own evaluation
            cost[t] = out.coverage.total_cost
        elif t % cost_every == 0:
            cost[t] = evaluate(scenario, p, tau=tau).total_cost
        u = out.velocities
        commands[t] = u
        if dynamics is None:
            positions[t + 1] = step_positions(scenario, p, u)
        else:
            assert headings is not None  # allocated with the dynamics
            theta = headings[t]
            speed, turn = dynamics.commands(theta, u)
            forward = np.stack([np.cos(theta), np.sin(theta)], axis=1)
            positions[t + 1] = keep_inside(scenario, p + dt * speed[:, None] * forward)
            headings[t + 1] = np.angle(np.exp(1j * (theta + dt * turn)))  # wrap to (-pi, pi]
        previous = (positions[t + 1] - p) / dt
        realised[t] = previous
        if delivery is not None:  # hand over at the new positions; step t + 1 sees what is left
            scenario = with_quantities(scenario, deliver(scenario, positions[t + 1], delivery))
            assert supplies is not None and demands is not None  # allocated with the delivery
            supplies[t + 1], demands[t + 1] = scenario.supplies, scenario.demands
    cost[steps] = evaluate(scenario, positions[steps], tau=tau).total_cost
    return Trajectory(
        scenario=initial,
        positions=positions,
        velocities=realised,
        commands=commands,
        total_cost=cost,
        headings=headings,
        tau=tau,
        supplies=supplies,
        demands=demands,
        delivery=delivery,
    )
