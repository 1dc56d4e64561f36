"""Deterministic closed-loop simulation of a controller on a scenario.

One step (``dt = scenario.dt``), for single-integrator robots (eq. 4, the paper's model)::

    u_t     = controller.velocities(scenario, p_t, v_{t-1})        # v_{-1} = 0
    p_{t+1} = step_positions(scenario, p_t, u_t)                   # p_t + dt u_t, kept in Q
    v_t     = (p_{t+1} - p_t) / dt                                 # what the robots really did

``v_t`` is the next step's ``previous_velocities``; it differs from ``u_t`` only for a robot
whose step was projected back into the region, or for `Unicycle` robots. `simulate_batch` runs
E such loops with one `evaluate_batch` call per step; `simulate` is the same loop on a batch of one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from supply_env.control.controllers import ALPHAS, Controller, LloydController, QPController
from supply_env.control.delivery import Delivery, as_delivery, deliver, with_quantities
from supply_env.control.motion import (
    BOUNDARY_MARGIN,
    keep_inside_batch,
    project_to_region,
    step_positions,
    step_positions_batch,
)
from supply_env.maths.coverage import ScenarioBatch, evaluate_batch
from supply_env.problem.scenario import Scenario
from supply_env.utils.validation import instance, optional_positive_number, positive_int, positive_number

# step_positions, project_to_region, BOUNDARY_MARGIN: supply_env.control.motion's, re-exported
__all__ = [
    "BATCH_CONTROLLERS",
    "Trajectory",
    "Unicycle",
    "simulate",
    "simulate_batch",
    "step_positions",
    "project_to_region",
    "pairwise_min_distance",
    "BOUNDARY_MARGIN",
]


@dataclass(frozen=True)
class Unicycle:
    """Unicycle robots driven by the paper's steering law (section V; atan2, docs/maths.md §9).

    For heading ``th`` and planar command ``u``::

        v = k_v [cos th, sin th] u,    omega = k_omega atan2([-sin th, cos th] u, [cos th, sin th] u)
        p' = p + dt v [cos th, sin th]  (kept in Q),    th' = th + dt omega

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
        """Steering law: linear speeds ``v`` (..., N) and turn rates ``omega`` (..., N) for
        headings (..., N) and desired planar velocities (..., N, 2)."""
        forward = np.stack([np.cos(headings), np.sin(headings)], axis=-1)
        left = np.stack([-np.sin(headings), np.cos(headings)], axis=-1)
        along = np.einsum("...k,...k->...", forward, desired)
        across = np.einsum("...k,...k->...", left, desired)
        # atan2, not the paper's atan(across / along), which loses the quadrant (docs/maths.md §9)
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
        delivery: the `supply_env.control.delivery.Delivery` simulated, or None.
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
        controller: any `supply_env.control.controllers.Controller`.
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
        delivery: None (the paper: fixed quantities) or a `supply_env.control.delivery.Delivery`
            (also True or a mapping of its fields): supplies are handed over and demands used
            up after every move; the controller and the cost see the current quantities.

    Returns:
        A `Trajectory`.
    """
    instance("controller", controller, Controller, "a supply_env.control.controllers.Controller")
    instance("scenario", scenario, Scenario, "a supply_env.Scenario", show_type=True)
    args = _checked([scenario], steps, tau, dynamics, cost_every, delivery)
    controller.reset(seed)
    return _rollout([scenario], controller, *args, None)[0]


BATCH_CONTROLLERS = ("qp", "lloyd")
"""Controller names `simulate_batch` builds: `QPController` and `LloydController`."""


def simulate_batch(
    scenarios: Sequence[Scenario],
    controller: str,
    steps: int,
    *,
    hidden_capacity: bool = False,
    tau: float | None = None,
    controller_tau: float | None = None,
    alpha="cbrt",
    alpha_gain: float = 1.0,
    cost_every: int | Sequence[int] = 1,
    dynamics: Unicycle | None = None,
    delivery: Delivery | None = None,
    num_threads: int | None = None,
) -> list[Trajectory]:
    """`simulate` of every scenario under one controller setting; one `Trajectory` per copy.

    Args:
        scenarios: the E true scenarios (robots start at their ``positions``).
        controller: ``"qp"`` (``QPController(hidden_capacity, tau=controller_tau, alpha=...,
            alpha_gain=...)``) or ``"lloyd"`` (``LloydController(hidden_capacity,
            tau=controller_tau)``).
        steps: steps of each scenario's ``dt``.
        hidden_capacity: the Hidden Capacity baseline (the controllers see `Scenario.hidden`).
        tau: accuracy of the reported cost, as `simulate`'s.
        controller_tau: the controller's accuracy (the reproduction uses ``tau`` for both).
        alpha, alpha_gain: the QP's class-K function (as `QPController`; the gain only with
            ``"linear"``).
        cost_every: `simulate`'s ``cost_every``, one for all or one per copy.
        dynamics, delivery: as `simulate`'s, for every copy.
        num_threads: threads of the compiled evaluations.
    """
    scenarios = list(scenarios)
    if controller not in BATCH_CONTROLLERS:
        raise ValueError(f"controller must be one of {BATCH_CONTROLLERS}, got {controller!r}")
    if not callable(alpha) and alpha not in ALPHAS:
        raise ValueError(f"alpha must be one of {ALPHAS} or a callable, got {alpha!r}")
    args = _checked(scenarios, steps, tau, dynamics, cost_every, delivery)
    controller_tau = optional_positive_number("controller_tau", controller_tau)
    if controller == "qp":
        gain = alpha_gain if alpha == "linear" else None
        built: Controller = QPController(hidden_capacity, tau=controller_tau, alpha=alpha, alpha_gain=gain)
    else:
        built = LloydController(hidden_capacity, tau=controller_tau)
    return _rollout(scenarios, built, *args, num_threads)


def _checked(
    scenarios: list[Scenario], steps, tau, dynamics, cost_every, delivery
) -> tuple[int, float | None, Unicycle | None, np.ndarray, Delivery | None]:
    """The checked ``(steps, tau, dynamics, every, delivery)`` of `_rollout`; ``every`` (E,)."""
    steps = positive_int("steps", steps, minimum=0)
    tau = optional_positive_number("tau", tau)
    instance("dynamics", dynamics, Unicycle, "None or a Unicycle", allow_none=True)
    try:
        each = np.broadcast_to(np.asarray(cost_every, dtype=object), (len(scenarios),))
    except ValueError:
        raise ValueError(
            f"cost_every must be one int or one per scenario ({len(scenarios)}), got {cost_every!r}"
        ) from None
    every = np.array([positive_int("cost_every", k, minimum=1) for k in each], dtype=np.int64)
    return steps, tau, dynamics, every, as_delivery(delivery)


def _rollout(
    scenarios: list[Scenario],
    controller: Controller,
    steps: int,
    tau: float | None,
    dynamics: Unicycle | None,
    every: np.ndarray,
    delivery: Delivery | None,
    num_threads: int | None,
) -> list[Trajectory]:
    """The closed loop of the module docstring for every copy (arguments checked by `_checked`)."""
    batch = ScenarioBatch(scenarios)
    e_count, n = batch.num_copies, batch.max_robots
    present = np.arange(n)[None, :] < batch.num_robots[:, None]
    dt = np.array([sc.dt for sc in scenarios])
    regions = _one_per_region(scenarios)
    current = list(scenarios)  # each copy's quantities change with delivery

    positions = np.zeros((steps + 1, e_count, n, 2))
    realised = np.zeros((steps, e_count, n, 2))
    commands = np.zeros((steps, e_count, n, 2))
    cost = np.full((steps + 1, e_count), np.nan)
    supplies = [np.empty((steps + 1, *sc.supplies.shape)) for sc in scenarios]  # recorded with delivery only
    demands = [np.empty((steps + 1, *sc.demands.shape)) for sc in scenarios]
    for e, sc in enumerate(scenarios):
        positions[0, e, : sc.num_robots] = sc.positions
        supplies[e][0], demands[e][0] = sc.supplies, sc.demands
    headings = None
    if dynamics is not None:
        headings = np.zeros((steps + 1, e_count, n))
        for e, sc in enumerate(scenarios):
            headings[0, e, : sc.num_robots] = dynamics.headings(sc.num_robots)
    previous = np.zeros((e_count, n, 2))

    for t in range(steps):
        p = positions[t]
        out = controller.compute_batch(batch, p, previous, num_threads=num_threads)
        if out.coverage is not None and out.tau == tau:  # the controller's own evaluation
            cost[t] = out.coverage.total_cost
        else:
            due = t % every == 0
            if np.any(due):
                part = batch if np.all(due) else batch.take(np.flatnonzero(due))
                cost[t, due] = evaluate_batch(part, p[due], tau=tau, num_threads=num_threads).total_cost
        u = out.velocities
        commands[t] = u
        if headings is None:
            positions[t + 1] = step_positions_batch(regions, p, u, dt, present)
        else:
            assert dynamics is not None  # headings are allocated with the dynamics
            theta = headings[t]
            speed, turn = dynamics.commands(theta, u)
            forward = np.stack([np.cos(theta), np.sin(theta)], axis=-1)
            positions[t + 1] = keep_inside_batch(regions, p + dt[:, None, None] * speed[..., None] * forward, present)
            headings[t + 1] = np.angle(np.exp(1j * (theta + dt[:, None] * turn)))  # wrap to (-pi, pi]
        previous = (positions[t + 1] - p) / dt[:, None, None]
        realised[t] = previous
        if delivery is not None:  # hand over at the new positions; step t + 1 sees what is left
            for e, sc in enumerate(current):
                sc = current[e] = with_quantities(sc, deliver(sc, positions[t + 1, e, : sc.num_robots], delivery))
                batch.set(e, sc)
                supplies[e][t + 1], demands[e][t + 1] = sc.supplies, sc.demands
    cost[steps] = evaluate_batch(batch, positions[steps], tau=tau, num_threads=num_threads).total_cost
    return [
        Trajectory(
            scenario=sc,
            positions=positions[:, e, : sc.num_robots].copy(),
            velocities=realised[:, e, : sc.num_robots].copy(),
            commands=commands[:, e, : sc.num_robots].copy(),
            total_cost=cost[:, e].copy(),
            headings=None if headings is None else headings[:, e, : sc.num_robots].copy(),
            tau=tau,
            supplies=supplies[e] if delivery is not None else None,
            demands=demands[e] if delivery is not None else None,
            delivery=delivery,
        )
        for e, sc in enumerate(scenarios)
    ]


def _one_per_region(scenarios: list[Scenario]) -> list[Scenario]:
    """Per copy, the first scenario with its region: `keep_inside_batch` makes one call per
    distinct object, so copies sharing a region share the call."""
    first: dict[bytes, Scenario] = {}
    return [first.setdefault(sc.region.tobytes(), sc) for sc in scenarios]
