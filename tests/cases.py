"""Scenario cases shared by the maths tests: the geometries the core issue asks to cover."""

from __future__ import annotations

import numpy as np

from supply_env import Scenario
from supply_env.problem import scenarios

PENTAGON = np.array([[-1.0, -0.8], [0.9, -1.0], [1.2, 0.3], [0.1, 1.1], [-1.1, 0.5]])

#: The smallest valid scenario's fields (two robots, one demand, two resources): the
#: validation tests change one field at a time.
GOOD = dict(
    region=scenarios.SQUARE,
    demand_locations=[[0.0, 0.0]],
    demands=[[1.0, 2.0]],
    supplies=[[1.0, 0.0], [0.0, 3.0]],
    positions=[[0.5, 0.5], [-0.5, 0.2]],
)


def _base(**changes) -> Scenario:
    return scenarios.paper(1, seed=3).replace(**changes)


def maths_cases() -> dict[str, Scenario]:
    """name -> Scenario, each a case the issue names."""
    rng = np.random.default_rng(42)
    s1 = scenarios.paper(1, seed=7)
    n = s1.num_robots
    cases = {
        "paper1": s1,
        "paper2": scenarios.paper(2, seed=5),
        "pentagon": Scenario(
            region=PENTAGON,
            demand_locations=np.array([[-0.4, -0.3], [0.6, 0.5]]),
            demands=np.array([[40.0, 10.0], [0.0, 30.0]]),
            supplies=rng.uniform(0, 20, size=(7, 2)),
            positions=np.array(
                [[-0.6, -0.5], [0.5, -0.6], [0.8, 0.2], [0.1, 0.7], [-0.7, 0.3], [0.0, 0.0], [0.3, -0.2]]
            ),
            name="pentagon",
        ),
        "sigma": s1.replace(Sigma=np.array([[1.5, 0.4], [0.4, 0.7]])),
        "bunched": s1.replace(positions=-0.97 + 0.15 * rng.random((n, 2))),
        "boundary": s1.replace(
            positions=np.concatenate(
                [np.array([[-1.0, 0.3], [1.0, -0.2], [0.4, 1.0], [-0.5, -1.0]]), rng.uniform(-0.8, 0.8, (n - 4, 2))]
            )
        ),
        # robot 2 carries nothing: in no partition; robot 0 alone carries resource 0 -> alone in partition 0
        "no_partition_single": Scenario(
            region=scenarios.SQUARE,
            demand_locations=np.array([[-0.5, -0.5], [0.5, 0.5]]),
            demands=np.array([[75.0, 0.0], [0.0, 60.0]]),
            supplies=np.array([[10.0, 0.0], [0.0, 5.0], [0.0, 0.0], [0.0, 12.0], [0.0, 3.0]]),
            positions=np.array([[-0.2, -0.1], [0.6, 0.2], [0.0, 0.9], [0.3, 0.7], [-0.6, 0.4]]),
            name="no_partition_single",
        ),
        "hardware": scenarios.hardware(1).replace(
            positions=np.array([[2.5, 1.2], [4.0, 2.0], [5.5, 1.0], [6.5, 2.2], [3.2, 0.6]])
        ),
    }
    return cases


#: Every array `evaluate(..., derivatives=True, pairwise=True)` returns, for finiteness checks.
COVERAGE_ARRAYS = (
    "mass",
    "centroid",
    "cost",
    "dmass_dp",
    "dcentroid_dp",
    "dcost_dp",
    "dmass_dt",
    "dcentroid_dt",
    "dcost_dt",
    "dmass_dp_all",
    "dcentroid_dp_all",
)
