"""The PettingZoo ParallelEnv: ecosystem conformance, determinism, observations, rewards, errors."""

from __future__ import annotations

import copy as copy_module
import functools
import pickle
import re
import warnings

import numpy as np
import pettingzoo
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test, state_test
from pettingzoo.utils.conversions import parallel_to_aec

from supply_env import Scenario
from supply_env.control.motion import step_positions
from supply_env.envs.parallel import (
    ENV_TAU,
    LOG10_RANGE,
    SCENARIO_NAMES,
    SupplyCoverageParallelEnv,
    aec_env,
    parallel_env,
)
from supply_env.maths.coverage import evaluate
from supply_env.problem import scenarios
from supply_env.registration import ENV_IDS
from tests.cases import maths_cases

# Conformance runs are kept short (hardware steps cost ~60 ms on the 9 m arena).
CYCLES = 3

# every way to name an env: the four scenarios, and every registered id through PettingZoo's make
ENV_FACTORIES = {name: functools.partial(parallel_env, scenario=name) for name in SCENARIO_NAMES}
ENV_FACTORIES.update({env_id: functools.partial(pettingzoo.make, "parallel", env_id) for env_id in ENV_IDS})


def _random_actions(env, rng):
    """Actions uniform on the unit disk's bounding box (some outside the disk on purpose)."""
    return {a: rng.uniform(-1.0, 1.0, size=2) for a in env.agents}


# --- PettingZoo's own test suites -------------------------------------------------------------
@pytest.mark.parametrize("name", list(ENV_FACTORIES))
def test_parallel_api(name):
    """PettingZoo's API test, and it must not warn (it passes unknown reset options, and warns
    when agents vanish before every possible agent is done)."""
    env = ENV_FACTORIES[name](max_cycles=CYCLES)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(env, num_cycles=CYCLES)
    assert [str(w.message) for w in caught] == []


def test_variable_roster_is_why_the_api_test_warned():
    """The check above can fail: the variable roster ends with fewer agents than possible."""
    env = parallel_env(scenario="paper1", roster="variable", max_cycles=CYCLES)
    env.reset(seed=0)
    assert len(env.agents) < len(env.possible_agents)  # seed 0 draws fewer than 15 robots
    with pytest.warns(UserWarning, match="not all possible_agents are terminated"):
        parallel_api_test(env, num_cycles=CYCLES)


def test_reset_options_typos_are_errors_and_other_keys_belong_to_other_layers():
    env = parallel_env(scenario="paper2")
    with pytest.raises(ValueError, match=r"options key 'scenarios'; did you mean 'scenario'\?"):
        env.reset(seed=0, options={"scenarios": scenarios.paper(2, seed=1)})
    with pytest.raises(ValueError, match="'Scenario'"):
        env.reset(seed=0, options={"Scenario": scenarios.paper(2, seed=1)})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env.reset(seed=0, options={"options": 1, "seed": 3})  # e.g. a wrapper's own keys


def test_info_keys_are_the_docstring_table():
    """Every key of info[agent] is documented in the Info table of the env docstring."""
    doc = SupplyCoverageParallelEnv.__doc__
    table = doc.split("## Info")[1].split("##")[0]
    documented = set(re.findall(r"^\s*\| ``(\w+)``", table, flags=re.M))
    env = parallel_env(scenario="paper1", max_cycles=2)
    _, infos = env.reset(seed=0)
    _, _, _, _, step_infos = env.step({a: np.zeros(2) for a in env.agents})
    keys = {k for info in [*infos.values(), *step_infos.values()] for k in info}
    assert keys == documented == {"present", "cost", "team_cost"}


def test_supply_env_exports_both_pettingzoo_apis():
    from pettingzoo import AECEnv, ParallelEnv

    import supply_env

    assert isinstance(supply_env.parallel_env(scenario="paper2"), ParallelEnv)
    assert isinstance(supply_env.aec_env(scenario="paper2"), AECEnv)


