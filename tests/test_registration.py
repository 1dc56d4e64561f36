"""gymnasium.make / pettingzoo.make ids, and Gymnasium's env checker on every id."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pettingzoo
import pytest
from gymnasium.utils.env_checker import check_env

import supply_env
from supply_env.envs.gym import SupplyCoverageEnv
from supply_env.envs.parallel import SupplyCoverageParallelEnv
from supply_env.registration import ENV_IDS, ID_KWARGS, register_all

IDS = list(ENV_IDS)


def test_every_id_is_registered_with_string_entry_points():
    assert "supply_env/SupplyCoverage-v0" in IDS
    for env_id, (scenario, steps) in ENV_IDS.items():
        spec = gymnasium.spec(env_id)
        assert spec.entry_point == "supply_env.envs.gym:gym_env"
        extra = ID_KWARGS.get(env_id, {})
        assert spec.max_episode_steps == steps
        assert spec.kwargs == {"scenario": scenario, "max_cycles": steps, **extra}
        assert pettingzoo.spec("parallel", env_id).kwargs == {"scenario": scenario, **extra}
        assert pettingzoo.spec("parallel", env_id).entry_point == "supply_env.envs.parallel:parallel_env"
        assert pettingzoo.spec("aec", env_id).entry_point == "supply_env.envs.parallel:aec_env"
        assert pettingzoo.spec("parallel", env_id).max_cycles == steps


@pytest.mark.parametrize("env_id", IDS)
def test_every_id_rewards_within_float32(env_id):
    """RL libraries store rewards as float32: the hardware arena's raw cost (~1e52) is not,
    hence its ids' log1p reward; the raw cost stays in info."""
    env = pettingzoo.make("parallel", env_id, max_cycles=2)
    _, infos = env.reset(seed=0)
    _, rewards, _, _, infos = env.step({a: np.zeros(2) for a in env.agents})
    assert all(np.isfinite(np.float32(r)) for r in rewards.values())
    team = next(iter(infos.values()))["team_cost"]
    if "Hardware" in env_id:
        assert team > 1e39  # the regime: the raw reward would overflow float32
        present = [a for a in env.agents if infos[a]["present"]]
        assert [rewards[a] for a in present] == [-np.log1p(infos[a]["cost"]) for a in present]


def test_registering_again_is_silent():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        register_all()
        import importlib

        importlib.reload(supply_env)


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_env_checker(env_id):
    env = gymnasium.make(env_id)
    assert isinstance(env.unwrapped, SupplyCoverageEnv)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # the checker wants the unwrapped env (with its spec). Its render check would build the
        # env in every listed mode, and "human" is refused without a display (tests/test_render.py
        # checks that, and the rgb_array frames)
        check_env(env.unwrapped, skip_render_check=True)
    # bounded spaces, float32 observations, no reused buffers: the checker has nothing to say
    assert not [str(w.message) for w in caught], [str(w.message) for w in caught]


def test_gymnasium_env_checker_on_the_state_observation():
    check_env(
        gymnasium.make("supply_env/SupplyCoveragePaper2-v0", observation="state").unwrapped, skip_render_check=True
    )


@pytest.mark.parametrize("env_id", IDS)
def test_pettingzoo_make(env_id):
    par = pettingzoo.make("parallel", env_id, max_cycles=2)
    assert isinstance(par, SupplyCoverageParallelEnv) and par.max_cycles == 2
    aec = pettingzoo.make("aec", env_id)
    assert isinstance(aec, pettingzoo.AECEnv) and aec.unwrapped.max_cycles == ENV_IDS[env_id][1]


def test_time_limit_and_episode_statistics():
    env = gymnasium.make("supply_env/SupplyCoveragePaper2-v0", max_episode_steps=3)
    env.reset(seed=0)
    ends = [env.step(env.action_space.sample())[3] for _ in range(3)]
    assert ends == [False, False, True]


