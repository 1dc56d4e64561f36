"""Reliability: bad input gets a clear error; degenerate geometry gets finite, documented output.

Two parts (issue 6):

* `BAD_INPUTS`, a table of invalid calls to every public entry point (`Scenario`,
  `scenarios.paper` / `hardware`, `coverage.evaluate`, `QPController`, `simulate`, the
  environments' constructors and ``step``). Each row states the exception type and a regex
  that must name both the argument and the offending value.
* The degenerate configurations the issue lists (coincident, collinear, boundary and vertex
  robots, single-robot and empty partitions, all-zero demands, demands at a corner, a 10 m
  arena, ...). Each checks that every output is finite, that the cells still tile the region,
  and the documented behaviour where the maths is undefined (coincident robots: cells split
  by a fixed-direction bisector, ``Coverage.degenerate``, derivatives 0, so ``u = 0``).
"""

from __future__ import annotations

import math

import gymnasium
import numpy as np
import pytest

import supply_env
from supply_env import Scenario
from supply_env.control.controllers import QPController
from supply_env.control.simulation import BOUNDARY_MARGIN, simulate, step_positions
from supply_env.maths.coverage import evaluate
from supply_env.maths.geometry import polygon_area
from supply_env.problem import scenarios
from tests.cases import COVERAGE_ARRAYS, GOOD

SC = Scenario(**GOOD)
PENTAGRAM = [[math.cos(a), math.sin(a)] for a in math.pi / 2 + 4 * math.pi / 5 * np.arange(5)]


def make(**changes):
    return Scenario(**{**GOOD, **changes})


def _env_step(action):
    """Step a fresh paper-1 env with robot_0's action replaced by ``action``."""
    env = supply_env.parallel_env(scenario="paper1", tau=40.0)
    env.reset(seed=0)
    actions = {agent: np.zeros(2) for agent in env.agents}
    actions["robot_0"] = action
    return env.step(actions)


def _env_step_actions(make_actions):
    env = supply_env.parallel_env(scenario="paper1", tau=40.0)
    env.reset(seed=0)
    return env.step(make_actions(env.agents))


def _gym_step(action):
    env = gymnasium.make("supply_env/SupplyCoverage-v0", tau=40.0)
    env.reset(seed=0)
    return env.step(action)