def test_action_space_is_float32_and_float64_actions_are_used_exactly():
    env = parallel_env(scenario="paper2", max_cycles=3)
    env.reset(seed=0)
    assert all(env.action_space(a).dtype == np.float32 for a in env.possible_agents)
    assert all(env.observation_space(a).dtype == np.float32 for a in env.possible_agents)
    action = np.array([0.1 + 1e-12, -0.3])  # not representable in float32
    before = env.positions.copy()
    env.step({a: action for a in env.agents})
    sc = env.scenario
    commanded = np.tile(action, (sc.num_robots, 1))
    assert np.array_equal(env.positions, step_positions(sc, before, sc.v_max * commanded))
    as_float32 = commanded.astype(np.float32).astype(np.float64)
    assert not np.array_equal(env.positions, step_positions(sc, before, sc.v_max * as_float32))


def _continue(env, steps, seed):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        actions = {a: rng.uniform(-1.0, 1.0, size=2).astype(np.float32) for a in env.agents}
        obs, rew, term, trunc, info = env.step(actions)
        out.append((obs, rew, term, trunc, info, env.positions.copy()))
    out.append(env.reset())  # the next unseeded episode continues the env's generator
    return out


def _assert_same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        for u, v in zip(x, y):
            if isinstance(u, dict):
                assert u.keys() == v.keys()
                for key in u:
                    np.testing.assert_array_equal(u[key], v[key])
            else:
                np.testing.assert_array_equal(u, v)


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
@pytest.mark.parametrize("roster", ["fixed", "variable"])
def test_a_copy_taken_mid_episode_continues_identically(how, roster):
    env = parallel_env(scenario="paper1", max_cycles=6, roster=roster)
    env.reset(seed=3)
    for _ in range(2):  # mid-episode: positions and velocities have moved on from the reset
        env.step({a: np.full(2, 0.5) for a in env.agents})
    copy = copy_module.deepcopy(env) if how == "deepcopy" else pickle.loads(pickle.dumps(env))
    assert copy is not env and copy.positions is not env.positions
    _assert_same(_continue(env, 3, seed=1), _continue(copy, 3, seed=1))


@pytest.mark.parametrize("name", list(ENV_FACTORIES))
def test_parallel_seed(name):
    parallel_seed_test(functools.partial(ENV_FACTORIES[name], max_cycles=CYCLES), num_cycles=CYCLES)


@pytest.mark.parametrize("name", list(ENV_FACTORIES))
def test_state(name):
    make = functools.partial(ENV_FACTORIES[name], max_cycles=CYCLES)
    state_test(parallel_to_aec(make()), make(), num_cycles=2)


def test_aec_env_is_the_parallel_env_through_pettingzoos_converter():
    from pettingzoo import AECEnv

    env = aec_env(scenario="paper2", max_cycles=2)
    assert isinstance(env, AECEnv)
    assert isinstance(env.unwrapped, SupplyCoverageParallelEnv)


# --- determinism over a long horizon ------------------------------------------------------------
@pytest.mark.slow
def test_two_instances_agree_for_hundreds_of_steps():
    """PettingZoo's seed test compares about one step; this runs 300 steps and a second,
    unseeded episode (which must continue the same random stream in both instances)."""
    envs = [parallel_env(scenario="paper1", max_cycles=250) for _ in range(2)]
    rngs = [np.random.default_rng(7) for _ in range(2)]
    outs = [env.reset(seed=123) for env in envs]
    assert outs[0][0].keys() == outs[1][0].keys()
    steps = 0
    for episode_length in (250, 50):
        for _ in range(episode_length):
            results = [env.step(_random_actions(env, rng)) for env, rng in zip(envs, rngs)]
            steps += 1
            (obs0, rew0, term0, trunc0, info0), (obs1, rew1, term1, trunc1, info1) = results
            assert obs0.keys() == obs1.keys()
            for agent in obs0:
                np.testing.assert_array_equal(obs0[agent], obs1[agent])
            assert rew0 == rew1 and term0 == term1 and trunc0 == trunc1 and info0 == info1
            np.testing.assert_array_equal(envs[0].positions, envs[1].positions)
            np.testing.assert_array_equal(envs[0].state(), envs[1].state())
            if not envs[0].agents:
                break
        assert all(trunc0.values()) == (episode_length == 250)
        outs = [env.reset() for env in envs]  # unseeded: continues each env's np_random
        np.testing.assert_array_equal(envs[0].positions, envs[1].positions)
    assert steps == 300


