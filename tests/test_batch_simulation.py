"""simulate_batch: copy e's trajectory does not depend on E or on the other copies.

`simulate` is the same loop on a batch of one, so these tests also pin `simulate` as the
one-copy case of `simulate_batch`.
"""

from __future__ import annotations

import numpy as np
import pytest

from supply_env.control.controllers import LloydController, QPController
from supply_env.control.simulation import Trajectory, Unicycle, simulate, simulate_batch
from supply_env.problem import scenarios

SETTINGS = {
    "qp": ("qp", False, {}),
    "qp-hidden": ("qp", True, {}),
    "qp-linear": ("qp", False, {"alpha": "linear", "alpha_gain": 2.0}),
    "lloyd": ("lloyd", False, {}),
    "lloyd-hidden": ("lloyd", True, {}),
}
TAU = 16.0
FIELDS = ("positions", "velocities", "commands", "headings", "supplies", "demands")


def _draws():
    # variable teams (paper 1, two sizes) and both Table I scenarios in one batch
    return [scenarios.paper(1, seed=s) for s in (3, 4)] + [scenarios.paper(2, seed=5)]


def _assert_same(got: Trajectory, want: Trajectory) -> None:
    assert got.scenario is want.scenario and got.tau == want.tau and got.delivery == want.delivery
    for name in FIELDS:
        a, b = getattr(got, name), getattr(want, name)
        assert (a is None) == (b is None), name
        if a is not None:
            assert np.array_equal(a, b), name
    assert np.array_equal(got.total_cost, want.total_cost, equal_nan=True)


@pytest.mark.parametrize("setting", sorted(SETTINGS))
def test_each_copy_is_independent_of_the_batch(setting):
    """Copy e of a batch of three (mixed team sizes, per-copy ``cost_every``) is the same
    trajectory as the batch of that copy alone and as the batch in the reverse order."""
    kind, hidden, extra = SETTINGS[setting]
    draws, every, steps = _draws(), [1, 3, 2], 6
    kwargs = dict(hidden_capacity=hidden, tau=TAU, controller_tau=TAU, **extra)
    together = simulate_batch(draws, kind, steps, cost_every=every, **kwargs)
    backwards = simulate_batch(draws[::-1], kind, steps, cost_every=every[::-1], **kwargs)[::-1]
    assert len({sc.num_robots for sc in draws}) > 1
    for e, (sc, k) in enumerate(zip(draws, every)):
        (alone,) = simulate_batch([sc], kind, steps, cost_every=k, **kwargs)
        _assert_same(together[e], alone)
        _assert_same(backwards[e], alone)
        # values: J recorded where due (every step when the controller evaluates the true
        # scenario at the reported tau), finite, and the robots really moved
        recorded = np.isfinite(alone.total_cost)
        assert recorded[0] and recorded[-1]
        assert np.all(recorded) or hidden
        assert np.max(np.abs(alone.positions[-1] - alone.positions[0])) > 0.0


def test_simulate_is_the_batch_of_one():
    """`simulate` with the controller `simulate_batch` builds gives that copy's trajectory."""
    sc = _draws()[2]
    (batched,) = simulate_batch([sc], "qp", 5, tau=TAU, controller_tau=TAU, cost_every=2)
    _assert_same(simulate(sc, QPController(tau=TAU), 5, tau=TAU, cost_every=2), batched)
    (batched,) = simulate_batch([sc], "lloyd", 5, hidden_capacity=True, tau=24.0, controller_tau=TAU)
    _assert_same(simulate(sc, LloydController(True, tau=TAU), 5, tau=24.0), batched)


def test_unicycles_and_delivery_are_per_copy():
    """Unicycle headings and delivered quantities of copy e do not depend on the others; with
    delivery the recorded demand never grows and the cost is eq. (9) on what is left."""
    draws, steps = _draws(), 8
    for options in (dict(dynamics=Unicycle(k_omega=3.0)), dict(delivery=True)):
        together = simulate_batch(draws, "qp", steps, tau=TAU, controller_tau=TAU, **options)
        for sc, traj in zip(draws, together):
            (alone,) = simulate_batch([sc], "qp", steps, tau=TAU, controller_tau=TAU, **options)
            _assert_same(traj, alone)
            if "delivery" in options:
                assert traj.demands is not None
                assert np.all(np.diff(traj.demand_remaining) <= 0.0)
            else:
                assert traj.headings is not None and np.all(np.abs(traj.headings) <= np.pi)


def test_bad_arguments_are_named():
    draw = [scenarios.paper(2, seed=0)]
    with pytest.raises(ValueError, match="controller must be one of"):
        simulate_batch(draw, "random", 2)
    with pytest.raises(ValueError, match="alpha must be one of"):
        simulate_batch(draw, "qp", 2, alpha="sqrt")
    with pytest.raises(ValueError, match="cost_every"):
        simulate_batch(draw, "qp", 2, cost_every=0)
    with pytest.raises(TypeError, match="dynamics must be"):
        simulate_batch(draw, "qp", 2, dynamics="unicycle")  # type: ignore[arg-type]