# (label, call, exception type, regex naming the argument and the value)
BAD_INPUTS = [
    # --- Scenario ---------------------------------------------------------------------------
    (
        "scenario positions wrong shape",
        lambda: make(positions=[[0.5, 0.5, 0.0], [0, 0, 0]]),
        ValueError,
        r"Scenario\.positions must have shape \(N, 2\), got shape \(2, 3\)",
    ),
    (
        "scenario supplies 1-d",
        lambda: make(supplies=[1.0, 2.0]),
        ValueError,
        r"Scenario\.supplies must have shape \(N, K\), got shape \(2,\)",
    ),
    (
        "scenario demands NaN",
        lambda: make(demands=[[np.nan, 1.0]]),
        ValueError,
        r"Scenario\.demands must be finite, got a value nan",
    ),
    (
        "scenario supplies inf",
        lambda: make(supplies=[[np.inf, 0.0], [0.0, 3.0]]),
        ValueError,
        r"Scenario\.supplies must be finite, got a value inf",
    ),
    (
        "scenario region NaN",
        lambda: make(region=[[0, 0], [np.nan, 0], [1, 1]]),
        ValueError,
        r"Scenario\.region must be finite, got a value nan",
    ),
    (
        "scenario positions -inf",
        lambda: make(positions=[[-np.inf, 0.0], [0.0, 0.0]]),
        ValueError,
        r"Scenario\.positions must be finite, got a value -inf",
    ),
    (
        "scenario negative supply",
        lambda: make(supplies=[[1.0, -1.0], [0.0, 3.0]]),
        ValueError,
        r"Scenario\.supplies must be >= 0, got -1\.0 at index \(0, 1\)",
    ),
    (
        "scenario negative demand",
        lambda: make(demands=[[-2.5, 1.0]]),
        ValueError,
        r"Scenario\.demands must be >= 0, got -2\.5 at index \(0, 0\)",
    ),
    (
        "scenario robot outside region",
        lambda: make(positions=[[0.5, 0.5], [1.5, 0.0]]),
        ValueError,
        r"Scenario\.positions\[1\] = \[1\.5, 0\.0\] lies outside the region",
    ),
    (
        "scenario demand outside region",
        lambda: make(demand_locations=[[0.0, -1.01]]),
        ValueError,
        r"Scenario\.demand_locations\[0\] = \[0\.0, -1\.01\] lies outside the region",
    ),
    (
        "scenario non-convex region",
        lambda: make(region=[[-1, -1], [1, -1], [0, 0], [1, 1], [-1, 1]]),
        ValueError,
        r"Scenario\.region must be convex; the turn at vertex 2 \(\[0\.0, 0\.0\]\) is reflex",
    ),
    (
        "scenario self-intersecting region (pentagram)",
        lambda: make(region=PENTAGRAM),
        ValueError,
        r"Scenario\.region is self-intersecting: \[\[6\.1",
    ),
    (
        "scenario bow-tie region",
        lambda: make(region=[[-1, -1], [1, 1], [1, -1], [-1, 1]]),
        ValueError,
        r"Scenario\.region is degenerate \(zero area\): \[\[-1\.0, -1\.0\], \[1\.0, 1\.0\]",
    ),
    (
        "scenario collinear region",
        lambda: make(region=[[0, 0], [1, 0], [2, 0]]),
        ValueError,
        r"Scenario\.region is degenerate \(zero area\): \[\[0\.0, 0\.0\], \[1\.0, 0\.0\], \[2\.0, 0\.0\]\]",
    ),
    (
        "scenario repeated vertex",
        lambda: make(region=[[-1, -1], [1, -1], [1, -1], [1, 1], [-1, 1]]),
        ValueError,
        r"Scenario\.region has a repeated vertex at index 1: \[1\.0, -1\.0\]",
    ),
    (
        "scenario two-vertex region",
        lambda: make(region=[[0, 0], [1, 1]]),
        ValueError,
        r"Scenario\.region needs at least 3 vertices, got 2",
    ),
    (
        "scenario Sigma indefinite",
        lambda: make(Sigma=[[1.0, 2.0], [2.0, 1.0]]),
        ValueError,
        r"Scenario\.Sigma must be positive definite, got \[\[1\.0, 2\.0\], \[2\.0, 1\.0\]\]",
    ),
    (
        "scenario Sigma zero",
        lambda: make(Sigma=np.zeros((2, 2))),
        ValueError,
        r"Scenario\.Sigma must be positive definite, got \[\[0\.0, 0\.0\], \[0\.0, 0\.0\]\]",
    ),
    (
        "scenario Sigma NaN",
        lambda: make(Sigma=[[np.nan, 0.0], [0.0, 1.0]]),
        ValueError,
        r"Scenario\.Sigma must be finite, got a value nan",
    ),
    (
        "scenario Sigma asymmetric",
        lambda: make(Sigma=[[1.0, 0.5], [0.4, 1.0]]),
        ValueError,
        r"Scenario\.Sigma must be symmetric, got \[\[1\.0, 0\.5\], \[0\.4, 1\.0\]\]",
    ),
    (
        "scenario Sigma 3x3",
        lambda: make(Sigma=np.eye(3)),
        ValueError,
        r"Scenario\.Sigma must have shape \(2, 2\), got shape \(3, 3\)",
    ),
    (
        "scenario sigma zero",
        lambda: make(sigma=0.0),
        ValueError,
        r"Scenario\.sigma must be a finite number > 0, got 0\.0",
    ),
    (
        "scenario sigma NaN",
        lambda: make(sigma=float("nan")),
        ValueError,
        r"Scenario\.sigma must be a finite number > 0, got nan",
    ),
    (
        "scenario sigma bool",
        lambda: make(sigma=True),
        TypeError,
        r"Scenario\.sigma must be a positive number, got True",
    ),
    (
        "scenario sigma array",
        lambda: make(sigma=[0.1, 0.2]),
        TypeError,
        r"Scenario\.sigma must be a positive number, got \[0\.1, 0\.2\]",
    ),
    (
        "scenario v_max negative",
        lambda: make(v_max=-0.1),
        ValueError,
        r"Scenario\.v_max must be a finite number > 0, got -0\.1",
    ),
    (
        "scenario dt inf",
        lambda: make(dt=float("inf")),
        ValueError,
        r"Scenario\.dt must be a finite number > 0, got inf",
    ),
    (
        "scenario supplies rows",
        lambda: make(positions=[[0.5, 0.5]]),
        ValueError,
        r"Scenario\.supplies has 2 rows but positions has 1",
    ),
    (
        "scenario resource count",
        lambda: make(demands=[[1.0, 2.0, 3.0]]),
        ValueError,
        r"Scenario\.supplies has 2 resource types but demands has 3",
    ),
    (
        "scenario non-numeric supplies",
        lambda: make(supplies=[["a", "b"], ["c", "d"]]),
        TypeError,
        r"Scenario\.supplies must be a numeric array of shape \(N, K\), got \[\['a', 'b'\]",
    ),
    ("scenario unknown keyword", lambda: make(sigmaa=0.2), TypeError, r"unexpected keyword argument 'sigmaa'"),
    (
        "scenario replace unknown keyword",
        lambda: SC.replace(postions=SC.positions),
        TypeError,
        r"unexpected keyword argument 'postions'",
    ),
    (
        "scenario kernel weight overflows",
        lambda: make(supplies=[[1e308, 1e308], [0.0, 3.0]]),
        ValueError,
        r"Scenario\.supplies.*robot 0.*inf",
    ),
    (
        "scenario total demand overflows",
        lambda: make(demands=[[1e308, 1e308]]),
        ValueError,
        r"Scenario\.demands.*demand 0.*inf",
    ),
    ("scenario name not a string", lambda: make(name=3), TypeError, r"Scenario\.name must be a str, got 3"),
    # --- scenarios.paper / hardware ------------------------------------------------------
    ("paper scenario 3", lambda: scenarios.paper(3), ValueError, r"scenario must be 1 or 2 \(Table I\), got 3"),
    ("paper scenario bool", lambda: scenarios.paper(True), TypeError, r"scenario must be the int 1 or 2.*got True"),
    ("paper scenario string", lambda: scenarios.paper("1"), TypeError, r"scenario must be the int 1 or 2.*got '1'"),
    (
        "paper seed float",
        lambda: scenarios.paper(1, seed=1.5),
        TypeError,
        r"seed must be an int or a numpy Generator, got 1\.5",
    ),
    ("paper seed negative", lambda: scenarios.paper(1, seed=-1), ValueError, r"seed must be >= 0, got -1"),
    ("paper unknown keyword", lambda: scenarios.paper(1, sed=3), TypeError, r"unexpected keyword argument 'sed'"),
    (
        "hardware experiment 0",
        lambda: scenarios.hardware(0),
        ValueError,
        r"experiment must be 1 or 2 \(section V\), got 0",
    ),
    (
        "hardware experiment bool",
        lambda: scenarios.hardware(True),
        TypeError,
        r"experiment must be the int 1 or 2.*got True",
    ),
    # --- coverage.evaluate -----------------------------------------------------------------
    (
        "evaluate not a scenario",
        lambda: evaluate({"region": 1}, np.zeros((2, 2))),
        TypeError,
        r"scenario must be a supply_env\.Scenario, got dict",
    ),
    (
        "evaluate positions shape",
        lambda: evaluate(SC, np.zeros((3, 2))),
        ValueError,
        r"positions must have shape \(2, 2\), got shape \(3, 2\)",
    ),
    (
        "evaluate positions NaN",
        lambda: evaluate(SC, [[np.nan, 0.0], [0.0, 0.0]]),
        ValueError,
        r"positions\[0\] must be finite, got \[nan, 0\.0\]",
    ),
    (
        "evaluate positions outside",
        lambda: evaluate(SC, [[0.0, 0.0], [0.0, 2.0]]),
        ValueError,
        r"positions\[1\] = \[0\.0, 2\.0\] lies outside the region",
    ),
    (
        "evaluate positions text",
        lambda: evaluate(SC, "ab"),
        TypeError,
        r"positions must be a numeric array of shape \(2, 2\), got 'ab'",
    ),
    (
        "evaluate velocities inf",
        lambda: evaluate(SC, SC.positions, [[0.0, 0.0], [np.inf, 0.0]]),
        ValueError,
        r"velocities\[1\] must be finite, got \[inf, 0\.0\]",
    ),
    (
        "evaluate time_mode",
        lambda: evaluate(SC, SC.positions, time_mode="exact"),
        ValueError,
        r"time_mode must be one of \('paper', 'full', 'none'\), got 'exact'",
    ),
    (
        "evaluate tau zero",
        lambda: evaluate(SC, SC.positions, tau=0.0),
        ValueError,
        r"tau must be a finite number > 0 or None, got 0\.0",
    ),
    (
        "evaluate tau NaN",
        lambda: evaluate(SC, SC.positions, tau=float("nan")),
        ValueError,
        r"tau must be a finite number > 0 or None, got nan",
    ),
    (
        "evaluate tau bool",
        lambda: evaluate(SC, SC.positions, tau=True),
        TypeError,
        r"tau must be a positive number or None, got True",
    ),
    (
        "evaluate tau string",
        lambda: evaluate(SC, SC.positions, tau="fine"),
        TypeError,
        r"tau must be a positive number or None, got 'fine'",
    ),
    (
        "evaluate time_mode not a string",
        lambda: evaluate(SC, SC.positions, time_mode=1),
        TypeError,
        r"time_mode must be one of \('paper', 'full', 'none'\), got 1",
    ),
    (
        "evaluate unknown keyword",
        lambda: evaluate(SC, SC.positions, derivative=True),
        TypeError,
        r"unexpected keyword argument 'derivative'",
    ),
    # --- QPController ------------------------------------------------------------------------
    (
        "qp hidden_capacity string",
        lambda: QPController("yes"),
        TypeError,
        r"hidden_capacity must be a bool, got 'yes'",
    ),
    (
        "qp time_mode",
        lambda: QPController(time_mode="exact"),
        ValueError,
        r"time_mode must be one of \('paper', 'full', 'none'\), got 'exact'",
    ),
    (
        "qp tau negative",
        lambda: QPController(tau=-1.0),
        ValueError,
        r"tau must be a finite number > 0 or None, got -1\.0",
    ),
    (
        "qp tau string",
        lambda: QPController(tau="fine"),
        TypeError,
        r"tau must be a positive number or None, got 'fine'",
    ),
    (
        "qp v_max NaN",
        lambda: QPController(v_max=float("nan")),
        ValueError,
        r"v_max must be a finite number > 0 or None, got nan",
    ),
    (
        "qp v_max string",
        lambda: QPController(v_max="fast"),
        TypeError,
        r"v_max must be a positive number or None, got 'fast'",
    ),
    (
        "qp slack_weight negative",
        lambda: QPController(slack_weight=-1.0),
        ValueError,
        r"slack_weight must be a finite number > 0 or None, got -1\.0",
    ),
    (
        "qp collision_avoidance not a CollisionAvoidance",
        lambda: QPController(collision_avoidance=0.1),
        TypeError,
        r"collision_avoidance must be a supply_env\.control\.safety\.CollisionAvoidance or None, got 0\.1",
    ),
    (
        "qp backend",
        lambda: QPController(backend="cvxpy"),
        ValueError,
        r"backend must be one of \('closed_form', 'osqp'\), got 'cvxpy'",
    ),
    (
        "qp speed_limit",
        lambda: QPController(speed_limit="l1"),
        ValueError,
        r"speed_limit must be one of \('euclidean', 'box'\), got 'l1'",
    ),
    ("qp unknown keyword", lambda: QPController(hidden=True), TypeError, r"unexpected keyword argument 'hidden'"),
    (
        "qp positions NaN",
        lambda: QPController().velocities(SC, [[np.nan, 0.0], [0.0, 0.0]]),
        ValueError,
        r"positions\[0\] must be finite, got \[nan, 0\.0\]",
    ),
    (
        "qp positions text",
        lambda: QPController().velocities(SC, "ab"),
        TypeError,
        r"positions must be a numeric array of shape \(2, 2\), got 'ab'",
    ),
    (
        "qp previous_velocities shape",
        lambda: QPController().velocities(SC, SC.positions, np.zeros(4)),
        ValueError,
        r"previous_velocities must have shape \(2, 2\), got shape \(4,\)",
    ),
    (
        "qp positions outside",
        lambda: QPController().velocities(SC, [[3.0, 0.0], [0.0, 0.0]]),
        ValueError,
        r"positions\[0\] = \[3\.0, 0\.0\] lies outside the region",
    ),
    (
        "qp not a scenario",
        lambda: QPController().velocities("paper1", SC.positions),
        TypeError,
        r"scenario must be a supply_env\.Scenario, got str",
    ),
    # --- simulate ----------------------------------------------------------------------------
    (
        "simulate steps negative",
        lambda: simulate(SC, QPController(), -1),
        ValueError,
        r"steps must be >= 0, got -1",
    ),
    (
        "simulate steps float",
        lambda: simulate(SC, QPController(), 2.5),
        TypeError,
        r"steps must be an int, got 2\.5",
    ),
    (
        "simulate controller",
        lambda: simulate(SC, "qp", 1),
        TypeError,
        r"controller must be a supply_env\.control\.controllers\.Controller, got 'qp'",
    ),
    (
        "simulate tau NaN",
        lambda: simulate(SC, QPController(), 1, tau=float("nan")),
        ValueError,
        r"tau must be a finite number > 0 or None, got nan",
    ),
    (
        "simulate tau string",
        lambda: simulate(SC, QPController(), 1, tau="fine"),
        TypeError,
        r"tau must be a positive number or None, got 'fine'",
    ),
    (
        "simulate cost_every",
        lambda: simulate(SC, QPController(), 1, cost_every=0),
        ValueError,
        r"cost_every must be >= 1, got 0",
    ),
    (
        "simulate dynamics",
        lambda: simulate(SC, QPController(), 1, dynamics="unicycle"),
        TypeError,
        r"dynamics must be None or a Unicycle, got 'unicycle'",
    ),
    (
        "simulate not a scenario",
        lambda: simulate("paper1", QPController(), 1),
        TypeError,
        r"scenario must be a supply_env\.Scenario, got str",
    ),
    (
        "simulate unknown keyword",
        lambda: simulate(SC, QPController(), 1, steps_per_cost=2),
        TypeError,
        r"unexpected keyword argument 'steps_per_cost'",
    ),
    # --- environment constructor -------------------------------------------------------------
    (
        "env scenario name",
        lambda: supply_env.parallel_env(scenario="paper3"),
        ValueError,
        r"scenario must be one of \('paper1', 'paper2', 'mixed', 'mixed-wide', 'mixed-papers', 'hardware1', 'hardware2', 'mixed-n64'.*got 'paper3'",
    ),
    ("env scenario type", lambda: supply_env.parallel_env(scenario=3), TypeError, r"scenario must be one of .*got 3"),
    (
        "env unknown keyword",
        lambda: supply_env.parallel_env(max_cycle=10),
        TypeError,
        r"parallel_env\(\) got an unexpected keyword argument 'max_cycle'; accepted: \['scenario'",
    ),
    (
        "env max_cycles zero",
        lambda: supply_env.parallel_env(max_cycles=0),
        ValueError,
        r"max_cycles must be >= 1, got 0",
    ),
    (
        "env max_cycles float",
        lambda: supply_env.parallel_env(max_cycles=1.5),
        TypeError,
        r"max_cycles must be an int, got 1\.5",
    ),
    (
        "env reward weight",
        lambda: supply_env.parallel_env(reward=1.5),
        ValueError,
        r"reward as a blend weight must lie in \[0, 1\], got 1\.5",
    ),
    (
        "env reward name",
        lambda: supply_env.parallel_env(reward="global"),
        ValueError,
        r"reward must be 'individual', 'team' or a float in \[0, 1\], got 'global'",
    ),
    (
        "env tau negative",
        lambda: supply_env.parallel_env(tau=-1.0),
        ValueError,
        r"tau must be a finite number > 0 or None, got -1\.0",
    ),
    (
        "env num_neighbours",
        lambda: supply_env.parallel_env(num_neighbours=-1),
        ValueError,
        r"num_neighbours must be >= 0, got -1",
    ),
    (
        "env max_robots too small",
        lambda: supply_env.parallel_env(max_robots=3),
        ValueError,
        r"max_robots must be >= 15 \(the scenario's largest team\), got 3",
    ),
    (
        "env terminate_below_cost NaN",
        lambda: supply_env.parallel_env(terminate_below_cost=float("nan")),
        ValueError,
        r"terminate_below_cost must be a finite number >= 0 or None, got nan",
    ),
    (
        "env render_mode",
        lambda: supply_env.parallel_env(render_mode="video"),
        ValueError,
        r"render_mode must be None or one of \['human', 'rgb_array'\], got 'video'",
    ),
    (
        "gym unknown keyword",
        lambda: gymnasium.make("supply_env/SupplyCoverage-v0", max_cycle=3),
        TypeError,
        r"unexpected keyword argument 'max_cycle'; accepted: \['scenario', 'max_cycles'",
    ),
    (
        "gym observation mode",
        lambda: gymnasium.make("supply_env/SupplyCoverage-v0", observation="pixels"),
        ValueError,
        r"observation must be one of \('joint', 'state'\), got 'pixels'",
    ),
    (
        "env scenario beyond float32",
        lambda: supply_env.parallel_env(scenario=make(demands=[[1e39, 0.0]])).reset(seed=0),
        ValueError,
        r"scenario demands reach 1e\+39, beyond float32's range",
    ),
    # --- environment step actions ------------------------------------------------------------
    (
        "step action NaN",
        lambda: _env_step(np.array([np.nan, 0.0])),
        ValueError,
        r"action of robot_0 must be finite, got \[nan, 0\.0\]",
    ),
    (
        "step action inf",
        lambda: _env_step(np.array([0.0, -np.inf])),
        ValueError,
        r"action of robot_0 must be finite, got \[0\.0, -inf\]",
    ),
    (
        "step action shape (3,)",
        lambda: _env_step(np.zeros(3)),
        ValueError,
        r"action of robot_0 must have shape \(2,\), got shape \(3,\)",
    ),
    (
        "step action shape (1, 2)",
        lambda: _env_step(np.zeros((1, 2))),
        ValueError,
        r"action of robot_0 must have shape \(2,\), got shape \(1, 2\)",
    ),
    (
        "step action scalar",
        lambda: _env_step(0.5),
        ValueError,
        r"action of robot_0 must have shape \(2,\), got shape \(\)",
    ),
    (
        "step action text",
        lambda: _env_step("up"),
        TypeError,
        r"action of robot_0 must be a numeric array of shape \(2,\), got 'up'",
    ),
    (
        "step action complex",
        lambda: _env_step(np.array([0.5j, 0.0])),
        TypeError,
        r"action of robot_0 must be real.*0\.5j",
    ),
    (
        "step actions not a dict",
        lambda: _env_step_actions(lambda agents: [np.zeros(2)] * len(agents)),
        TypeError,
        r"actions must be a dict agent -> action, got list",
    ),
    (
        "step action missing",
        lambda: _env_step_actions(lambda agents: {agents[0]: np.zeros(2)}),
        ValueError,
        r"every present robot must act; missing actions for \['robot_1'",
    ),
    (
        "step action for unknown agent",
        lambda: _env_step_actions(lambda agents: {**{a: np.zeros(2) for a in agents}, "robot_99": np.zeros(2)}),
        ValueError,
        r"actions for agents not alive in this episode: \['robot_99'\]",
    ),
    (
        "gym step action NaN",
        lambda: _gym_step(np.full(30, np.nan)),
        ValueError,
        r"action must be finite, got \[nan, nan",
    ),
    (
        "gym step action shape",
        lambda: _gym_step(np.zeros(29)),
        ValueError,
        r"action must have shape \(30,\), got shape \(29,\)",
    ),
    ("gym step action complex", lambda: _gym_step(np.full(30, 0.1 + 0.2j)), TypeError, r"action must be real.*0\.2j"),
]