def test_seed_controls_the_drawn_scenario():
    env = parallel_env(scenario="paper1")
    env.reset(seed=5)
    first = env.scenario
    env.reset(seed=5)
    np.testing.assert_array_equal(env.scenario.supplies, first.supplies)
    np.testing.assert_array_equal(env.scenario.positions, first.positions)
    # the env draws exactly what scenarios.paper draws from the same generator
    expected = scenarios.paper(1, seed=np.random.Generator(np.random.PCG64(5)))
    np.testing.assert_array_equal(first.supplies, expected.supplies)
    env.reset(seed=6)
    assert not np.array_equal(env.scenario.positions[:2], first.positions[:2])


@pytest.mark.parametrize("roster", ["fixed", "variable"])
def test_team_size_follows_the_roster(roster):
    """Fixed (default): every possible robot is an agent at every reset; variable: only the
    drawn team (PettingZoo's agents-subset semantics). ``present_agents`` is the team in both."""
    env = parallel_env(scenario="paper1") if roster == "fixed" else parallel_env(scenario="paper1", roster=roster)
    assert env.possible_agents == [f"robot_{i}" for i in range(15)]
    sizes = set()
    for seed in range(12):
        observations, infos = env.reset(seed=seed)
        n = env.scenario.num_robots
        sizes.add(n)
        assert env.present_agents == env.possible_agents[:n]
        assert env.agents == (env.possible_agents if roster == "fixed" else env.possible_agents[:n])
        assert set(observations) == set(infos) == set(env.agents)
        assert [a for a in env.agents if infos[a]["present"]] == env.present_agents
    assert len(sizes) > 3  # N is drawn from 5..15


