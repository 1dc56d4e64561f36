"""Observations for any team (issue 24, part 1): ``comm_radius``, ``demand_slots``, ``hidden_capacity``.

Each option is checked against an independent reading of the true state (robot positions,
demand locations, `Scenario.hidden`), and the defaults against today's layout bit for bit.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

import supply_env
from supply_env import Scenario
from supply_env.envs.layouts import ObservationLayout

SQUARE = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])


def team(n: int, m: int, seed: int, k: int = 2) -> Scenario:
    """A random team of ``n`` robots and ``m`` demands with ``k`` resources on the paper's square."""
    rng = np.random.default_rng(seed)
    return Scenario(
        region=SQUARE,
        demand_locations=rng.uniform(-0.9, 0.9, (m, 2)),
        demands=rng.uniform(5.0, 50.0, (m, k)),
        supplies=rng.uniform(0.0, 20.0, (n, k)),
        positions=rng.uniform(-0.95, 0.95, (n, 2)),
    )


def half_side(scenario: Scenario) -> float:
    """The observations' position scale: half the longer side of the region's bounding box."""
    xmin, ymin, xmax, ymax = scenario.bounds
    return max(xmax - xmin, ymax - ymin) / 2.0


def rollout(venv, steps: int, seed: int = 0) -> Iterator[np.ndarray]:
    """Observations of a seeded random rollout (the actions are the same for every env), each
    yielded while ``venv`` is in the state it was built from."""
    rng = np.random.default_rng(seed)
    obs, _ = venv.reset(seed=3)
    yield obs
    for _ in range(steps):
        obs, *_ = venv.step(rng.uniform(-1.0, 1.0, (venv.num_envs, venv.num_agents, 2)))
        yield obs


def test_defaults_and_explicit_defaults_give_the_same_observations():
    base = rollout(supply_env.vector_env("paper2", num_envs=3), 4)
    slots = supply_env.vector_env("paper2", num_envs=3).settings.max_demands
    explicit = rollout(
        supply_env.vector_env("paper2", num_envs=3, demand_slots=slots, comm_radius=None, hidden_capacity=False), 4
    )
    far = rollout(supply_env.vector_env("paper2", num_envs=3, comm_radius=1e9), 4)  # every robot within reach
    for a, b, c in zip(base, explicit, far):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)


@pytest.mark.parametrize("radius", [0.3, 0.7])
def test_comm_radius_keeps_the_nearest_robots_within_reach(radius):
    venv = supply_env.vector_env("paper1", num_envs=4, comm_radius=radius)
    lay = venv.observation_layout
    for obs in rollout(venv, 3):
        fields = lay.unpack(obs)
        positions, present = venv.positions, venv.present
        for e in range(venv.num_envs):
            n = int(present[e].sum())
            scale = half_side(venv.scenarios[e])
            for i in range(n):
                others = [l for l in range(n) if l != i]
                dist = np.array([np.hypot(*(positions[e, l] - positions[e, i])) for l in others])
                expected = min(lay.num_neighbours, int(np.sum(dist <= radius)))
                flags = fields["neighbour_present"][e, i]
                assert flags.tolist() == [1.0] * expected + [0.0] * (lay.num_neighbours - expected)
                seen = np.hypot(*fields["neighbour_relative_position"][e, i, :expected].T) * scale
                # float32 relative positions of |x| <= 2: 2 ulp(2) = 4.8e-7 each, times the scale (1 m)
                np.testing.assert_allclose(seen, np.sort(dist)[:expected], atol=1e-6)
                assert np.all(fields["neighbour_relative_position"][e, i, expected:] == 0.0)
                assert np.all(fields["neighbour_supplies"][e, i, expected:] == 0.0)


def test_more_demand_slots_than_demands_pad_today_s_layout():
    base = supply_env.vector_env("paper2", num_envs=2)
    wide = supply_env.vector_env("paper2", num_envs=2, demand_slots=8)
    for a, b in zip(rollout(base, 3), rollout(wide, 3)):
        fa, fb = base.observation_layout.unpack(a), wide.observation_layout.unpack(b)
        m = base.observation_layout.num_demand_slots
        for name in fa:
            if name.startswith("demand_"):
                np.testing.assert_array_equal(fb[name][:, :, :m], fa[name])
                assert np.all(fb[name][:, :, m:] == 0.0)
            else:
                np.testing.assert_array_equal(fb[name], fa[name])


