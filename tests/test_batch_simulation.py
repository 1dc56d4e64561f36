"""simulate_batch gives every copy simulate's trajectory, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from supply_env import scenarios
from supply_env.batch_simulation import simulate_batch
from supply_env.controllers import LloydController, QPController
from supply_env.simulation import simulate

SETTINGS = {
    "qp": ("qp", False, {}),
    "qp-hidden": ("qp", True, {}),
    "qp-linear": ("qp", False, {"alpha": "linear", "alpha_gain": 2.0}),
    "lloyd": ("lloyd", False, {}),
    "lloyd-hidden": ("lloyd", True, {}),
}


def _controller(kind, hidden, tau, extra):
    if kind == "lloyd":
        return LloydController(hidden_capacity=hidden, tau=tau)
    return QPController(hidden_capacity=hidden, tau=tau, **extra)


@pytest.mark.parametrize("setting", sorted(SETTINGS))
def test_simulate_batch_equals_simulate_per_copy(setting):
    kind, hidden, extra = SETTINGS[setting]
    tau, steps = 16.0, 6
    # variable teams (paper 1) and both Table I scenarios in one batch; J every step, every 3rd
    draws = [scenarios.paper(1, seed=s) for s in (3, 4)] + [scenarios.paper(2, seed=5)]
    every = [1, 3, 2]
    got = simulate_batch(
        draws, kind, steps, hidden_capacity=hidden, tau=tau, controller_tau=tau, cost_every=every, **extra
    )
    assert len({sc.num_robots for sc in draws}) > 1
    for sc, k, traj in zip(draws, every, got):
        want = simulate(sc, _controller(kind, hidden, tau, extra), steps, tau=tau, cost_every=k)
        assert traj.scenario is sc and traj.tau == want.tau
        for name in ("positions", "velocities", "commands"):
            assert np.array_equal(getattr(traj, name), getattr(want, name)), name
        assert np.array_equal(traj.total_cost, want.total_cost, equal_nan=True)
        assert np.isfinite(traj.total_cost[-1])
        assert np.max(np.abs(traj.positions[-1] - traj.positions[0])) > 0.0  # the robots moved


def test_bad_arguments_are_named():
    draw = [scenarios.paper(2, seed=0)]
    with pytest.raises(ValueError, match="controller must be one of"):
        simulate_batch(draw, "random", 2)
    with pytest.raises(ValueError, match="alpha must be one of"):
        simulate_batch(draw, "qp", 2, alpha="sqrt")
    with pytest.raises(ValueError, match="cost_every"):
        simulate_batch(draw, "qp", 2, cost_every=0)