# --- observations, state, reward ----------------------------------------------------------------
def test_observation_entries_match_the_coverage():
    env = parallel_env(scenario="paper1", num_neighbours=3)
    env.reset(seed=2)
    observations, *_ = env.step({a: np.array([0.5, -0.3]) for a in env.agents})
    sc, cov, lay = env.scenario, env.coverage, env.observation_layout
    p = env.positions
    centre, h = np.array([0.0, 0.0]), 1.0  # the paper's square [-1, 1]^2
    f32 = {"rtol": 2e-7, "atol": 2e-7}  # observations are float32
    for i, agent in enumerate(env.present_agents):
        o = lay.unpack(observations[agent])
        np.testing.assert_allclose(o["position"], (p[i] - centre) / h, **f32)
        np.testing.assert_allclose(o["velocity"], env.velocities[i] / sc.v_max, **f32)
        np.testing.assert_allclose(o["supplies"], sc.supplies[i], rtol=2e-7)
        np.testing.assert_array_equal(o["demand_present"], [1.0, 1.0])
        np.testing.assert_array_equal(o["demand_member"], cov.member[:, i])
        np.testing.assert_allclose(o["demand_relative_location"], (sc.demand_locations - p[i]) / h, **f32)
        np.testing.assert_allclose(o["demand_relative_centroid"], (cov.centroid[:, i] - p[i]) / h, **f32)
        member = cov.member[:, i]
        np.testing.assert_allclose(o["demand_log_mass"][member], np.log10(cov.mass[member, i]), rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(o["demand_log_cost"][member], np.log10(cov.cost[member, i]), rtol=1e-6, atol=1e-5)
        np.testing.assert_array_equal(o["demand_log_mass"][~member], 0.0)
        np.testing.assert_array_equal(o["demand_neighbour_count"], cov.neighbours[:, i].sum(axis=1))
        np.testing.assert_allclose(o["demand_quantities"], sc.demands, rtol=2e-7)
        # nearest robots, closest first
        dist = np.hypot(*(p - p[i]).T)
        dist[i] = np.inf
        nearest = np.argsort(dist, kind="stable")[:3]
        np.testing.assert_array_equal(o["neighbour_present"], 1.0)
        np.testing.assert_allclose(o["neighbour_relative_position"], (p[nearest] - p[i]) / h, **f32)
        np.testing.assert_allclose(o["neighbour_supplies"], sc.supplies[nearest], rtol=2e-7)


def test_padding_of_demands_and_neighbours():
    # paper2 pads to 4 demand slots; a team of 3 robots has only 2 neighbours to show
    sc = scenarios.paper(2, seed=0)
    small = sc.replace(supplies=sc.supplies[:3], positions=sc.positions[:3])
    env = parallel_env(scenario="paper2", num_neighbours=4)
    observations, _ = env.reset(options={"scenario": small})
    o = env.observation_layout.unpack(observations["robot_0"])
    m = small.num_demands
    np.testing.assert_array_equal(o["demand_present"], [1.0] * m + [0.0] * (4 - m))
    np.testing.assert_array_equal(o["demand_quantities"][m:], 0.0)
    np.testing.assert_array_equal(o["neighbour_present"], [1.0, 1.0, 0.0, 0.0])
    np.testing.assert_array_equal(o["neighbour_relative_position"][2:], 0.0)


def test_state_layout_round_trip():
    env = parallel_env(scenario="paper2")
    env.reset(seed=1)
    st = env.state_layout.unpack(env.state())
    sc, cov = env.scenario, env.coverage
    n, m = sc.num_robots, sc.num_demands
    np.testing.assert_array_equal(st["robot_present"], np.r_[np.ones(n), np.zeros(10 - n)])
    np.testing.assert_allclose(st["robot_position"][:n], sc.positions, rtol=2e-7, atol=2e-7)
    np.testing.assert_array_equal(st["demand_present"], np.r_[np.ones(m), np.zeros(4 - m)])
    np.testing.assert_array_equal(st["cell_member"][:m, :n], cov.member)
    member = cov.member
    np.testing.assert_allclose(st["cell_log_cost"][:m, :n][member], np.log10(cov.cost[member]), rtol=1e-6, atol=1e-5)
    assert env.state().shape == env.state_space.shape


def test_log_scale_covers_the_hardware_arena():
    """The 9 m arena's costs reach ~1e52; the log entries must not be clipped."""
    env = parallel_env(scenario="hardware1")
    observations, infos = env.reset(seed=0)
    cov = env.coverage
    assert np.max(cov.cost) > 1e40  # the regime this test is about
    o = env.observation_layout.unpack(np.stack([observations[a] for a in env.present_agents]))
    np.testing.assert_allclose(o["demand_log_cost"].T[cov.member], np.log10(cov.cost[cov.member]), rtol=1e-6)
    assert np.all(np.abs(o["demand_log_cost"]) < LOG10_RANGE)


@pytest.mark.parametrize(
    "reward, transform",
    [("individual", "none"), ("team", "none"), (0.3, "none"), ("individual", "log1p"), (0.0, "log1p")],
)
def test_rewards_are_the_papers_cost(reward, transform):
    env = parallel_env(scenario="paper1", reward=reward, reward_transform=transform)
    env.reset(seed=4)
    _, rewards, _, _, infos = env.step({a: np.array([0.2, 0.9]) for a in env.agents})
    # the env's one evaluate call, redone independently
    cov = evaluate(env.scenario, env.positions, tau=env.tau)
    individual, team = cov.cost.sum(axis=0), cov.total_cost
    w = {"individual": 1.0, "team": 0.0}.get(reward, reward)
    blended = w * individual + (1 - w) * team
    expected = -np.log1p(blended) if transform == "log1p" else -blended
    got = np.array([rewards[a] for a in env.present_agents])
    np.testing.assert_allclose(got, expected, rtol=1e-13)
    # info always carries the raw costs, whatever the reward
    np.testing.assert_allclose([infos[a]["cost"] for a in env.present_agents], individual, rtol=1e-13)
    assert all(infos[a]["team_cost"] == pytest.approx(team, rel=1e-13) for a in env.present_agents)
    if reward == "individual" and transform == "none":
        assert sum(rewards.values()) == pytest.approx(-team, rel=1e-12)  # eq. (9): J = sum_i J_i


@pytest.mark.slow
def test_default_tau_reward_accuracy():
    """The env's coarser default quadrature keeps every robot's cost and the team cost within
    1e-4 relative of an accurate evaluation (tau = 2: ~1e-8, docs/accuracy.md)."""
    cases = dict(maths_cases())
    for name in SCENARIO_NAMES:
        env = parallel_env(scenario=name)
        env.reset(seed=11)
        cases[name + "_start"] = env.scenario
        rng = np.random.default_rng(0)
        for _ in range(20):
            env.step(_random_actions(env, rng))
        cases[name + "_moved"] = env.scenario.replace(positions=env.positions)
    worst_team = worst_robot = 0.0
    for name, sc in cases.items():
        coarse = evaluate(sc, sc.positions, tau=ENV_TAU)
        fine = evaluate(sc, sc.positions, tau=2.0)
        team_err = abs(coarse.total_cost - fine.total_cost) / fine.total_cost
        robot = fine.cost.sum(axis=0)
        active = robot > 0
        robot_err = np.max(np.abs(coarse.cost.sum(axis=0) - robot)[active] / robot[active])
        assert team_err < 1e-4 and robot_err < 1e-4, (name, team_err, robot_err)
        worst_team, worst_robot = max(worst_team, team_err), max(worst_robot, robot_err)
    print(f"worst relative error at tau={ENV_TAU}: team {worst_team:.2e}, robot {worst_robot:.2e}")


# --- dynamics and actions ------------------------------------------------------------------------
def test_actions_move_robots_by_dt_v_max_and_are_scaled_onto_the_disk():
    sc = scenarios.paper(2, seed=0).replace(positions=np.zeros((10, 2)) + np.linspace(-0.5, 0.5, 10)[:, None])
    env = parallel_env(scenario=sc)
    env.reset()
    before = env.positions.copy()
    inside, outside = np.array([0.6, -0.3]), np.array([3.0, 4.0])
    actions = {a: inside for a in env.agents}
    actions["robot_0"] = outside
    env.step(actions)
    step = sc.dt * sc.v_max
    np.testing.assert_allclose(env.positions[1:] - before[1:], np.tile(step * inside, (9, 1)), rtol=0, atol=1e-15)
    np.testing.assert_allclose(env.positions[0] - before[0], step * outside / 5.0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(env.velocities[0], sc.v_max * outside / 5.0, rtol=1e-12)


def test_robots_stay_in_the_region():
    env = parallel_env(scenario="paper2", max_cycles=40)
    env.reset(seed=0)
    while env.agents:
        env.step({a: np.array([1.0, 0.0]) for a in env.agents})  # everyone drives into the wall
    assert np.all(env.scenario.contains(env.positions))
    at_wall = env.positions[:, 0] > 1.0 - 1e-5
    assert at_wall.sum() == 3  # the three robots that started at x = 0.9 reached it
    # pressed against the wall their realised speed (fed back to the QP as the previous
    # velocity) is ~0, not the commanded v_max
    assert np.all(np.abs(env.velocities[at_wall, 0]) < 1e-4)
    np.testing.assert_allclose(env.velocities[~at_wall, 0], env.scenario.v_max, rtol=1e-9)


@pytest.mark.parametrize(
    "action, error, match",
    [
        (np.zeros(3), ValueError, r"shape \(2,\)"),
        (np.array([np.nan, 0.0]), ValueError, "finite"),
        (np.array([np.inf, 0.0]), ValueError, "finite"),
        ("fast", TypeError, "numeric"),
    ],
)
def test_invalid_actions_are_rejected(action, error, match):
    env = parallel_env(scenario="hardware1")
    env.reset()
    actions = {a: np.zeros(2) for a in env.agents}
    actions["robot_3"] = action
    with pytest.raises(error, match=match):
        env.step(actions)


def test_every_live_agent_must_act_and_only_live_agents():
    env = parallel_env(scenario="paper1", roster="variable")
    env.reset(seed=0)
    n = len(env.agents)
    with pytest.raises(ValueError, match="missing actions"):
        env.step({a: np.zeros(2) for a in env.agents[1:]})
    with pytest.raises(ValueError, match="not alive"):
        env.step({**{a: np.zeros(2) for a in env.agents}, "robot_99": np.zeros(2)})
    if n < 15:
        with pytest.raises(ValueError, match="not alive"):
            env.step({**{a: np.zeros(2) for a in env.agents}, env.possible_agents[n]: np.zeros(2)})


def test_truncation_and_optional_termination():
    env = parallel_env(scenario="hardware2", max_cycles=2)
    env.reset()
    _, _, term, trunc, _ = env.step({a: np.zeros(2) for a in env.agents})
    assert not any(term.values()) and not any(trunc.values()) and env.agents
    _, _, term, trunc, _ = env.step({a: np.zeros(2) for a in env.agents})
    assert all(trunc.values()) and not any(term.values()) and env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})

    env = parallel_env(scenario="hardware2", terminate_below_cost=1e100, max_cycles=None)
    env.reset()
    _, _, term, trunc, _ = env.step({a: np.zeros(2) for a in env.agents})
    assert all(term.values()) and not any(trunc.values()) and env.agents == []