def test_fewer_demand_slots_hold_each_robot_s_nearest_demands():
    venv = supply_env.vector_env("paper2", num_envs=4, demand_slots=2)
    lay = venv.observation_layout
    assert lay.num_demand_slots == 2 and venv.settings.max_demands == 4
    for obs in rollout(venv, 3):
        fields = lay.unpack(obs)
        for e, scenario in enumerate(venv.scenarios):
            for i in range(scenario.num_robots):
                offsets = scenario.demand_locations - venv.positions[e, i]
                order = np.argsort(np.hypot(*offsets.T), kind="stable")[:2]
                scale = half_side(scenario)
                # float32 entries of |x| <= 2: within 2.4e-7 each, times the scale (1 m)
                np.testing.assert_allclose(fields["demand_relative_location"][e, i] * scale, offsets[order], atol=1e-6)
                np.testing.assert_allclose(
                    fields["demand_quantities"][e, i], scenario.demands[order].astype(np.float32), rtol=0
                )
                assert np.all(fields["demand_present"][e, i] == 1.0)


def test_one_observation_size_for_any_team_and_demand_count():
    sizes = set()
    for n, m in [(4, 1), (4, 4), (32, 1), (32, 4), (64, 8)]:
        venv = supply_env.vector_env(team(n, m, seed=n + m), num_envs=1, demand_slots=8, comm_radius=0.5)
        obs, _ = venv.reset(seed=0)
        sizes.add(obs.shape[-1])
        assert venv.single_observation_space.contains(obs[0, 0])
    assert sizes == {ObservationLayout(2, 8, 6, presence=True).size}


def test_hidden_capacity_observes_the_hidden_scenario_and_rewards_the_true_one():
    scenario = team(7, 3, seed=5)
    kwargs = {"num_envs": 2, "max_cycles": 3}  # the autoreset resets copies one at a time
    hidden = supply_env.vector_env(scenario, hidden_capacity=True, **kwargs)
    reference = supply_env.vector_env(scenario.hidden(), **kwargs)
    true = supply_env.vector_env(scenario, **kwargs)
    rng = np.random.default_rng(1)
    for venv in (hidden, reference, true):
        venv.reset(seed=0)
    for _ in range(7):
        actions = rng.uniform(-1.0, 1.0, (2, 7, 2))
        (oh, rh, *_, ih), (orf, *_), (ot, rt, *_, it) = (v.step(actions) for v in (hidden, reference, true))
        np.testing.assert_array_equal(oh, orf)  # motion ignores capacities: same positions, same cells
        np.testing.assert_array_equal(rh, rt)
        np.testing.assert_array_equal(ih["team_cost"], it["team_cost"])
        np.testing.assert_array_equal(hidden.state(), true.state())
        assert not np.array_equal(oh, ot)
    supplies = hidden.observation_layout.unpack(oh)["neighbour_supplies"]
    assert set(np.unique(supplies)) <= {0.0, 1.0}


def test_hidden_capacity_follows_the_remaining_quantities_under_delivery():
    venv = supply_env.vector_env("paper1", num_envs=2, hidden_capacity=True, delivery=True, max_cycles=100)
    lay = venv.observation_layout
    initial = None
    for obs in rollout(venv, 60):
        initial = [sc.supplies.sum() for sc in venv.scenarios] if initial is None else initial
        fields = lay.unpack(obs)
        for e, scenario in enumerate(venv.scenarios):
            n, m = scenario.num_robots, scenario.num_demands
            np.testing.assert_array_equal(fields["supplies"][e, :n], (scenario.supplies > 0).astype(np.float32))
            np.testing.assert_array_equal(
                fields["demand_quantities"][e, 0, :m], (scenario.demands > 0).astype(np.float32)
            )
    assert any(sc.supplies.sum() < before for sc, before in zip(venv.scenarios, initial))  # supply was handed over


def test_parallel_env_variable_roster_takes_the_options():
    env = supply_env.parallel_env(scenario="paper2", roster="variable", demand_slots=6, comm_radius=0.4)
    observations, _ = env.reset(seed=0)
    assert env.observation_layout == ObservationLayout(2, 6, 6, presence=False)
    assert {o.shape for o in observations.values()} == {(env.observation_layout.size,)}


@pytest.mark.parametrize(
    ("kwargs", "error", "words"),
    [
        ({"comm_radius": -1.0}, ValueError, "comm_radius must be a finite number > 0 or None, got -1.0"),
        ({"comm_radius": "far"}, TypeError, "comm_radius"),
        ({"demand_slots": 0}, ValueError, "demand_slots must be >= 1, got 0"),
        ({"demand_slots": 2.5}, TypeError, "demand_slots"),
        ({"hidden_capacity": 1}, TypeError, "hidden_capacity must be a bool, got 1"),
    ],
)
def test_bad_values_are_refused_in_one_line(kwargs, error, words):
    with pytest.raises(error) as raised:
        supply_env.vector_env("paper1", num_envs=1, **kwargs)
    assert words in str(raised.value) and "\n" not in str(raised.value)
