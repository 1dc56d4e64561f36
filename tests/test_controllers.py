"""Controllers: the eq. (10) QP (closed form vs OSQP, constraint, gradient), baselines."""

from __future__ import annotations

import numpy as np
import pytest

from supply_env import Scenario
from supply_env.control.controllers import (
    LloydController,
    QPController,
    RandomController,
    StationaryController,
    solve_halfspace_qp,
    solve_halfspace_qp_osqp,
)
from supply_env.control.safety import CollisionAvoidance
from supply_env.control.simulation import simulate
from supply_env.maths.coverage import ScenarioBatch, evaluate
from supply_env.problem import scenarios

TAU = 16.0  # coarse quadrature keeps the tests fast; the identities below hold at any tau
V = 0.1


def random_halfspaces(seed: int, n: int = 300):
    """Constraint normals over many magnitudes, with b of both signs."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, 2)) * 10.0 ** rng.uniform(-3, 3, size=(n, 1))
    # b / |a| (the unconstrained speed) spread around v_max, some negative
    speed = rng.uniform(-0.5, 2.0, size=n) * V
    b = speed * np.linalg.norm(a, axis=1)
    a[:5, 1] = 0.0  # axis-aligned normals: one box component exactly zero
    return a, b


# ------------------------------------------------------------------ closed form vs OSQP ---
@pytest.mark.parametrize("speed_limit", ["euclidean", "box"])
@pytest.mark.parametrize("slack_weight", [None, 0.3])
def test_closed_form_agrees_with_osqp(speed_limit, slack_weight):
    a, b = random_halfspaces(0)
    closed = solve_halfspace_qp(a, b, V, speed_limit=speed_limit, slack_weight=slack_weight)
    numeric = solve_halfspace_qp_osqp(a, b, V, speed_limit=speed_limit, slack_weight=slack_weight)
    # OSQP runs on the normalised problem (speeds ~ v_max); 1e-8 absolute is the contract
    np.testing.assert_allclose(closed, numeric, rtol=0, atol=1e-8)


@pytest.mark.parametrize("speed_limit", ["euclidean", "box"])
def test_controller_backends_agree_on_paper_scenarios(speed_limit):
    for number in (1, 2):
        sc = scenarios.paper(number, seed=3)
        previous = np.random.default_rng(1).uniform(-V, V, size=(sc.num_robots, 2))
        kwargs = dict(tau=TAU, speed_limit=speed_limit)
        closed = QPController(**kwargs).velocities(sc, sc.positions, previous)
        numeric = QPController(backend="osqp", **kwargs).velocities(sc, sc.positions, previous)
        np.testing.assert_allclose(closed, numeric, rtol=0, atol=1e-8)


def test_euclidean_closed_form_is_the_projection_formula():
    a, b = random_halfspaces(1)
    u = solve_halfspace_qp(a, b, V)
    a_sq = np.sum(a * a, axis=1)
    free = np.maximum(b, 0.0)[:, None] / a_sq[:, None] * a  # docs/maths.md §7
    speed = np.linalg.norm(free, axis=1)
    expected = free * np.minimum(1.0, V / np.maximum(speed, 1e-300))[:, None]
    np.testing.assert_allclose(u, expected, rtol=1e-14, atol=0)


def test_box_solution_satisfies_kkt():
    a, b = random_halfspaces(2)
    u = solve_halfspace_qp(a, b, V, speed_limit="box")
    assert np.all(np.abs(u) <= V * (1 + 1e-14))
    feasible = b <= V * np.abs(a).sum(axis=1)
    lhs = np.sum(a * u, axis=1)
    # feasible: the constraint is active (b > 0) or u = 0 (b <= 0)
    active = feasible & (b > 0)
    np.testing.assert_allclose(lhs[active], b[active], rtol=1e-12)
    assert np.all(u[b <= 0] == 0)
    # infeasible: the least-violation corner v sign(a)
    np.testing.assert_array_equal(u[~feasible], V * np.sign(a[~feasible]))


@pytest.mark.parametrize("speed_limit", ["euclidean", "box"])
@pytest.mark.parametrize("slack_weight", [None, 0.3])
def test_solution_is_invariant_to_scaling_the_constraint(speed_limit, slack_weight):
    # a^T u >= b and (c a)^T u >= c b are the same half-space; |a| reaches 1e53 on the hardware
    # arena, so the solver must not form |a|^2 (the slack weight is per unit of b: scale it too)
    a, b = random_halfspaces(3, n=50)
    base = solve_halfspace_qp(a, b, V, speed_limit=speed_limit, slack_weight=slack_weight)
    for c in (1e-200, 1e200):
        kappa = None if slack_weight is None else slack_weight / c
        scaled = solve_halfspace_qp(c * a, c * b, V, speed_limit=speed_limit, slack_weight=kappa)
        np.testing.assert_allclose(scaled, base, rtol=1e-12, atol=1e-15)


def test_zero_normal_gives_zero_velocity():
    u = solve_halfspace_qp(np.zeros((2, 2)), np.array([1.0, -1.0]), V)
    np.testing.assert_array_equal(u, np.zeros((2, 2)))
    u = solve_halfspace_qp(np.zeros((2, 2)), np.array([1.0, -1.0]), V, speed_limit="box")
    np.testing.assert_array_equal(u, np.zeros((2, 2)))


# ------------------------------------------------------------------ eq. (10) on scenarios ---
def _states():
    """(scenario, positions, previous velocities) at the start and part-way along a run."""
    out = []
    for number, seed in ((1, 0), (1, 4), (2, 1)):
        sc = scenarios.paper(number, seed=seed)
        traj = simulate(sc, QPController(tau=TAU), 30, tau=TAU)
        out.append((sc, sc.positions, np.zeros((sc.num_robots, 2))))
        out.append((sc, traj.positions[-1], traj.velocities[-1]))
    return out


STATES = _states()


@pytest.mark.parametrize("state", range(len(STATES)))
def test_constraint_holds_whenever_feasible_under_speed_limit(state):
    sc, p, prev = STATES[state]
    ctrl = QPController(tau=TAU)
    con = ctrl.constraint(sc, p, prev)
    u = ctrl.velocities(sc, p, prev)
    norm = np.linalg.norm(con.a, axis=1)
    needed = np.maximum(con.b, 0.0) / np.where(norm > 0, norm, np.inf)  # min speed along a
    feasible = con.assigned & (needed <= sc.v_max)
    lhs = np.sum(con.a * u, axis=1)
    # a^T u >= b up to rounding of the closed form (a few ulps of |a| |u|)
    slack = lhs - con.b
    assert np.all(slack[feasible] >= -1e-12 * (norm * np.linalg.norm(u, axis=1) + np.abs(con.b))[feasible])
    # where infeasible the robot moves at full speed straight along a (least violation)
    infeasible = con.assigned & ~feasible
    np.testing.assert_allclose(np.linalg.norm(u[infeasible], axis=1), sc.v_max, rtol=1e-12)
    cosine = lhs[infeasible] / (norm[infeasible] * sc.v_max)
    np.testing.assert_allclose(cosine, 1.0, rtol=1e-12)
    assert np.all(np.linalg.norm(u, axis=1) <= sc.v_max * (1 + 1e-12))


def test_constraint_sums_alpha_per_partition():
    # b = sum_j cbrt(J_i^j) (+ dJ/dt = 0 here), not cbrt(sum_j J_i^j): eq. (10) sums alpha over j
    sc = scenarios.paper(1, seed=2)
    con = QPController(tau=TAU, time_mode="none").constraint(sc, sc.positions)
    cov = evaluate(sc, sc.positions, tau=TAU)
    expected = np.sum(np.where(cov.member, np.cbrt(cov.cost), 0.0), axis=0)
    np.testing.assert_allclose(con.b, expected, rtol=1e-12)
    two_partitions = cov.member.sum(axis=0) == 2
    assert np.any(two_partitions)
    assert np.all(con.b[two_partitions] > np.cbrt(cov.cost.sum(axis=0))[two_partitions])


def test_constraint_normal_is_minus_gradient_of_robot_cost():
    # a_i = -d/dp_i sum_j J_i^j: compare with central differences of the computed costs
    sc = scenarios.paper(2, seed=1)
    tau = 2.0  # accurate quadrature: its error enters the difference quotient divided by h
    con = QPController(tau=tau).constraint(sc, sc.positions)
    h = 1e-4
    for i in (0, 4, 9):
        gradient = np.zeros(2)
        for k in range(2):
            step = np.zeros_like(sc.positions)
            step[i, k] = h
            plus = evaluate(sc, sc.positions + step, tau=tau).cost[:, i].sum()
            minus = evaluate(sc, sc.positions - step, tau=tau).cost[:, i].sum()
            gradient[k] = (plus - minus) / (2 * h)
        # O(h^2) truncation plus quadrature error / h: 1e-3 relative is generous for both,
        # and a sign or summation error would be O(1)
        np.testing.assert_allclose(con.a[i], -gradient, rtol=1e-3, atol=1e-3 * np.linalg.norm(gradient))


def test_hidden_capacity_changes_velocities():
    sc = scenarios.paper(1, seed=0)
    known = QPController(tau=TAU).velocities(sc, sc.positions)
    hidden = QPController(hidden_capacity=True, tau=TAU).velocities(sc, sc.positions)
    assert np.max(np.abs(known - hidden)) > 1e-3 * sc.v_max
    # the baseline is exactly the paper's controller on the binarised scenario
    np.testing.assert_array_equal(hidden, QPController(tau=TAU).velocities(sc.hidden(), sc.positions))


def test_hidden_capacity_is_identity_on_binary_capacities():
    sc = scenarios.paper(1, seed=0).hidden()  # all s, d already in {0, 1}
    known = QPController(tau=TAU).velocities(sc, sc.positions)
    hidden = QPController(hidden_capacity=True, tau=TAU).velocities(sc, sc.positions)
    np.testing.assert_array_equal(known, hidden)


def _scenario_with_idle_robot() -> Scenario:
    # robot 2 carries only resource 1, which nobody demands: it is in no partition (eq. 5)
    return Scenario(
        region=scenarios.SQUARE,
        demand_locations=[[-0.5, -0.5], [0.5, 0.5]],
        demands=[[10.0, 0.0], [5.0, 0.0]],
        supplies=[[3.0, 0.0], [4.0, 1.0], [0.0, 7.0]],
        positions=[[0.1, 0.2], [-0.3, 0.4], [0.6, -0.6]],
    )


@pytest.mark.parametrize(
    "controller",
    [
        QPController(tau=TAU),
        QPController(tau=TAU, speed_limit="box"),
        LloydController(tau=TAU),
        RandomController(seed=0),
        StationaryController(),
    ],
    ids=repr,
)
def test_robot_in_no_partition_stays(controller):
    sc = _scenario_with_idle_robot()
    u = controller.velocities(sc, sc.positions)
    np.testing.assert_array_equal(u[2], [0.0, 0.0])
    assert u.shape == (3, 2) and u.dtype == np.float64


# ------------------------------------------------------------------ other controllers ---
def test_lloyd_moves_to_mass_weighted_centroid():
    sc = scenarios.paper(1, seed=5)
    cov = evaluate(sc, sc.positions, tau=TAU)
    mass = np.where(cov.member, cov.mass, 0.0)
    target = np.einsum("jn,jnk->nk", mass, cov.centroid) / mass.sum(axis=0)[:, None]
    gain = 1e-3  # small enough that nobody saturates: u = gain (target - p) exactly
    u = LloydController(tau=TAU, gain=gain).velocities(sc, sc.positions)
    np.testing.assert_allclose(u, gain * (target - sc.positions), rtol=1e-12, atol=1e-15)
    fast = LloydController(tau=TAU).velocities(sc, sc.positions)
    assert np.all(np.linalg.norm(fast, axis=1) <= sc.v_max * (1 + 1e-12))
    direction = np.sum(fast * (target - sc.positions), axis=1)
    assert np.all(direction > 0)


def test_random_controller_is_seeded_uniform_disc():
    sc = scenarios.paper(2, seed=0)
    ctrl = RandomController(seed=7)
    first = np.array([ctrl.velocities(sc, sc.positions) for _ in range(3)])
    ctrl.reset()
    again = np.array([ctrl.velocities(sc, sc.positions) for _ in range(3)])
    np.testing.assert_array_equal(first, again)
    generator = np.random.default_rng(7)
    from_generator = RandomController(seed=generator).velocities(sc, sc.positions)
    np.testing.assert_array_equal(from_generator, first[0])
    # uniform on the disc: |u|^2 / v^2 is uniform on [0, 1] (mean 1/2, sd 1/sqrt(12))
    samples = np.concatenate([ctrl.velocities(sc, sc.positions) for _ in range(2000)])
    assert np.all(np.any(samples != 0, axis=1))  # every robot of scenario 2 is in a partition
    r2 = np.sum(samples**2, axis=1) / sc.v_max**2
    assert np.all(r2 <= 1.0 + 1e-12)
    assert abs(r2.mean() - 0.5) < 5 / np.sqrt(12 * len(r2))
    assert abs(samples.mean(axis=0)).max() < 5 * sc.v_max / np.sqrt(4 * len(r2))


def test_stationary_controller():
    sc = scenarios.paper(1, seed=0)
    np.testing.assert_array_equal(StationaryController().velocities(sc, sc.positions), 0.0)


# ------------------------------------------------------------------ alpha of eq. (10) ---
def test_alpha_options_set_the_right_side():
    """b_i = sum_j -alpha(-J_i^j): cbrt(J), gain * J, or the callable's value (time_mode none)."""
    sc = scenarios.paper(1, seed=2)
    cov = evaluate(sc, sc.positions, tau=TAU)
    cost = np.where(cov.member, cov.cost, 0.0)
    for alpha, gain, expected in [
        ("cbrt", None, np.cbrt(cost)),
        ("linear", None, cost),
        ("linear", 0.25, 0.25 * cost),
        (lambda x: -np.sqrt(-x), None, np.sqrt(cost)),
    ]:
        con = QPController(tau=TAU, time_mode="none", alpha=alpha, alpha_gain=gain).constraint(sc, sc.positions)
        np.testing.assert_allclose(con.b, np.where(cov.member, expected, 0.0).sum(axis=0), rtol=1e-12)