def test_the_table_has_at_least_25_cases_per_issue():
    assert len(BAD_INPUTS) >= 25
    assert len({label for label, *_ in BAD_INPUTS}) == len(BAD_INPUTS)


@pytest.mark.parametrize("call, error, match", [row[1:] for row in BAD_INPUTS], ids=[row[0] for row in BAD_INPUTS])
def test_bad_input_is_rejected_with_a_message_naming_argument_and_value(call, error, match):
    with pytest.raises(error, match=match):
        call()


# --------------------------------------------------------------------------------------------
# Degenerate geometry
# --------------------------------------------------------------------------------------------


def scene(positions, supplies=None, demands=None, locations=None, region=scenarios.SQUARE, **kw):
    """A scenario on ``region`` (default the paper's square) with two demands and K = 2."""
    positions = np.asarray(positions, dtype=np.float64)
    n = len(positions)
    supplies = np.tile([[5.0, 3.0]], (n, 1)) if supplies is None else supplies
    demands = [[10.0, 5.0], [0.0, 8.0]] if demands is None else demands
    locations = [[-0.5, -0.5], [0.5, 0.5]] if locations is None else locations
    return Scenario(
        region=region, demand_locations=locations, demands=demands, supplies=supplies, positions=positions, **kw
    )


def check(sc: Scenario, positions=None, tau=None):
    """Evaluate with derivatives and nonzero velocities, run the QP, check the invariants.

    Returns (coverage, u). Invariants: every output finite, masses >= 0, the cells of every
    partition tile the region (areas sum to its area within 1e-9 relative), each member's
    centroid lies in the region, and |u| <= v_max.
    """
    p = sc.positions if positions is None else np.asarray(positions, dtype=np.float64)
    v = np.full_like(p, 0.03) * np.where(np.arange(len(p)) % 2, 1.0, -1.0)[:, None]
    cov = evaluate(sc, p, v, derivatives=True, tau=tau, pairwise=True)
    u = QPController(tau=tau).velocities(sc, p, v)
    for name in COVERAGE_ARRAYS:
        assert np.all(np.isfinite(getattr(cov, name))), name
    assert np.isfinite(cov.total_cost)
    assert np.all(np.isfinite(u))
    assert np.all(cov.mass >= 0.0)
    assert np.all(np.hypot(u[:, 0], u[:, 1]) <= sc.v_max * (1 + 1e-12))
    for j in range(sc.num_demands):
        cells = [c for c in cov.cells[j] if c is not None]
        assert (len(cells) > 0) == bool(cov.member[j].any())
        if cells:
            assert sum(polygon_area(c) for c in cells) == pytest.approx(sc.area, rel=1e-9)
            assert all(polygon_area(c) >= 0.0 for c in cells)
    assert np.all(sc.contains(cov.centroid.reshape(-1, 2)))
    return cov, u


