"""The quadrature rules themselves, and the accuracy the controller sees at the env's tau.

The area rule (Xiao-Gimbutas, degree 25) is a table; these tests are what makes it trusted:
every monomial up to its degree integrated exactly, positive weights, points inside. The
QP-velocity test holds the environment's default accuracy to issue 14's 1e-5 ``v_max``.
"""

from __future__ import annotations

from math import factorial

import numpy as np
import pytest

from supply_env.control.controllers import QPController
from supply_env.control.simulation import simulate
from supply_env.envs.parallel import ENV_TAU
from supply_env.maths import quadrature
from supply_env.maths._compiled import loops
from supply_env.problem import scenarios


def _monomial_errors(points, weights, degree):
    """Relative error of sum w u^a v^b against a! b! / (a + b + 2)! for every a + b == degree."""
    u, v = points[:, 0], points[:, 1]
    out = []
    for a in range(degree + 1):
        b = degree - a
        exact = factorial(a) * factorial(b) / factorial(a + b + 2)
        out.append(abs(float(np.sum(weights * u**a * v**b)) - exact) / exact)
    return np.array(out)


@pytest.mark.parametrize(
    ("rule", "size", "degree"),
    [(quadrature.area_rule(), 120, quadrature.AREA_DEGREE), (quadrature.wide_rule(), 159, quadrature.WIDE_DEGREE)],
    ids=["area", "wide"],
)
def test_triangle_rules_are_exact_to_their_degree_with_positive_weights_inside(rule, size, degree):
    assert (quadrature.AREA_DEGREE, quadrature.WIDE_DEGREE) == (25, 29)
    assert rule.shape == (size, 3) and rule.flags.c_contiguous and not rule.flags.writeable
    points, weights = rule[:, :2], rule[:, 2]
    assert np.all(weights > 0)
    assert np.all(points > 0) and np.all(points.sum(axis=1) < 1)
    for d in range(degree + 1):
        # ~150 terms of size <= 1/2 each: rounding ~1e-15 relative; a wrong digit in the table
        # shows as >= 1e-13
        assert _monomial_errors(points, weights, d).max() < 1e-13, d
    # and no more: one degree beyond is beyond the rule (the check above can fail)
    assert _monomial_errors(points, weights, degree + 1).max() > 1e-10


def test_subdivisions_take_the_plan_with_fewer_points():
    """n = ceil(B h / span) sub-triangles per side of the area rule (120 points) against
    m = ceil(B h / wide_span) of the wide rule (159): the fewer points win, the area rule
    whenever n = 1. B = G here (one kernel: no sharpness), B h = x span exactly."""
    x = np.array([0.5, 1.1, 1.5, 2.5, 3.5, 8.5])
    corners = np.tile(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), (len(x), 1, 1))
    longest = np.full(len(x), np.sqrt(2.0))
    span = 10.0
    bound = x * span / longest
    triangles = loops.Triangles(corners, np.zeros(len(x), np.int64), bound, longest)
    edge = np.zeros(0)
    rules = loops.Quadrature(quadrature.area_rule(), quadrature.wide_rule(), edge, edge, span, 1.25 * span, 40.0)
    n_sub, wide = loops.subdivisions(triangles, np.zeros((3, 1)), rules)
    # x = 1.1: one wide (159) < 4 x 120; x = 1.5: 4 x 159 > 4 x 120; x = 2.5: 4 x 159 < 9 x 120 ...
    np.testing.assert_array_equal(n_sub, [1, 1, 2, 2, 3, 7])
    np.testing.assert_array_equal(wide, [False, True, False, True, True, True])


def test_area_rule_matches_its_kernel_layout():
    rule = quadrature.area_rule()
    points, weights = quadrature.triangle_rule()
    assert rule.shape == (120, 3) and rule.flags.c_contiguous and not rule.flags.writeable
    np.testing.assert_array_equal(rule[:, :2], points)
    np.testing.assert_array_equal(rule[:, 2], weights)


@pytest.mark.parametrize("order", [2, 5, 10])
def test_collapsed_gauss_rule_degree(order):
    points, weights = quadrature.collapsed_gauss_rule(order)
    assert len(weights) == order * order
    assert _monomial_errors(points, weights, 2 * order - 1).max() < 1e-13


def test_piece_nats_is_linear_in_tau():
    assert quadrature.piece_nats(10.0) == pytest.approx(10.0 * quadrature.PIECE_NATS_PER_TAU)
    assert quadrature.piece_nats(2.0) * 8 == pytest.approx(quadrature.piece_nats(16.0))


@pytest.mark.slow
def test_qp_velocities_at_the_env_tau_within_1e5_vmax():
    """Issue 14: at the env's tau the QP controller's velocities (known and hidden capacity)
    stay within 1e-5 v_max of a tight evaluation (tau = 2, itself within ~1e-9 v_max of
    tau = 1), on states along QP trajectories of both paper scenarios.

    Measured (docs/accuracy.md): worst 3.5e-6 v_max at tau = 24 over 32 such states (the
    old rule at the old env tau 16: 1.3e-5 / 2.7e-5), a ~3-fold margin.
    """
    worst = 0.0
    for k in (1, 2):
        for seed in (0, 1):
            sc = scenarios.paper(k, seed=seed)
            traj = simulate(sc, QPController(tau=ENV_TAU), 33, tau=ENV_TAU)
            for step in (0, 10, 33):
                p = traj.positions[step]
                prev = traj.velocities[step - 1] if step > 0 else np.zeros((sc.num_robots, 2))
                for hidden in (False, True):
                    coarse = QPController(hidden_capacity=hidden, tau=ENV_TAU).velocities(sc, p, prev)
                    tight = QPController(hidden_capacity=hidden, tau=2.0).velocities(sc, p, prev)
                    worst = max(worst, float(np.abs(coarse - tight).max()) / sc.v_max)
    assert worst <= 1e-5, worst