def test_linear_alpha_speed_is_invariant_to_the_density_scale():
    """Scaling every demand by s scales phi, J and grad J by s: gain J / |grad J| is unchanged,
    while cbrt(J) / |grad J| falls like s^(-2/3) (why the paper's alpha stalls on large arenas)."""
    sc = scenarios.paper(1, seed=2)
    big = sc.replace(demands=sc.demands * 1e6)
    for alpha, ratio in (("linear", 1.0), ("cbrt", 1e-4)):
        qp = QPController(tau=TAU, time_mode="none", alpha=alpha, v_max=1e9)
        u, u_big = qp.velocities(sc, sc.positions), qp.velocities(big, sc.positions)
        np.testing.assert_allclose(u_big, ratio * u, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(alpha=3), TypeError, "alpha"),
        (dict(alpha=None), TypeError, "alpha"),
        (dict(alpha="sqrt"), ValueError, "alpha"),
        (dict(alpha="linear", alpha_gain="fast"), TypeError, "alpha_gain"),
        (dict(alpha="linear", alpha_gain=0.0), ValueError, "alpha_gain"),
        (dict(alpha="linear", alpha_gain=float("inf")), ValueError, "alpha_gain"),
        (dict(alpha="cbrt", alpha_gain=2.0), ValueError, "alpha_gain"),
    ],
)
def test_alpha_validation(kwargs, error, match):
    with pytest.raises(error, match=match):
        QPController(**kwargs)