def _halfplane_side(points, origin, normal):
    return (np.asarray(points) - origin) @ normal


def test_coincident_robots_split_by_fixed_bisector_with_zero_derivatives_and_u_zero():
    p = [[0.1, 0.2], [0.1, 0.2], [0.5, -0.3], [-0.6, 0.4]]
    sc = scene(p)
    cov, u = check(sc)
    assert cov.degenerate[:, :2].all() and not cov.degenerate[:, 2:].any()
    # geometry.voronoi_cells: the pair (0, 1) is split by the line through p with normal
    # (cos a, sin a), a = 1 + 0.5 * 1; robot 0 takes the negative side, robot 1 the positive.
    a = 1.0 + 0.5 * 1
    normal = np.array([math.cos(a), math.sin(a)])
    tol = 1e-12 * sc.diameter
    for j in range(sc.num_demands):
        assert np.all(_halfplane_side(cov.cells[j][0], p[0], normal) <= tol)
        assert np.all(_halfplane_side(cov.cells[j][1], p[0], normal) >= -tol)
        assert polygon_area(cov.cells[j][0]) > 0 and polygon_area(cov.cells[j][1]) > 0
    # the maths is undefined there: every derivative of the pair is 0, so the QP's a = 0, u = 0
    for name in ("dmass_dp", "dcentroid_dp", "dcost_dp", "dmass_dt", "dcentroid_dt", "dcost_dt"):
        assert np.all(getattr(cov, name)[:, :2] == 0.0), name
    assert np.all(cov.dmass_dp_all[:, :2] == 0.0) and np.all(cov.dcentroid_dp_all[:, :2] == 0.0)
    assert np.all(u[:2] == 0.0)
    # only the coincident pair is affected: the other robots keep their derivatives
    assert np.all(np.linalg.norm(cov.dcost_dp[:, 2:], axis=-1)[cov.member[:, 2:]] > 0)
    # masses and costs of the pair are still the (finite, positive) integrals over the halves
    assert np.all(cov.mass[:, :2] > 0)