# --- arguments -------------------------------------------------------------------------------------
def test_unknown_arguments_are_named():
    with pytest.raises(TypeError, match="max_cylces"):
        parallel_env(max_cylces=10)
    with pytest.raises(TypeError, match="max_cylces"):
        SupplyCoverageParallelEnv(max_cylces=10)


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"scenario": "paper3"}, ValueError, "paper3"),
        ({"scenario": 3}, TypeError, "scenario"),
        ({"max_cycles": 0}, ValueError, "max_cycles"),
        ({"max_cycles": 2.5}, TypeError, "max_cycles"),
        ({"reward": "selfish"}, ValueError, "selfish"),
        ({"reward": 1.5}, ValueError, "1.5"),
        ({"reward_transform": "log"}, ValueError, "log"),
        ({"num_neighbours": -1}, ValueError, "num_neighbours"),
        ({"tau": 0.0}, ValueError, "tau"),
        ({"tau": "fine"}, TypeError, "tau"),
        ({"time_mode": "later"}, ValueError, "later"),
        ({"terminate_below_cost": -1.0}, ValueError, "terminate_below_cost"),
        ({"max_robots": 3}, ValueError, "max_robots"),
        ({"max_demands": 1, "scenario": "paper2"}, ValueError, "max_demands"),
        ({"render_mode": "ansi"}, ValueError, "ansi"),
    ],
)
def test_invalid_arguments_are_named(kwargs, error, match):
    with pytest.raises(error, match=match):
        parallel_env(**kwargs)