def test_callable_alpha_of_wrong_shape_is_an_error():
    sc = scenarios.paper(1, seed=2)
    with pytest.raises(ValueError, match="alpha must return"):
        QPController(tau=TAU, alpha=lambda x: np.sum(x)).velocities(sc, sc.positions)


# ------------------------------------------------------------------ validation ---
@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(speed_limit="l1"), ValueError, "speed_limit"),
        (dict(backend="cvxpy"), ValueError, "backend"),
        (dict(tau=-1.0), ValueError, "tau"),
        (dict(tau="fine"), TypeError, "tau"),
        (dict(v_max=0.0), ValueError, "v_max"),
        (dict(slack_weight=-2.0), ValueError, "slack_weight"),
        (dict(hidden_capacity="yes"), TypeError, "hidden_capacity"),
        (dict(collision_avoidance=0.1), TypeError, "collision_avoidance"),
    ],
)
def test_qp_controller_rejects_bad_arguments(kwargs, error, match):
    with pytest.raises(error, match=match):
        QPController(**kwargs)


def test_controllers_reject_bad_positions():
    sc = scenarios.paper(1, seed=0)
    with pytest.raises(ValueError, match="positions"):
        QPController(tau=TAU).velocities(sc, np.zeros((sc.num_robots + 1, 2)))
    with pytest.raises(ValueError, match="previous_velocities"):
        QPController(tau=TAU).velocities(sc, sc.positions, np.full((sc.num_robots, 2), np.nan))
    with pytest.raises(TypeError, match="seed"):
        RandomController(seed=None)
    with pytest.raises(TypeError, match="seed"):
        RandomController(seed=1.5)
    with pytest.raises(ValueError, match="seed"):
        RandomController(seed=-1)
    with pytest.raises(ValueError, match="gain"):
        LloydController(gain=0.0)


