"""`supply_env.simulate` of many scenarios at once: every copy's controller in one compiled call.

`simulate_batch` runs E closed-loop simulations of the same controller setting (the QP of
eq. (10) or Lloyd, known or hidden capacities) side by side. Each step evaluates every copy's
coverage in one `supply_env.batch_coverage.evaluate_batch` call
(`supply_env.batch_controllers`), moves all robots with the single-integrator step of eq. (4)
(`supply_env.motion.keep_inside`, one call per distinct region) and records ``J`` exactly where
`simulate` records it. Copy e's `Trajectory` is the one ``simulate(scenarios[e], controller,
steps, tau=tau, cost_every=cost_every[e])`` returns, bit for bit
(``tests/test_batch_simulation.py``).

Covered: single integrators, fixed quantities (no delivery), the QP with the closed form, the
Euclidean speed limit, no slack and no collision avoidance (alpha ``"cbrt"`` or ``"linear"``),
and Lloyd with its default gain. Anything else runs through `simulate`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from supply_env.batch_controllers import hidden_batch, lloyd_velocities_batch, qp_velocities_batch
from supply_env.batch_coverage import ScenarioBatch, evaluate_batch
from supply_env.controllers import ALPHAS
from supply_env.motion import keep_inside
from supply_env.scenario import Scenario
from supply_env.simulation import Trajectory
from supply_env.validation import optional_positive_number, positive_int

__all__ = ["BATCH_CONTROLLERS", "simulate_batch"]

BATCH_CONTROLLERS = ("qp", "lloyd")
"""Controllers `simulate_batch` runs: `QPController` and `LloydController` (default settings)."""


def simulate_batch(
    scenarios: Sequence[Scenario],
    controller: str,
    steps: int,
    *,
    hidden_capacity: bool = False,
    tau: float | None = None,
    controller_tau: float | None = None,
    alpha: str = "cbrt",
    alpha_gain: float = 1.0,
    cost_every: int | Sequence[int] = 1,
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
        alpha, alpha_gain: the QP's class-K function (``"cbrt"``, or ``"linear"`` with its gain).
        cost_every: `simulate`'s ``cost_every``, one for all or one per copy.
        num_threads: threads of the compiled evaluations.
    """
    scenarios = list(scenarios)
    if controller not in BATCH_CONTROLLERS:
        raise ValueError(f"controller must be one of {BATCH_CONTROLLERS}, got {controller!r}")
    if alpha not in ALPHAS:
        raise ValueError(f"alpha must be one of {ALPHAS}, got {alpha!r}")
    steps = positive_int("steps", steps, minimum=0)
    tau = optional_positive_number("tau", tau)
    controller_tau = optional_positive_number("controller_tau", controller_tau)
    every = np.broadcast_to(np.asarray(cost_every), (len(scenarios),)).astype(np.int64)
    for k in every:
        positive_int("cost_every", int(k), minimum=1)
    batch = ScenarioBatch(scenarios)
    seen = hidden_batch(batch) if hidden_capacity else None
    e_count, n = batch.num_copies, batch.max_robots
    present = np.arange(n)[None, :] < batch.num_robots[:, None]
    dt = np.array([sc.dt for sc in scenarios])[:, None, None]
    groups = _region_groups(scenarios)

    positions = np.zeros((steps + 1, e_count, n, 2))
    for e, sc in enumerate(scenarios):
        positions[0, e, : sc.num_robots] = sc.positions
    realised = np.zeros((steps, e_count, n, 2))
    commands = np.zeros((steps, e_count, n, 2))
    cost = np.full((steps + 1, e_count), np.nan)
    previous = np.zeros((e_count, n, 2))
    # simulate reuses the controller's own evaluation of the true scenario (same tau) as J
    own_cost = not hidden_capacity and controller_tau == tau
    for t in range(steps):
        p = positions[t]
        if controller == "qp":
            u, cov = qp_velocities_batch(
                batch, p, previous, seen=seen, tau=controller_tau, alpha=alpha, alpha_gain=alpha_gain,
                num_threads=num_threads,
            )  # fmt: skip
        else:
            u, cov = lloyd_velocities_batch(batch, p, seen=seen, tau=controller_tau, num_threads=num_threads)
        if own_cost:
            cost[t] = cov.total_cost
        else:
            due = t % every == 0
            if np.any(due):
                part = batch.take(np.flatnonzero(due))
                cost[t, due] = evaluate_batch(part, p[due], tau=tau, num_threads=num_threads).total_cost
        commands[t] = u
        proposed = p + dt * u  # supply_env.motion.step_positions of every copy
        moved = proposed.copy()
        for rows, scenario in groups:
            mask = present & rows[:, None]
            moved[mask] = keep_inside(scenario, proposed[mask])
        moved[~present] = 0.0
        positions[t + 1] = moved
        previous = (moved - p) / dt
        realised[t] = previous
    cost[steps] = evaluate_batch(batch, positions[steps], tau=tau, num_threads=num_threads).total_cost
    out = []
    for e, sc in enumerate(scenarios):
        k = sc.num_robots
        out.append(
            Trajectory(
                scenario=sc,
                positions=positions[:, e, :k].copy(),
                velocities=realised[:, e, :k].copy(),
                commands=commands[:, e, :k].copy(),
                total_cost=cost[:, e].copy(),
                tau=tau,
            )
        )
    return out


def _region_groups(scenarios: list[Scenario]) -> list[tuple[np.ndarray, Scenario]]:
    """(copies mask, a scenario of that region) per distinct region: `keep_inside` projects
    each point on its own, so copies sharing a region share the call."""
    keys = [sc.region.tobytes() for sc in scenarios]
    groups = []
    for key in dict.fromkeys(keys):
        rows = np.array([k == key for k in keys])
        groups.append((rows, scenarios[int(np.argmax(rows))]))
    return groups