def test_scenario_objects_and_callables():
    fixed = scenarios.hardware(2)
    env = parallel_env(scenario=fixed)
    env.reset(seed=0)
    assert env.scenario is fixed and env.possible_agents == [f"robot_{i}" for i in range(5)]

    def draw(rng: np.random.Generator) -> Scenario:
        """A family of 2..30 robots around one demand."""
        n = int(rng.integers(2, 31))
        return Scenario(
            region=scenarios.SQUARE,
            demand_locations=[[0.0, 0.0]],
            demands=[[10.0]],
            supplies=rng.uniform(1.0, 2.0, (n, 1)),
            positions=rng.uniform(-1.0, 1.0, (n, 2)),
        )

    # the spaces are sized by one probe draw from default_rng(0) ...
    probe = draw(np.random.default_rng(0))
    assert probe.num_robots < 30
    env = parallel_env(scenario=draw)
    assert len(env.possible_agents) == probe.num_robots
    # ... so a larger team fails loudly, naming the fix
    larger = next(s for s in range(1000) if draw(np.random.default_rng(s)).num_robots > probe.num_robots)
    with pytest.raises(ValueError, match="max_robots"):
        env.reset(options={"scenario": draw(np.random.default_rng(larger))})
    env = parallel_env(scenario=draw, max_robots=30)
    env.reset(seed=3)
    expected = draw(np.random.Generator(np.random.PCG64(3)))  # what reset(seed=3) draws from
    np.testing.assert_array_equal(env.scenario.supplies, expected.supplies)
    assert env.present_agents == env.possible_agents[: expected.num_robots]

    with pytest.raises(TypeError, match="Scenario"):
        parallel_env(scenario=lambda rng: "not a scenario")


def test_spaces_are_per_agent_objects_and_stable():
    env = parallel_env(scenario="paper2")
    a, b = env.possible_agents[:2]
    assert env.action_space(a) is env.action_space(a)
    assert env.action_space(a) is not env.action_space(b)  # seeded separately by PettingZoo
    assert env.observation_space(a) == env.observation_space(b)
    with pytest.raises(ValueError, match="unknown agent"):
        env.observation_space("robot_10")