# ------------------------------------------------------------------ every copy of a batch ---
BATCHED = {
    "qp": lambda: QPController(tau=TAU),
    "qp-hidden": lambda: QPController(True, tau=TAU),
    "qp-box-slack-linear": lambda: QPController(
        tau=TAU, speed_limit="box", slack_weight=5.0, alpha="linear", alpha_gain=2.0
    ),
    "qp-callable-full-time": lambda: QPController(tau=TAU, alpha=lambda x: 0.5 * x, time_mode="full"),
    "qp-osqp": lambda: QPController(tau=TAU, backend="osqp"),
    "qp-collision-avoidance": lambda: QPController(tau=TAU, collision_avoidance=CollisionAvoidance(0.1)),
    "lloyd": lambda: LloydController(tau=TAU),
    "lloyd-hidden-gain": lambda: LloydController(True, tau=TAU, gain=3.0),
    "stationary": lambda: StationaryController(),
    "random": lambda: RandomController(seed=4),
}


@pytest.mark.parametrize("name", sorted(BATCHED))
def test_compute_batch_gives_each_copy_its_own_velocities(name):
    """Copy e of ``compute_batch`` (three copies, two team sizes) does not depend on the other
    copies or on E: it equals the batch of copy e alone and ``compute`` of copy e, bit for bit;
    whatever the padding slots hold, their velocities are 0."""
    draws = [scenarios.paper(1, seed=s) for s in (3, 4)] + [scenarios.paper(2, seed=5)]
    batch = ScenarioBatch(draws)
    rng = np.random.default_rng(2)
    positions = np.full((3, batch.max_robots, 2), 0.25)  # padding: any point
    previous = rng.uniform(-V, V, size=positions.shape)
    for e, sc in enumerate(draws):
        positions[e, : sc.num_robots] = sc.positions
    u = BATCHED[name]().compute_batch(batch, positions, previous).velocities
    assert u.shape == positions.shape and np.any(u != 0.0) == (name != "stationary")
    for e, sc in enumerate(draws):
        n = sc.num_robots
        controller = BATCHED[name]()  # a fresh one: the random controller's draws start anew
        if name == "random":  # its one generator draws copy by copy: copy e alone is copy 0
            alone = controller.compute_batch(batch.take([e]), positions[[e]], previous[[e]]).velocities[0]
            assert np.array_equal(alone[:n], BATCHED[name]().compute(sc, positions[e, :n]).velocities)
            continue
        alone = controller.compute_batch(batch.take([e]), positions[[e]], previous[[e]]).velocities[0]
        assert np.array_equal(u[e], alone), e
        assert np.array_equal(u[e, :n], BATCHED[name]().compute(sc, positions[e, :n], previous[e, :n]).velocities)
        assert np.all(u[e, n:] == 0.0)


def test_compute_batch_reports_the_coverage_it_evaluated():
    """Known capacities: the output's coverage is the evaluation at the controller's tau (so
    `simulate` reuses its J); hidden capacities: None (that evaluation is not of the truth)."""
    draws = [scenarios.paper(2, seed=1), scenarios.paper(2, seed=2)]
    batch = ScenarioBatch(draws)
    positions = np.stack([sc.positions for sc in draws])
    for controller in (QPController(tau=TAU), LloydController(tau=TAU)):
        out = controller.compute_batch(batch, positions)
        assert out.tau == TAU and out.coverage is not None
        for e, sc in enumerate(draws):
            assert out.coverage.total_cost[e] == evaluate(sc, sc.positions, tau=TAU).total_cost
    assert QPController(True, tau=TAU).compute_batch(batch, positions).coverage is None
    with pytest.raises(ValueError, match="positions must have shape"):
        QPController(tau=TAU).compute_batch(batch, positions[:1])
