"""Scenario validation and the paper's scenarios (docs/maths.md §10)."""

from __future__ import annotations

import numpy as np
import pytest

from supply_env import Scenario
from supply_env.problem import scenarios
from tests.cases import GOOD


def make(**changes):
    return Scenario(**{**GOOD, **changes})


@pytest.mark.parametrize(
    "changes, message",
    [
        (dict(positions=[[0.5, 0.5]]), "supplies has 2 rows but positions has 1"),
        (dict(positions=[[0.5, 0.5], [1.5, 0.0]]), r"positions\[1\] = \[1.5, 0.0\] lies outside the region"),
        (dict(demand_locations=[[2.0, 0.0]]), r"demand_locations\[0\] = \[2.0, 0.0\] lies outside"),
        (dict(supplies=[[1.0, -1.0], [0.0, 3.0]]), r"supplies must be >= 0, got -1.0 at index \(0, 1\)"),
        (dict(demands=[[np.nan, 1.0]]), "demands must be finite, got a value nan"),
        (dict(demands=[[1.0, 2.0, 3.0]]), "supplies has 2 resource types but demands has 3"),
        (dict(region=[[0, 0], [1, 0], [0.2, 0.2], [0, 1]]), "region must be convex"),
        (dict(region=[[0, 0], [1, 0], [2, 0]]), "zero area"),
        (dict(region=[[0, 0], [1, 1]]), "at least 3 vertices"),
        (dict(sigma=0.0), "sigma must be a finite number > 0, got 0.0"),
        (dict(sigma=float("inf")), "sigma must be a finite number > 0"),
        (dict(v_max=-0.1), "v_max must be a finite number > 0, got -0.1"),
        (dict(dt=0), "dt must be a finite number > 0, got 0"),
        (dict(Sigma=[[1.0, 0.5], [0.4, 1.0]]), "Sigma must be symmetric"),
        (dict(Sigma=[[1.0, 2.0], [2.0, 1.0]]), "Sigma must be positive definite"),
        (dict(Sigma=np.eye(3)), r"Sigma must have shape \(2, 2\)"),
        (dict(positions=[[0.5, 0.5, 0.0], [0, 0, 0]]), r"positions must have shape \(N, 2\), got shape \(2, 3\)"),
    ],
)
def test_invalid_scenarios_name_field_and_value(changes, message):
    with pytest.raises(ValueError, match=message):
        make(**changes)


def test_non_numeric_is_a_type_error():
    with pytest.raises(TypeError, match="Scenario.supplies must be a numeric array"):
        make(supplies=[["a", "b"], ["c", "d"]])


def test_clockwise_region_is_reversed_and_boundary_positions_accepted():
    sc = make(region=scenarios.SQUARE[::-1], positions=[[1.0, 1.0], [-1.0, 0.0]])
    assert sc.area == pytest.approx(4.0)
    np.testing.assert_array_equal(sc.region, scenarios.SQUARE)  # reversed back to CCW
    assert sc.contains(sc.positions).all()


def test_arrays_are_read_only():
    sc = make()
    with pytest.raises(ValueError):
        sc.positions[0, 0] = 0.0


def test_membership_and_weights_eq5_eq8():
    sc = Scenario(
        region=scenarios.SQUARE,
        demand_locations=[[0, 0], [0.5, 0.5], [-0.5, 0.5]],
        demands=[[1.0, 0.0], [0.0, 2.0], [0.0, 0.0]],
        supplies=[[3.0, 0.0], [0.0, 4.0], [5.0, 6.0], [0.0, 0.0]],
        positions=[[0, 0]] * 4,
    )
    assert sc.membership.tolist() == [
        [True, False, True, False],
        [False, True, True, False],
        [False, False, False, False],
    ]
    np.testing.assert_array_equal(sc.kernel_weights[:2], [[3, 0, 5, 0], [0, 4, 6, 0]])


def test_hidden_binarises_capacities_only():
    sc = scenarios.paper(2, seed=1)
    h = sc.hidden()
    assert set(np.unique(h.supplies)) <= {0.0, 1.0} and set(np.unique(h.demands)) <= {0.0, 1.0}
    np.testing.assert_array_equal(h.membership, sc.membership)
    np.testing.assert_array_equal(h.positions, sc.positions)


def test_paper_scenarios_follow_table_1():
    for seed in range(20):
        s1 = scenarios.paper(1, seed)
        assert 5 <= s1.num_robots <= 15 and s1.num_demands == 2
        assert s1.supplies.min() >= 0 and s1.supplies.max() <= 20
        np.testing.assert_array_equal(s1.demands, [[75, 0], [20, 60]])
        s2 = scenarios.paper(2, seed)
        assert s2.num_robots == 10 and 2 <= s2.num_demands <= 4
        assert s2.demands.min() >= 0 and s2.demands.max() <= 50
        np.testing.assert_array_equal(s2.supplies[:, 0], [1, 0, 5, 3, 15, 20, 16, 18, 1, 1])
    ns = {scenarios.paper(1, seed).num_robots for seed in range(200)}
    assert ns == set(range(5, 16))  # both ends of [5, 15] are drawn


def test_paper_is_deterministic_in_seed_and_accepts_generators():
    a, b = scenarios.paper(1, 3), scenarios.paper(1, 3)
    np.testing.assert_array_equal(a.positions, b.positions)
    rng = np.random.default_rng(3)
    c = scenarios.paper(1, rng)
    np.testing.assert_array_equal(a.positions, c.positions)
    with pytest.raises(ValueError, match="scenario must be 1 or 2"):
        scenarios.paper(3, 0)
    with pytest.raises(TypeError, match="seed must be an int or a numpy Generator"):
        scenarios.paper(1, 1.5)


def test_hardware_experiments():
    h1, h2 = scenarios.hardware(1), scenarios.hardware(2)
    np.testing.assert_array_equal(h1.supplies[:, 0], [15, 10, 20, 5, 10])
    np.testing.assert_array_equal(h1.demands[:, 0], [30, 15])
    np.testing.assert_array_equal(h2.demands[:, 0], [15, 30])
    assert h1.contains(h1.demand_locations).all() and h1.contains(h1.positions).all()
    with pytest.raises(ValueError, match="experiment must be 1 or 2"):
        scenarios.hardware(0)