def test_all_robots_coincident_and_on_a_vertex():
    for p in ([[0.1, 0.2]] * 4, [[1.0, 1.0]] * 3):
        sc = scene(p)
        cov, u = check(sc)
        assert cov.degenerate[cov.member].all()
        assert np.all(u == 0.0)


@pytest.mark.parametrize(
    "positions",
    [
        [[-0.5, 0.0], [0.0, 0.0], [0.5, 0.0]],
        [[t, t] for t in np.linspace(-0.9, 0.9, 5)],
        [[0.3, y] for y in np.linspace(-1.0, 1.0, 4)],  # collinear and the two ends on edges
    ],
    ids=["three-horizontal", "five-diagonal", "four-vertical-edge-to-edge"],
)
def test_collinear_robots(positions):
    cov, u = check(scene(positions))
    assert not cov.degenerate.any()
    # cells of collinear robots are strips: each middle robot has exactly its two neighbours
    n = len(positions)
    for i in range(1, n - 1):
        assert np.flatnonzero(cov.neighbours[0, i]).tolist() == [i - 1, i + 1]


def test_robots_on_edges_and_vertices():
    p = [[1.0, 0.0], [0.0, -1.0], [-1.0, 0.3], [0.2, 1.0], [-1.0, -1.0], [1.0, 1.0]]
    cov, u = check(scene(p))
    assert not cov.degenerate.any()
    # a robot on the boundary still owns a cell of positive area containing it
    for i, q in enumerate(p):
        cell = cov.cells[0][i]
        assert polygon_area(cell) > 0
        assert np.all(_outward(cell, q) <= 1e-12)


