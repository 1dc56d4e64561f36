"""The `mixed` scenario family: every draw inside its stated bounds, one draw per seed."""

from __future__ import annotations

import numpy as np

from supply_env import parallel_env
from supply_env.problem.scenarios import MIXED_MAX_DEMANDS, MIXED_MAX_ROBOTS, mixed


def _area(region: np.ndarray) -> float:
    x, y = region[:, 0], region[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))  # > 0 counter-clockwise


def test_draws_stay_within_the_family_bounds():
    sizes, sides = set(), set()
    for seed in range(60):
        s = mixed(seed)
        assert 4 <= s.num_robots <= MIXED_MAX_ROBOTS and 1 <= s.num_demands <= MIXED_MAX_DEMANDS
        assert s.num_resources == 2
        # area 4 up to the rounding of a few products of O(1) numbers
        assert abs(_area(s.region) - 4.0) < 1e-12
        assert np.all(s.contains(s.positions)) and np.all(s.contains(s.demand_locations))
        assert np.all((s.supplies >= 0.0) & (s.supplies <= 20.0))
        assert np.all((s.demands >= 0.0) & (s.demands <= 50.0 * s.num_robots / 10.0))
        sizes.add((s.num_robots, s.num_demands))
        sides.add(s.region.shape[0])
    assert len(sizes) > 20 and sides >= {4, 5, 6, 7, 8}


def test_a_seed_gives_one_draw():
    a, b = mixed(7), mixed(np.random.default_rng(7))
    for field in ("region", "positions", "supplies", "demand_locations", "demands"):
        assert np.array_equal(getattr(a, field), getattr(b, field))


def test_the_env_pads_to_the_family_and_varies_the_team():
    env = parallel_env(scenario="mixed")
    assert len(env.possible_agents) == MIXED_MAX_ROBOTS
    teams = set()
    for seed in range(6):
        env.reset(seed=seed)
        teams.add(env.scenario.num_robots)
    assert len(teams) > 1
