"""The `mixed` scenario family and its held-out variants: every draw inside its stated bounds,
one draw per seed."""

from __future__ import annotations

import numpy as np
import pytest

from supply_env import parallel_env
from supply_env.problem.scenarios import (
    MIXED_HELD_OUT,
    MIXED_MAX_DEMANDS,
    MIXED_MAX_ROBOTS,
    MIXED_PAPERS_SHARE,
    MIXED_WIDE_DEMAND_FACTOR,
    MIXED_WIDE_SINGLE_TYPE,
    mixed,
    mixed_held_out,
    mixed_papers,
    mixed_wide,
    paper,
)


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


def _padded_draws(scenario: str, seeds: int) -> list:
    """The scenarios an env of ``scenario`` draws at resets 0..seeds-1; it pads to `mixed`'s team."""
    env = parallel_env(scenario=scenario)
    assert len(env.possible_agents) == MIXED_MAX_ROBOTS
    draws = []
    for seed in range(seeds):
        env.reset(seed=seed)
        draws.append(env.scenario)
    return draws


def test_the_env_pads_to_the_family_and_varies_the_team():
    assert len({s.num_robots for s in _padded_draws("mixed", 6)}) > 1


def test_the_wide_family_widens_only_the_demands():
    low, high = MIXED_WIDE_DEMAND_FACTOR
    factors, singles, demands = [], 0, 0
    for seed in range(400):
        s, base = mixed_wide(seed), mixed(np.random.default_rng(seed))
        assert s.name == "mixed-wide"
        for field in ("region", "positions", "supplies", "demand_locations"):
            assert np.array_equal(getattr(s, field), getattr(base, field))  # drawn first, as in `mixed`
        kept = s.demands > 0.0
        ratio = s.demands[kept] / base.demands[kept]
        assert np.ptp(ratio) <= 1e-12 * ratio[0]  # one factor per episode, up to one rounding
        assert low <= ratio[0] <= high
        assert np.all(kept.sum(axis=1) >= 1)  # a demand drops at most one of its two types
        factors.append(ratio[0])
        singles += int(np.sum(~kept.all(axis=1)))
        demands += s.num_demands
    # log-uniform: the log factor's mean and the single-type share, within 4 standard errors
    logs = np.log(factors)
    assert abs(logs.mean() - np.log(low * high) / 2) < 4 * (np.log(high / low) / np.sqrt(12)) / np.sqrt(len(logs))
    p = MIXED_WIDE_SINGLE_TYPE
    assert abs(singles / demands - p) < 4 * np.sqrt(p * (1 - p) / demands)


def test_the_env_takes_the_wide_family():
    assert _padded_draws("mixed-wide", 3)[2].name == "mixed-wide"


def test_the_papers_family_draws_each_part_as_its_own_function():
    counts = {"mixed": 0, "paper1": 0, "paper2": 0}
    draws = 600
    for seed in range(draws):
        s = mixed_papers(seed)
        counts[s.name] += 1
        # the same generator, advanced past the choice, gives the part's own draw
        rng = np.random.default_rng(seed)
        if rng.random() < MIXED_PAPERS_SHARE:
            twin = paper(1 if rng.random() < 0.5 else 2, rng)
        else:
            twin = mixed(rng)
        assert twin.name == s.name
        for field in ("region", "positions", "supplies", "demand_locations", "demands"):
            assert np.array_equal(getattr(s, field), getattr(twin, field))
    # the shares of paper episodes and of scenario 1 among them, within 4 standard errors
    p, papers = MIXED_PAPERS_SHARE, counts["paper1"] + counts["paper2"]
    assert abs(papers / draws - p) < 4 * np.sqrt(p * (1 - p) / draws)
    assert abs(counts["paper1"] / papers - 0.5) < 4 * np.sqrt(0.25 / papers)


def test_the_env_pads_the_papers_family_to_mixed():
    assert {s.name for s in _padded_draws("mixed-papers", 12)} == {"mixed", "paper1", "paper2"}


def _convex_counter_clockwise(region: np.ndarray) -> bool:
    edges = np.roll(region, -1, axis=0) - region
    turns = edges[:, 0] * np.roll(edges[:, 1], -1) - edges[:, 1] * np.roll(edges[:, 0], -1)
    return bool(np.all(turns > 0))


@pytest.mark.parametrize("variant", MIXED_HELD_OUT)
def test_held_out_draws_leave_the_family_in_one_way_only(variant):
    robots, demands = MIXED_HELD_OUT[variant]
    for seed in range(20):
        s = mixed_held_out(variant, seed)
        assert s.name == variant and s.num_resources == 2
        assert s.num_robots == robots if variant in ("mixed-n64", "mixed-n128") else 4 <= s.num_robots <= robots
        assert s.num_demands == 6 if variant == "mixed-m6" else 1 <= s.num_demands <= demands
        assert abs(_area(s.region) - 4.0) < 1e-12 and _convex_counter_clockwise(s.region)
        assert np.all(s.contains(s.positions)) and np.all(s.contains(s.demand_locations))
        assert np.all((s.demands >= 0.0) & (s.demands <= 50.0 * s.num_robots / 10.0))
        if variant == "mixed-triangle":
            sides = np.linalg.norm(np.roll(s.region, -1, axis=0) - s.region, axis=1)
            assert s.region.shape == (3, 2) and np.ptp(sides) < 1e-12  # equilateral
        if variant == "mixed-irregular":
            x, y = s.region[:, 0], s.region[:, 1]
            cross = x * np.roll(y, -1) - np.roll(x, -1) * y
            assert abs(np.sum((x + np.roll(x, -1)) * cross)) < 1e-12  # centroid at 0
            assert 3 <= s.region.shape[0] <= 10


def test_held_out_region_shapes_are_not_the_familys():
    irregular = {mixed_held_out("mixed-irregular", seed).region.shape[0] for seed in range(30)}
    assert len(irregular) > 2  # a spread of side counts, not one regular shape
    for seed in range(30):
        region = mixed_held_out("mixed-irregular", seed).region
        sides = np.linalg.norm(np.roll(region, -1, axis=0) - region, axis=1)
        assert np.ptp(sides) > 1e-3  # never a regular polygon


def test_the_env_pads_to_a_held_out_variant():
    env = parallel_env(scenario="mixed-n64")
    assert len(env.possible_agents) == 64
    env.reset(seed=3)
    assert env.scenario.num_robots == 64
    with pytest.raises(ValueError, match=r"variant must be one of .*got 'mixed-n5'"):
        mixed_held_out("mixed-n5")