def _outward(cell, point):
    """Signed distances of ``point`` beyond each edge line of the CCW ``cell`` (<= 0 inside)."""
    e = np.roll(cell, -1, axis=0) - cell
    normal = np.stack([e[:, 1], -e[:, 0]], axis=1) / np.hypot(e[:, 0], e[:, 1])[:, None]
    return np.einsum("vk,vk->v", np.asarray(point) - cell, normal)


def test_single_robot_partition_cell_is_the_region_and_robot_in_no_partition_stays():
    # robot 0 alone carries resource 0 (partition 0 = {0}); robot 2 carries nothing
    sc = scene(
        [[0.3, 0.3], [0.0, 0.1], [0.5, -0.5]],
        supplies=[[5.0, 0.0], [0.0, 5.0], [0.0, 0.0]],
        demands=[[10.0, 0.0], [0.0, 8.0]],
    )
    cov, u = check(sc)
    assert cov.member[0].tolist() == [True, False, False]
    np.testing.assert_allclose(polygon_area(cov.cells[0][0]), sc.area, rtol=1e-12)
    assert cov.cells[0][1] is None and cov.cells[0][2] is None
    assert not cov.neighbours[0].any()
    # robot 2 is in no partition: no cell, zero mass and cost, own position as centroid, u = 0
    assert not cov.member[:, 2].any()
    assert all(cov.cells[j][2] is None for j in range(2))
    assert np.all(cov.mass[:, 2] == 0) and np.all(cov.cost[:, 2] == 0)
    np.testing.assert_array_equal(cov.centroid[:, 2], np.tile(sc.positions[2], (2, 1)))
    np.testing.assert_array_equal(u[2], [0.0, 0.0])


