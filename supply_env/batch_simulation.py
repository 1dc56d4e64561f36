"""`supply_env.simulate` of many scenarios at once (`simulate_batch`).

The one closed loop lives in `supply_env.simulation`: `simulate` runs it on a batch of one and
`simulate_batch` on E copies, each step evaluating every copy in one
`supply_env.batch_coverage.evaluate_batch` call; copy e's `Trajectory` is the one
``simulate(scenarios[e], controller, steps, tau=tau, cost_every=cost_every[e])`` returns, bit
for bit.
"""

from __future__ import annotations

from supply_env.simulation import BATCH_CONTROLLERS, simulate_batch

__all__ = ["BATCH_CONTROLLERS", "simulate_batch"]
