"""The vector env is the engine: its copies are independent, and the ParallelEnv is a view of one.

A ParallelEnv reset with ``seed + e`` runs the episodes of copy e of a vector env reset with
``seed`` (bit for bit, through autoresets), and copy e does not depend on E or on the other
copies' actions."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import supply_env
from supply_env.envs.parallel import SupplyCoverageParallelEnv
from supply_env.envs.vector import SupplyCoverageVectorEnv
from supply_env.problem import scenarios


def _rows(mapping, agents):
    return np.stack([mapping[a] for a in agents])


def _assert_same_as_parallel_envs(scenario, num_envs, steps, seed, **kwargs):
    venv = supply_env.vector_env(scenario=scenario, num_envs=num_envs, **kwargs)
    envs = [SupplyCoverageParallelEnv(scenario=scenario, roster="fixed", **kwargs) for _ in range(num_envs)]
    agents = envs[0].possible_agents
    obs, info = venv.reset(seed=seed)
    for e, env in enumerate(envs):
        o, inf = env.reset(seed=seed + e)
        assert np.array_equal(obs[e], _rows(o, agents))
        assert np.array_equal(info["present"][e], [inf[a]["present"] for a in agents])
    rng = np.random.default_rng(seed)
    team_sizes, episodes = set(), 0
    for t in range(steps):
        actions = rng.uniform(-1.5, 1.5, size=(num_envs, len(agents), 2))  # some off the unit disk
        actions[~venv.present] = np.nan  # absent slots: accepted and ignored
        obs, rewards, terms, truncs, info = venv.step(actions)
        states = venv.state()
        for e, env in enumerate(envs):
            live = env.positions.shape[0]
            o, r, te, tr, inf = env.step({a: actions[e, i] for i, a in enumerate(agents[:live])})
            ended = bool(te[agents[0]] or tr[agents[0]])
            assert bool(info.get("_final_obs", np.zeros(num_envs, bool))[e]) == ended
            last_obs = info["final_obs"][e] if ended else obs[e]
            last_info = info["final_info"] if ended else info
            assert np.array_equal(last_obs, _rows(o, agents)), (t, e)
            assert np.array_equal(rewards[e], [r[a] for a in agents]), (t, e)
            assert np.array_equal(last_info["cost"][e], [inf[a]["cost"] for a in agents])
            assert np.array_equal(last_info["present"][e], [inf[a]["present"] for a in agents])
            assert last_info["team_cost"][e] == inf[agents[0]]["team_cost"]
            assert np.all(terms[e] == te[agents[0]]) and np.all(truncs[e] == tr[agents[0]])
            if ended:  # the vector env reset this copy in the same step; so does the loop
                episodes += 1
                o, inf = env.reset()
                assert np.array_equal(obs[e], _rows(o, agents)), (t, e)
                assert np.array_equal(info["present"][e], [inf[a]["present"] for a in agents])
            else:
                assert np.array_equal(states[e], env.state())
            n = env.scenario.num_robots
            team_sizes.add(n)
            assert np.array_equal(venv.positions[e, :n], env.positions)
            assert np.all(venv.positions[e, n:] == 0.0)
    return team_sizes, episodes


def test_paper1_copies_equal_parallel_envs_over_autoresets():
    # paper 1 draws N in 5..15 at every reset: variable teams in the fixed roster
    team_sizes, episodes = _assert_same_as_parallel_envs("paper1", 5, 24, seed=40, max_cycles=6, reward=0.3)
    assert episodes == 20  # 4 episodes per copy, each reset drawn from the copy's generator
    assert len(team_sizes) >= 5


def test_paper2_copies_equal_parallel_envs_with_termination_and_log1p():
    # termination on cost: copies end at different steps
    _, episodes = _assert_same_as_parallel_envs(
        "paper2", 3, 12, seed=7, max_cycles=9, reward="team", reward_transform="log1p", terminate_below_cost=5.0
    )
    assert episodes > 3  # truncations alone would end 3 (one per copy at step 9)


def test_spaces_attributes_and_autoreset_mode():
    venv = supply_env.vector_env(scenario="paper1", num_envs=3)
    assert venv.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    assert venv.num_envs == 3 and venv.num_agents == venv.n_agents == 15
    assert venv.possible_agents == [f"robot_{i}" for i in range(15)]
    lay = venv.observation_layout
    assert lay.presence and venv.single_observation_space.shape == (lay.size,)
    assert venv.single_action_space.shape == (2,)
    obs, info = venv.reset(seed=0)
    assert obs.shape == (3, 15, lay.size) and obs.dtype == np.float32
    assert obs in venv.observation_space
    present = info["present"]
    assert np.array_equal(obs[..., lay.presence_index], present.astype(np.float32))
    assert np.all(obs[~present] == 0.0)
    assert venv.state().shape == (3, venv.state_layout.size)
    _, rewards, terms, truncs, info = venv.step(np.zeros((3, 15, 2)))
    assert rewards.shape == terms.shape == truncs.shape == (3, 15) and rewards.dtype == np.float64
    assert np.all(rewards[~present] == 0.0) and np.all(rewards[present] < 0.0)
    np.testing.assert_allclose(info["cost"].sum(axis=1), info["team_cost"], rtol=1e-12)


def test_seed_sequence_and_reproducibility():
    a = supply_env.vector_env(scenario="paper1", num_envs=3)
    b = supply_env.vector_env(scenario="paper1", num_envs=3)
    obs_a, _ = a.reset(seed=5)
    obs_b, _ = b.reset(seed=[5, 6, 7])
    assert np.array_equal(obs_a, obs_b)
    obs_c, _ = b.reset(seed=[7, 6, 5])
    assert np.array_equal(obs_c[0], obs_a[2])


def test_factory_is_the_same_from_the_package_and_its_module():
    from supply_env.envs.vector import vector_env

    assert supply_env.vector_env is vector_env
    assert isinstance(vector_env(scenario="paper2", num_envs=2), SupplyCoverageVectorEnv)


@pytest.mark.parametrize(
    "make, error, match",
    [
        (lambda: supply_env.vector_env(num_envs=0), ValueError, "num_envs must be >= 1"),
        (lambda: supply_env.vector_env(num_envs=2.0), TypeError, "num_envs must be an int"),
        (lambda: supply_env.vector_env(roster="variable"), TypeError, "unexpected keyword argument"),
        (lambda: supply_env.vector_env(render_mode="human"), TypeError, "unexpected keyword argument"),
        (lambda: supply_env.vector_env(scenario="paper9"), ValueError, "scenario must be one of"),
        (lambda: supply_env.vector_env(tau=-1.0), ValueError, "tau must be"),
    ],
)
def test_bad_arguments_are_named(make, error, match):
    with pytest.raises(error, match=match):
        make()


def test_bad_actions_and_calls_are_named():
    venv = supply_env.vector_env(scenario="paper2", num_envs=2)
    with pytest.raises(RuntimeError, match="before reset"):
        venv.step(np.zeros((2, 10, 2)))
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="actions must have shape"):
        venv.step(np.zeros((2, 10)))
    with pytest.raises(TypeError, match="numeric array"):
        venv.step("left")
    bad = np.zeros((2, 10, 2))
    bad[1, 3, 0] = np.inf
    with pytest.raises(ValueError, match="copy 1, robot_3 must be finite"):
        venv.step(bad)
    with pytest.raises(ValueError, match="num_envs = 2 entries"):
        venv.reset(seed=[1, 2, 3])


def test_hardware_arena_copies_equal_parallel_envs():
    # the 9 m x 3 m arena: evaluate_batch hands these copies to coverage.evaluate (pre-split)
    _, episodes = _assert_same_as_parallel_envs("hardware1", 2, 4, seed=3, max_cycles=3)
    assert episodes == 2


def _rollout(venv, seeds, actions):
    """Every array a vector env returns over ``actions`` (T, E, N, 2) from ``reset(seed=seeds)``."""
    obs, info = venv.reset(seed=seeds)
    out = [[obs, info["cost"], info["team_cost"]]]
    for a in actions:
        obs, rewards, terms, truncs, info = venv.step(a)
        final = info.get("final_obs", obs)
        out.append([obs, final, rewards, terms, truncs, info["cost"], info["team_cost"], venv.state()])
    return out


@pytest.mark.parametrize("scenario, kwargs", [("paper1", {"max_cycles": 4}), ("paper2", {"delivery": True})])
def test_copy_does_not_depend_on_the_number_or_the_actions_of_other_copies(scenario, kwargs):
    """Copy e of an E-copy env equals a one-copy env with copy e's seed and actions, while the
    other copies take other actions (through autoresets: paper 1 ends every 4 steps)."""
    rng = np.random.default_rng(1)
    num_envs, steps, seeds = 3, 9, [21, 4, 13]
    wide = supply_env.vector_env(scenario=scenario, num_envs=num_envs, **kwargs)
    n = wide.num_agents
    actions = rng.uniform(-1.5, 1.5, (steps, num_envs, n, 2))
    together = _rollout(wide, seeds, actions)
    for e in range(num_envs):
        other = actions.copy()
        other[:, [c for c in range(num_envs) if c != e]] = rng.uniform(-1, 1, (steps, num_envs - 1, n, 2))
        mixed = _rollout(supply_env.vector_env(scenario=scenario, num_envs=num_envs, **kwargs), seeds, other)
        alone = _rollout(
            supply_env.vector_env(scenario=scenario, num_envs=1, **kwargs), [seeds[e]], actions[:, e : e + 1]
        )
        for t, (row, row_mixed, row_alone) in enumerate(zip(together, mixed, alone)):
            for a, b, c in zip(row, row_mixed, row_alone):
                assert np.array_equal(a[e], b[e]) and np.array_equal(a[e], c[0]), (e, t)


def test_delivery_copies_equal_parallel_envs():
    """With delivery the engine hands over supply per copy: a ParallelEnv with the copy's seed
    gets the same rewards, infos and remaining demands."""
    kwargs = {"delivery": {"radius": 0.5, "rate": 40.0, "reward_weight": 0.1}, "max_cycles": 8}
    venv = supply_env.vector_env(scenario="paper2", num_envs=2, **kwargs)
    envs = [SupplyCoverageParallelEnv(scenario="paper2", **kwargs) for _ in range(2)]
    _, info = venv.reset(seed=3)
    for e, env in enumerate(envs):
        env.reset(seed=3 + e)
    rng = np.random.default_rng(3)
    delivered = 0.0
    for _ in range(6):
        actions = rng.uniform(-1, 1, (2, venv.num_agents, 2))
        _, rewards, _, _, info = venv.step(actions)
        for e, env in enumerate(envs):
            agents = env.possible_agents
            _, r, _, _, inf = env.step({a: actions[e, i] for i, a in enumerate(env.present_agents)})
            assert np.array_equal(rewards[e], [r[a] for a in agents])
            assert np.array_equal(info["delivered"][e], [inf[a]["delivered"] for a in agents])
            assert info["team_delivered"][e] == inf[agents[0]]["team_delivered"]
            assert info["demand_remaining"][e] == inf[agents[0]]["demand_remaining"]
            assert np.array_equal(venv.scenarios[e].demands, env.scenario.demands)
        delivered += float(info["team_delivered"].sum())
    assert delivered > 0.0  # the test drives some handover


def test_reset_at_resets_one_copy_and_leaves_the_others():
    venv = supply_env.vector_env(scenario="paper1", num_envs=3, max_cycles=50)
    with pytest.raises(RuntimeError, match="before reset"):
        venv.reset_at(1, seed=0)
    venv.reset(seed=[10, 11, 12])
    venv.step(np.full((3, venv.num_agents, 2), 0.5))
    before_obs = venv.step(np.full((3, venv.num_agents, 2), 0.5))[0]
    before_positions = np.array(venv.positions)
    obs, info = venv.reset_at(1, seed=99)
    fresh, fresh_info = supply_env.vector_env(scenario="paper1", num_envs=1, max_cycles=50).reset(seed=99)
    assert np.array_equal(obs[1], fresh[0]) and np.array_equal(info["cost"][1], fresh_info["cost"][0])
    assert list(venv.num_steps) == [2, 0, 2]
    for e in (0, 2):
        assert np.array_equal(obs[e], before_obs[e]) and np.array_equal(venv.positions[e], before_positions[e])
    for bad, error in ((3, ValueError), (-1, ValueError), (1.0, TypeError), (True, TypeError)):
        with pytest.raises(error, match="index must"):
            venv.reset_at(bad)


def test_without_autoreset_an_ended_copy_waits_for_reset_at():
    venv = supply_env.vector_env(scenario="paper2", num_envs=2, max_cycles=2, autoreset=False)
    venv.reset(seed=0)
    zeros = np.zeros((2, venv.num_agents, 2))
    venv.step(zeros)
    obs, _, _, truncs, info = venv.step(zeros)
    assert np.all(truncs) and "final_obs" not in info and list(venv.num_steps) == [2, 2]
    ended = np.array(obs)
    obs, _ = venv.reset_at(0)
    assert list(venv.num_steps) == [0, 2] and np.array_equal(obs[1], ended[1])
    with pytest.raises(TypeError, match="autoreset must be a bool"):
        supply_env.vector_env(autoreset="no")


def test_reset_option_scenario_starts_every_copy_on_it():
    sc = scenarios.paper(2, seed=8)
    venv = supply_env.vector_env(scenario="paper2", num_envs=2)
    obs, _ = venv.reset(seed=0, options={"scenario": sc})
    assert all(s is sc for s in venv.scenarios) and np.array_equal(obs[0], obs[1])
    with pytest.raises(ValueError, match="did you mean 'scenario'"):
        venv.reset(options={"scenarios": sc})
    with pytest.raises(TypeError, match="must be a Scenario"):
        venv.reset(options={"scenario": "paper2"})


def test_a_reset_scenario_with_more_region_vertices_widens_the_padding():
    """The engine pads regions to the first reset's vertex count (at least 8); a later
    scenario with a 12-gon region (it contains the paper's square) still runs, and equals a
    ParallelEnv started on it directly."""
    sc = scenarios.paper(2, seed=0)
    angles = 2 * np.pi * np.arange(12) / 12
    wide = sc.replace(region=1.6 * np.stack([np.cos(angles), np.sin(angles)], axis=1))
    env = SupplyCoverageParallelEnv(scenario="paper2")
    env.reset(seed=0)
    obs, _ = env.reset(options={"scenario": wide})
    padding = {"max_robots": env.engine.settings.max_robots, "max_demands": env.engine.settings.max_demands}
    fresh = SupplyCoverageParallelEnv(scenario=wide, **padding)
    obs_fresh, _ = fresh.reset(seed=0)
    assert env.engine.scenario_batch.max_vertices == 12
    actions = {a: np.array([0.3, -0.2]) for a in env.present_agents}
    for a in obs:
        assert np.array_equal(obs[a], obs_fresh[a])
    step, step_fresh = env.step(actions), fresh.step(actions)
    for got, want in zip(step, step_fresh):
        assert got.keys() == want.keys()
        for a in got:
            assert np.array_equal(got[a], want[a]) if isinstance(got[a], np.ndarray) else got[a] == want[a]