def test_single_robot_team():
    cov, u = check(scene([[0.3, -0.2]]))
    for j in range(2):
        assert polygon_area(cov.cells[j][0]) == pytest.approx(4.0, rel=1e-12)


def test_demand_with_all_zeros_is_skipped_and_leaves_the_others_unchanged():
    p = [[0.3, 0.3], [0.0, 0.1], [-0.7, 0.2]]
    sc = scene(p, demands=[[0.0, 0.0], [3.0, 1.0]])
    cov, u = check(sc)
    assert not cov.member[0].any() and all(c is None for c in cov.cells[0])
    assert np.all(cov.mass[0] == 0) and np.all(cov.cost[0] == 0) and np.all(cov.dcost_dp[0] == 0)
    # the same team with only the non-zero demand: identical numbers for that partition
    alone = scene(p, demands=[[3.0, 1.0]], locations=[[0.5, 0.5]])
    ref = evaluate(alone, alone.positions, derivatives=True)
    np.testing.assert_allclose(cov.mass[1], ref.mass[0], rtol=1e-12)
    np.testing.assert_allclose(cov.centroid[1], ref.centroid[0], rtol=1e-12, atol=1e-15)
    assert cov.total_cost == pytest.approx(ref.total_cost, rel=1e-12)


def test_all_demands_zero_means_nobody_moves():
    sc = scene([[0.3, 0.3], [0.0, 0.1]], demands=[[0.0, 0.0], [0.0, 0.0]])
    cov, u = check(sc)
    assert not cov.member.any() and cov.total_cost == 0.0 and np.all(u == 0.0)


def test_every_robot_in_one_partition():
    sc = scene(
        [[0.3, 0.3], [0.0, 0.1], [-0.4, 0.2], [0.8, -0.8]], supplies=[[5.0, 0.0]] * 4, demands=[[3.0, 0.0], [0.0, 1.0]]
    )
    cov, u = check(sc)
    assert cov.member[0].all() and not cov.member[1].any()


@pytest.mark.parametrize("corner", [[-1.0, -1.0], [1.0, 1.0], [1.0, -1.0]])
def test_demand_at_a_corner(corner):
    sc = scene([[0.3, 0.3], [0.0, 0.1], [-0.4, 0.2]], locations=[corner, [0.0, 0.0]])
    cov, u = check(sc)
    assert np.all(cov.mass[cov.member] > 0)


def test_demand_and_robot_at_the_same_corner():
    sc = scene([[-1.0, -1.0], [0.0, 0.1]], locations=[[-1.0, -1.0], [-1.0, -1.0]])
    check(sc)


def test_subnormal_demand_gives_finite_bounded_velocity():
    """d = 1e-320 (subnormal): masses ~1e-313, |a| subnormal; u must stay finite and <= v_max."""
    sc = make(demands=[[1e-320, 0.0]])
    cov, u = check(sc)
    assert 0 < cov.mass[0, 0] < 1e-300


def test_triangle_and_collinear_vertex_regions():
    check(scene([[0.0, 0.0], [0.1, 0.2]], region=[[-1, -1], [1, -1], [0, 1]], locations=[[0, 0], [0, 0.5]]))
    # a vertex in the middle of an edge (180 degree turn) is a valid convex polygon
    collinear = [[-1, -1], [0, -1], [1, -1], [1, 1], [-1, 1]]
    sc = scene([[0.0, -0.99], [0.1, 0.2]], region=collinear)
    check(sc)
    # a step pushing a robot through that edge is projected back inside, finitely
    new = step_positions(sc, sc.positions, [[0.0, -1.0], [0.0, 0.0]])
    assert np.all(np.isfinite(new))
    np.testing.assert_allclose(new[0], [0.0, -1.0 + BOUNDARY_MARGIN * sc.diameter], rtol=0, atol=1e-15)


def test_robots_pushed_into_one_corner_coincide_and_stay_finite():
    """Projection maps every robot pushed into a corner to the same point: coincident robots."""
    sc = scene([[0.8, 0.8], [0.9, 0.7], [0.7, 0.95]])
    p = sc.positions
    for _ in range(30):
        p = step_positions(sc, p, np.full((3, 2), 1.0))
    assert np.all(p == p[0])  # exactly coincident
    cov, u = check(sc, p)
    assert cov.degenerate[cov.member].all() and np.all(u == 0.0)


def test_very_close_but_distinct_robots():
    for gap in (1e-13, 1e-11, 1e-9):
        check(make(positions=[[0.5, 0.5], [0.5 + gap, 0.5]]))


# --- large arenas -----------------------------------------------------------------------------
def _arena(width, positions, location):
    region = np.array([[0.0, 0.0], [width, 0.0], [width, width], [0.0, width]])
    return Scenario(
        region=region,
        demand_locations=[location],
        demands=[[30.0]],
        supplies=[[15.0], [10.0], [20.0], [5.0], [10.0]],
        positions=positions,
    )