def test_calls_before_reset_fail_clearly():
    env = parallel_env(render_mode="rgb_array")
    for call in (lambda: env.step({}), env.state, env.render, lambda: env.positions, lambda: env.coverage):
        with pytest.raises(RuntimeError, match="reset"):
            call()


@pytest.mark.parametrize("scenario", ["paper1", "hardware1"])
def test_the_env_is_a_view_of_a_one_copy_engine(scenario):
    """The env holds a one-copy vector env without autoreset; its positions, state and
    `coverage` (evaluated with the cell polygons when read) are the engine's copy 0, the latter
    bit for bit (hardware1: the large-arena path)."""
    env = parallel_env(scenario=scenario, max_cycles=3)
    engine = env.engine
    assert engine.num_envs == 1 and not engine.autoreset
    env.reset(seed=2)
    rng = np.random.default_rng(2)
    for _ in range(3):
        n, m = env.scenario.num_robots, env.scenario.num_demands
        cov, batch = env.coverage, engine.coverage
        assert env.coverage is cov and len(cov.cells) == m  # one evaluation per step, when read
        for name in ("member", "mass", "centroid", "cost", "degenerate", "num_points", "log_mass", "log_cost"):
            assert np.array_equal(getattr(cov, name), getattr(batch, name)[0, :m, :n]), name
        assert np.array_equal(cov.neighbours, batch.neighbours[0, :m, :n, :n])
        assert cov.total_cost == batch.total_cost[0] and cov.log_total_cost == batch.log_total_cost[0]
        assert np.array_equal(env.positions, engine.positions[0, :n]) and np.array_equal(env.state(), engine.state()[0])
        env.step({a: rng.uniform(-1, 1, 2) for a in env.present_agents})
    assert env.agents == [] and engine.num_steps[0] == 3  # ended, not reset by the engine


# --- roster: fixed (every possible robot an agent) against variable ---------------------------
@pytest.mark.parametrize("seed", [0, 1])
def test_fixed_roster_matches_variable_roster_for_present_robots(seed):
    """Present robots see, earn and report exactly what the variable roster gives them; absent
    robots read zeros with presence 0, earn 0 and have their actions ignored."""
    fixed = parallel_env(scenario="paper1", roster="fixed", max_cycles=4)
    variable = parallel_env(scenario="paper1", roster="variable", max_cycles=4)
    obs_f, info_f = fixed.reset(seed=seed)
    obs_v, info_v = variable.reset(seed=seed)
    assert fixed.agents == fixed.possible_agents
    present = variable.agents
    absent = fixed.agents[len(present) :]
    assert absent, "paper1 seeds 0 and 1 draw fewer than 15 robots"
    lay = fixed.observation_layout
    assert lay.size == variable.observation_layout.size + 1 and lay.presence_index == lay.size - 1
    rng = np.random.default_rng(seed)
    for _ in range(4):
        for a in present:
            assert np.array_equal(obs_f[a][:-1], obs_v[a]) and obs_f[a][-1] == 1.0
            assert info_f[a] == {**info_v[a], "present": True}
        for a in absent:
            assert not np.any(obs_f[a]) and lay.unpack(obs_f[a])["present"] == 0.0
            assert info_f[a] == {"present": False, "cost": 0.0, "team_cost": info_v[present[0]]["team_cost"]}
        actions = {a: rng.uniform(-1.0, 1.0, size=2) for a in present}
        # absent robots' actions are accepted and ignored, whatever they are
        obs_f, rew_f, term_f, trunc_f, info_f = fixed.step({**actions, **dict.fromkeys(absent, np.full(2, 9.0))})
        obs_v, rew_v, term_v, trunc_v, info_v = variable.step(actions)
        assert all(rew_f[a] == rew_v[a] for a in present) and all(rew_f[a] == 0.0 for a in absent)
        assert set(trunc_f) == set(fixed.possible_agents) and len(set(trunc_f.values())) == 1
        assert np.array_equal(fixed.positions, variable.positions)
    assert fixed.agents == [] and variable.agents == [] and all(trunc_f.values())


def test_fixed_roster_requires_every_present_robot_to_act():
    env = parallel_env(scenario="paper1", roster="fixed")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="every present robot must act"):
        env.step({env.agents[-1]: np.zeros(2)})  # only an absent robot acts