def test_gym_view_reward_is_minus_the_team_cost_and_info_is_raw():
    env = gymnasium.make("supply_env/SupplyCoverage-v0", reward_transform="log1p")
    _, info = env.reset(seed=3)
    n = info["num_robots"]
    _, reward, terminated, truncated, info = env.step(np.full(env.action_space.shape, 0.3))
    assert reward == pytest.approx(-np.log1p(info["team_cost"]), rel=1e-13)
    assert info["costs"][:n].sum() == pytest.approx(info["team_cost"], rel=1e-12)
    np.testing.assert_array_equal(info["costs"][n:], 0.0)
    assert not terminated and not truncated


@pytest.mark.parametrize("roster", ["fixed", "variable"])
def test_gym_view_joint_observation_stacks_the_robots(roster):
    env = gymnasium.make("supply_env/SupplyCoverage-v0", roster=roster).unwrapped
    obs, info = env.reset(seed=8)
    assert env.observation_space.contains(obs)
    present, per_robot = env.unpack_observation(obs)
    n = info["num_robots"]
    assert n < 15  # seed 8 leaves empty slots
    np.testing.assert_array_equal(present, np.r_[np.ones(n), np.zeros(15 - n)])
    np.testing.assert_array_equal(per_robot[n:], 0.0)
    # slot i is robot i's observation in the parallel env (fixed: with its presence flag)
    par = env.parallel_env
    assert per_robot.shape == (15, par.observation_layout.size)
    assert obs.size == 15 * (par.observation_layout.size + (roster == "variable"))
    obs_par, _ = SupplyCoverageParallelEnv(roster=roster).reset(seed=8)  # the same draw
    for i, agent in enumerate(par.present_agents):
        np.testing.assert_array_equal(per_robot[i], obs_par[agent])


def test_gym_view_raises_after_the_episode_ended():
    env = gymnasium.make("supply_env/SupplyCoveragePaper2-v0", max_cycles=2)
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(env.action_space.sample())  # before the first reset
    env.reset(seed=0)
    ends = [env.step(env.action_space.sample())[3] for _ in range(2)]
    assert ends == [False, True]
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step(env.action_space.sample())
    env.reset(seed=1)
    env.step(env.action_space.sample())  # a reset starts over
    term = gymnasium.make("supply_env/SupplyCoveragePaper2-v0", terminate_below_cost=1e100)
    term.reset(seed=0)
    assert term.step(term.action_space.sample())[2]
    with pytest.raises(RuntimeError, match="after the episode ended"):
        term.step(term.action_space.sample())


def test_gymnasium_make_names_the_accepted_keywords():
    with pytest.raises(TypeError, match=r"unexpected keyword argument 'unknown'; accepted: \['scenario', 'max_cycles'"):
        gymnasium.make("supply_env/SupplyCoverage-v0", unknown=1)


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_gym_view_copies_mid_episode_continue_identically(how):
    import copy
    import pickle

    env = gymnasium.make("supply_env/SupplyCoveragePaper1-v0", max_cycles=5)
    env.reset(seed=4)
    env.step(np.full(env.action_space.shape, 0.4, dtype=np.float32))
    twin = copy.deepcopy(env) if how == "deepcopy" else pickle.loads(pickle.dumps(env))
    for _ in range(4):
        action = np.full(env.action_space.shape, -0.2, dtype=np.float32)
        a, b = env.step(action), twin.step(action)
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1:4] == b[1:4]
    np.testing.assert_array_equal(env.reset()[0], twin.reset()[0])  # the generator was copied too


def test_gym_view_seeding_matches_the_parallel_env():
    gym_env = gymnasium.make("supply_env/SupplyCoverage-v0").unwrapped
    par = supply_env.parallel_env(scenario="paper1")
    gym_env.reset(seed=21)
    par.reset(seed=21)
    np.testing.assert_array_equal(gym_env.positions, par.positions)


def test_gym_view_rejects_bad_arguments_and_actions():
    with pytest.raises(TypeError, match="local_ratio"):
        gymnasium.make("supply_env/SupplyCoverage-v0", local_ratio=0.5)
    with pytest.raises(ValueError, match="observation"):
        gymnasium.make("supply_env/SupplyCoverage-v0", observation="pixels")
    env = gymnasium.make("supply_env/SupplyCoverageHardware1-v0").unwrapped
    env.reset()
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(9))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full(10, np.nan))