@pytest.mark.parametrize("layout", ["random", "bunched"])
def test_ten_metre_arena_is_finite_without_underflow(layout):
    """A 10 m x 10 m arena with the paper's sigma = 0.12: log phi spans ~1000 nats.

    Computed in log space with per-cell scaling, so nothing is 0/0: every centroid is inside
    its cell, and masses are positive and finite though astronomically spread (measured:
    random layout 3e-281 ... 5e30, bunched at the centre 5e-122 ... 5e170).
    """
    w = 10.0
    if layout == "random":
        p = np.random.default_rng(0).uniform(0, w, (5, 2))
    else:
        p = np.full((5, 2), w / 2) + 0.01 * np.arange(10).reshape(5, 2)
    sc = _arena(w, p, [0.1 * w, 0.1 * w])
    cov, u = check(sc, tau=20.0)
    m = cov.mass[cov.member]
    assert np.all(m > 0)  # no underflow to 0 at 10 m
    assert np.log10(m.max()) - np.log10(m.min()) > 150  # the spread is real, not floored
    for i in range(5):
        assert np.all(_outward(cov.cells[0][i], cov.centroid[0, i]) <= 1e-9 * sc.diameter)


def test_mass_beyond_float64_is_carried_in_log_space():
    """Beyond float64: all robots bunched in one corner of a 7 m arena, the demand in the other.

    log phi at the demand is about |mu - p|^2 / sigma = 750 nats > log(1.8e308) = 709.8, so the
    cell mass is not a float64. It used to raise FloatingPointError; now `log_mass` carries it
    (docs/large_arenas.md): the plain ``mass`` is inf exactly there, and 6.5 m still fits.
    """
    w = 7.0
    p = 0.02 * w + 0.01 * np.arange(10).reshape(5, 2)
    sc = _arena(w, p, [0.98 * w, 0.98 * w])
    cov = evaluate(sc, p, derivatives=True)
    beyond = cov.log_mass > np.log(np.finfo(float).max)
    assert np.any(beyond) and np.all(np.isfinite(cov.log_mass[cov.member]))
    assert np.all(np.isinf(cov.mass[beyond])) and np.all(np.isfinite(cov.mass[~beyond]))
    for name in ("centroid", "dlog_mass_dp", "dcost_dp_over_mass", "dcentroid_dp"):
        assert np.all(np.isfinite(getattr(cov, name))), name
    assert np.isfinite(cov.log_total_cost) and cov.total_cost == np.inf
    ok = _arena(6.5, 0.02 * 6.5 + 0.01 * np.arange(10).reshape(5, 2), [0.98 * 6.5, 0.98 * 6.5])
    cov = evaluate(ok, ok.positions)
    assert 1e280 < cov.mass.max() < np.finfo(float).max and np.isfinite(cov.total_cost)
    assert cov.log_total_cost == pytest.approx(np.log(cov.total_cost), rel=1e-13)


@pytest.mark.parametrize(
    "changes",
    [dict(Sigma=1e-10 * np.eye(2)), dict(sigma=1e-6), dict(Sigma=np.diag([1e-8, 1.0])), dict(Sigma=1e-300 * np.eye(2))],
    ids=["Sigma-1e-10", "sigma-1e-6", "Sigma-ill-conditioned", "Sigma-1e-300"],
)
def test_absurdly_sharp_density_fails_fast_with_a_clear_error(changes):
    """A density too sharp to integrate must not hang (it used to: 1e20 quadrature pieces).
    How fast it fails is measured by ``benchmarks/bench_fail_fast.py`` (timings are not unit
    tests); here: the error says why and the piece count it refused."""
    sc = make(**changes)
    with pytest.raises(ValueError, match=r"too sharp to integrate on this region.*would need \S+ pieces"):
        evaluate(sc, sc.positions)


@pytest.mark.parametrize("offset", [1e5, 5e6])
def test_region_far_from_the_origin_gives_the_same_answer(offset):
    """UTM-like coordinates (northings ~5e6 m): the same scenario translated must agree.

    Bisector offsets and shoelace areas used to be computed in absolute coordinates, which
    cancel catastrophically far from the origin: masses were 4e-2 off at 5e6 m, and a 2 m
    square at 1e12 m was rejected as "zero area". The remaining error is the resolution of the
    coordinates themselves: ulp(offset) / (cell size ~ 1 m), with a 1e4 margin for the
    quadrature's sensitivity to moving points.
    """
    shift = np.array([offset, -0.7 * offset])
    rng = np.random.default_rng(1)
    local = Scenario(
        region=scenarios.SQUARE,
        demand_locations=[[0.2, 0.1]],
        demands=[[3.0]],
        supplies=rng.uniform(1, 5, (6, 1)),
        positions=rng.uniform(-1, 1, (6, 2)),
    )
    far = local.replace(
        region=local.region + shift, demand_locations=local.demand_locations + shift, positions=local.positions + shift
    )
    assert far.area == pytest.approx(4.0, rel=1e-12)
    ref = evaluate(local, local.positions)
    cov = evaluate(far, far.positions)
    resolution = np.spacing(offset)  # absolute spacing of float64 coordinates there
    assert sum(polygon_area(c) for c in cov.cells[0]) == pytest.approx(4.0, rel=1e-9)
    np.testing.assert_allclose(cov.mass, ref.mass, rtol=1e4 * resolution)
    np.testing.assert_allclose(cov.centroid - shift, ref.centroid, rtol=0, atol=1e4 * resolution)


def test_square_at_1e12_is_accepted_with_its_true_area():
    """Coordinates resolve 1.2e-4 m at 1e12 m: still a 2 m square, not "zero area"."""
    shift = np.array([1e12, 1e12])
    sc = Scenario(
        region=scenarios.SQUARE + shift,
        demand_locations=[shift],
        demands=[[1.0]],
        supplies=[[1.0], [2.0]],
        positions=[shift + 0.5, shift - 0.5],
    )
    assert sc.area == pytest.approx(4.0, rel=1e-12)
    check(sc)
