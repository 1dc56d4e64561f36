"""The vector env is E fixed-roster ParallelEnvs, bit for bit, through autoresets."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import supply_env
from supply_env.env import SupplyCoverageParallelEnv
from supply_env.vector import SupplyCoverageVectorEnv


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
    from supply_env.vector import vector_env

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
