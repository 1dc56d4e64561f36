"""The SB3 adapter of supply_env: slots, masks, bootstrapping information, copy independence,
the variable roster, and which adapter `supply-env train` picks."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("torch")

from supply_env.training.vec_env import (  # noqa: E402
    MaskedRolloutBuffer,
    MaskedVecNormalize,
    SupplyVecEnv,
    attach_active_mask,
    make_supply_vec_env,
)

import supply_env  # noqa: E402


def test_slots_mirror_the_vector_env_and_mask_absent_robots():
    kwargs = dict(scenario="paper1", max_cycles=4)
    adapter = SupplyVecEnv(supply_env.vector_env(num_envs=3, **kwargs))
    twin = supply_env.vector_env(num_envs=3, **kwargs)
    n = twin.num_agents
    adapter.seed(11)
    obs = adapter.reset()
    twin_obs, info = twin.reset(seed=11)
    assert adapter.num_envs == 3 * n
    assert np.array_equal(obs, twin_obs.reshape(3 * n, -1))
    assert np.array_equal(adapter.active, info["present"].reshape(-1))
    rng = np.random.default_rng(0)
    for t in range(9):
        actions = rng.uniform(-1, 1, size=(3 * n, 2))
        adapter.step_async(actions)
        obs, rewards, dones, infos = adapter.step_wait()
        acted = info["present"].reshape(-1)
        twin_obs, twin_rewards, _, truncs, info = twin.step(actions.reshape(3, n, 2))
        assert np.array_equal(obs, twin_obs.reshape(3 * n, -1))
        assert np.array_equal(rewards, twin_rewards.reshape(-1).astype(np.float32))
        assert np.array_equal(adapter.transition_active, acted)
        assert np.array_equal(adapter.active, info["present"].reshape(-1))
        assert np.all(rewards[~acted] == 0.0)
        ended = (t + 1) % 4 == 0
        assert np.all(dones == ended)
        for slot, slot_info in enumerate(infos):
            assert slot_info["active"] == acted[slot]
            if ended and acted[slot]:  # present robots bootstrap from the final observation
                assert slot_info["TimeLimit.truncated"] is True
                assert np.array_equal(slot_info["terminal_observation"], info["final_obs"].reshape(3 * n, -1)[slot])
                assert slot_info["episode"]["l"] == 4
            else:
                assert "terminal_observation" not in slot_info and "episode" not in slot_info


def test_ppo_learns_on_present_slots_only():
    from stable_baselines3 import PPO

    venv = MaskedVecNormalize(SupplyVecEnv(supply_env.vector_env(scenario="paper1", num_envs=2, tau=32.0)))
    venv.seed(3)
    model = PPO(
        "MlpPolicy", venv, n_steps=16, batch_size=96, n_epochs=1, rollout_buffer_class=MaskedRolloutBuffer, seed=0
    )
    attach_active_mask(model)
    model.learn(total_timesteps=2 * 15 * 16)
    buffer = model.rollout_buffer
    present = buffer.active.sum(axis=1)  # per step, the present slots of both copies
    assert np.all(present == present[0]) and 10 <= present[0] < 30  # N in 5..15 per copy, not 30
    assert buffer.num_active == int(present.sum())


INFO_KEYS = ("active", "present", "cost", "team_cost", "TimeLimit.truncated")


def _assert_same_infos(infos, twin_infos) -> None:
    """The infos SB3 and the training callbacks read, and SB3's bootstrapping entries, equal."""
    for b, lp in zip(infos, twin_infos, strict=True):
        assert {k: b.get(k) for k in INFO_KEYS} == {k: lp.get(k) for k in INFO_KEYS}
        assert ("episode" in b) == ("episode" in lp)
        if "episode" in b:
            assert (b["episode"]["r"], b["episode"]["l"]) == (lp["episode"]["r"], lp["episode"]["l"])
            assert np.array_equal(b["terminal_observation"], lp["terminal_observation"])


def _assert_same_transitions(adapter, loop, steps, seed=4) -> None:
    """Step both VecEnvs with the same random actions and assert equal observations, rewards,
    dones, masks and infos, bit for bit."""
    assert adapter.num_envs == loop.num_envs
    assert adapter.observation_space == loop.observation_space
    adapter.seed(seed)
    loop.seed(seed)
    assert np.array_equal(adapter.reset(), loop.reset())
    assert np.array_equal(adapter.active, loop.active)
    rng = np.random.default_rng(1)
    for _ in range(steps):
        actions = rng.uniform(-1, 1, size=(adapter.num_envs, 2)).astype(np.float32)
        adapter.step_async(actions)
        loop.step_async(actions)
        a_obs, a_rew, a_done, a_info = adapter.step_wait()
        l_obs, l_rew, l_done, l_info = loop.step_wait()
        assert np.array_equal(a_obs, l_obs) and np.array_equal(a_rew, l_rew) and np.array_equal(a_done, l_done)
        assert np.array_equal(adapter.active, loop.active)
        assert np.array_equal(adapter.transition_active, loop.transition_active)
        _assert_same_infos(a_info, l_info)


def _assert_copies_independent(make, copies, steps, seed=4) -> dict[str, list]:
    """Copy independence: ``make(copies)`` seeded ``seed`` and ``copies`` adapters ``make(1)``
    seeded ``seed + c``, stepped with the same random actions, give copy c the same
    observations, rewards, dones, masks and infos, bit for bit: a copy's results depend
    neither on the number of copies nor on the others. Returns what the many-copy adapter
    showed: ``team_sizes`` (present robots of every episode start, per copy), ``rewards``,
    ``observations`` and ``active`` of every step, ``episodes`` (count of ended episodes)."""
    many, ones = make(copies), [make(1) for _ in range(copies)]
    n = many.agents_per_env
    assert many.num_envs == copies * n and all(one.num_envs == n for one in ones)
    assert all(one.observation_space == many.observation_space for one in ones)
    many.seed(seed)
    for c, one in enumerate(ones):
        one.seed(seed + c)
    obs = many.reset()
    assert np.array_equal(obs, np.concatenate([one.reset() for one in ones]))
    seen: dict[str, list] = {
        "team_sizes": list(many.active.reshape(-1, n).sum(axis=1)),
        "rewards": [],
        "observations": [obs],
        "active": [many.active.copy()],
        "episodes": [0],
    }
    rng = np.random.default_rng(1)
    for _ in range(steps):
        actions = rng.uniform(-1, 1, size=(many.num_envs, 2)).astype(np.float32)
        many.step_async(actions)
        obs, rew, done, info = many.step_wait()
        for c, one in enumerate(ones):
            part = slice(c * n, (c + 1) * n)
            one.step_async(actions[part])
            o_obs, o_rew, o_done, o_info = one.step_wait()
            assert np.array_equal(obs[part], o_obs) and np.array_equal(rew[part], o_rew)
            assert np.array_equal(done[part], o_done)
            assert np.array_equal(many.active[part], one.active)
            assert np.array_equal(many.transition_active[part], one.transition_active)
            _assert_same_infos(info[part], o_info)
        if np.any(done):
            ended = done.reshape(-1, n).all(axis=1)
            seen["team_sizes"].extend(many.active.reshape(-1, n).sum(axis=1)[ended])
            seen["episodes"][0] += int(ended.sum())
        seen["rewards"].append(rew)
        seen["observations"].append(obs)
        seen["active"].append(many.active.copy())
    return seen


@pytest.mark.parametrize("cost_transform", ["log", "none"])
def test_copies_are_independent(cost_transform):
    """The env's own reward, raw or `LogCostReward`'s log, through autoresets of variable teams."""
    args = ("paper1", 3, "individual", {"tau": 32.0}, cost_transform, 1e-5)
    seen = _assert_copies_independent(lambda e: make_supply_vec_env(e, *args), copies=3, steps=8)
    assert seen["episodes"][0] == 6 and np.any(seen["rewards"][-1] != 0.0)


def test_scratch_recipe_shaping_keeps_copies_independent():
    """ppo_scratch.yml's shaping (difference reward on log J, centroid feature) through
    `supply-env train`'s own `make_vec_env`: copy independence over three episodes with
    autoreset of three copies whose team sizes differ (paper 1 draws N in 5..15), and the
    shaping is there."""
    import dataclasses
    from pathlib import Path

    from supply_env.training.config import TrainConfig, load_hyperparams
    from supply_env.training.sb3_backend import make_vec_env

    recipe = Path(__file__).parents[1] / "training" / "hyperparams" / "ppo_scratch.yml"
    cfg = TrainConfig(scenario="paper1", **load_hyperparams("paper1", str(recipe)))
    assert (cfg.reward, cfg.cost_transform, cfg.obs_features) == ("difference", "log_delta", "centroid")
    small = dataclasses.replace(cfg, max_cycles=4)
    seen = _assert_copies_independent(lambda e: make_vec_env(dataclasses.replace(small, n_envs=e)), 3, steps=13)
    assert seen["episodes"][0] == 9 and len(set(seen["team_sizes"])) > 1
    rewards, observations = np.array(seen["rewards"]), np.array(seen["observations"])
    # the shaping is there: difference rewards of both signs, a centroid feature that moves
    assert np.any(rewards > 0) and np.any(rewards < 0)
    feature, active = observations[..., -2:], np.array(seen["active"])
    assert np.all(feature[~active] == 0.0) and np.std(feature[active]) > 0.1


@pytest.mark.parametrize(
    ("reward", "cost_transform", "obs_features"),
    [("team", "log_delta", "none"), ("neighbourhood", "log_delta", "centroid"), ("neighbourhood", "log", "none")],
)
def test_other_shapings_keep_copies_independent(reward, cost_transform, obs_features):
    """The other rewards of `training.shaping.ShapedCostReward`, team and neighbourhood cost,
    level and one-step improvement."""
    args = ("paper1", 3, reward, {"tau": 32.0}, cost_transform, 1e-5, obs_features)
    seen = _assert_copies_independent(lambda e: make_supply_vec_env(e, *args), copies=2, steps=7)
    assert np.any(np.array(seen["rewards"]) != 0.0)


@pytest.mark.parametrize(
    ("reward", "cost_transform", "obs_features"),
    [("team", "log", "none"), ("difference", "log_delta", "centroid")],
)
def test_variable_roster_gives_the_parallel_envs_transitions(reward, cost_transform, obs_features):
    """``roster="variable"`` (the committed imitation model's layout) on the adapter gives what
    a loop over its ParallelEnvs (`training.envs.env_factories`, agents = the episode's robots)
    gives: the presence flag dropped, the same robots and padding, bit for bit, through
    autoresets of variable teams."""
    from supply_env.training.envs import env_factories
    from supply_env.training.pettingzoo_vec_env import ParallelEnvVecEnv

    args = (2, "paper1", 3, reward, {"tau": 32.0, "roster": "variable"}, cost_transform, 1e-5, obs_features)
    adapter = make_supply_vec_env(*args)
    fixed = make_supply_vec_env(*args[:4], {"tau": 32.0}, *args[5:])
    assert adapter.observation_space.shape[0] == fixed.observation_space.shape[0] - 1
    _assert_same_transitions(adapter, ParallelEnvVecEnv(env_factories(*args)), steps=8)


def test_difference_reward_with_delivery_gives_the_parallel_envs_transitions():
    """With delivery the supplies change every step; the difference reward's counterfactual
    teams are evaluated on the step's remaining supplies on both sides (the adapter takes them
    from each step's `ShapingFields` ``"scenarios"``), bit for bit, through autoresets."""
    from supply_env.training.envs import env_factories
    from supply_env.training.pettingzoo_vec_env import ParallelEnvVecEnv

    kwargs = {"tau": 32.0, "roster": "variable", "delivery": {"radius": 0.6}}
    args = (2, "paper1", 6, "difference", kwargs, "log_delta", 1e-5, "none")
    adapter = make_supply_vec_env(*args)
    _assert_same_transitions(adapter, ParallelEnvVecEnv(env_factories(*args)), steps=14)


def test_batch_shaping_functions_equal_the_per_copy_ones():
    """`neighbourhood_cost_batch` and `centroid_offset_batch` on a vector env's padded coverage
    equal the same functions on each copy's unpadded arrays alone, bit for bit (float64)."""
    from supply_env.training.shaping import centroid_offset_batch, neighbourhood_cost_batch

    venv = supply_env.vector_env(scenario="paper1", num_envs=8, max_cycles=4, tau=32.0)
    venv.reset(seed=2)
    rng = np.random.default_rng(3)
    sizes = set()
    for _ in range(10):
        cov, positions, team = venv.coverage, np.asarray(venv.positions), venv.present.sum(axis=1)
        around = neighbourhood_cost_batch(cov.cost, cov.member, cov.neighbours, team)
        offsets = centroid_offset_batch(cov.mass, cov.centroid, cov.member, positions)
        for e, (n, m) in enumerate(zip(team, venv.scenario_batch.num_demands)):
            cut = (e, slice(0, m), slice(0, n))
            cost, member, neighbours = (
                cov.cost[cut][None],
                cov.member[cut][None],
                cov.neighbours[cut + (slice(0, n),)][None],
            )
            alone = neighbourhood_cost_batch(cost, member, neighbours, np.array([n]))[0]
            assert np.array_equal(around[e, :n], alone) and np.all(around[e, n:] == 0.0)
            assert np.array_equal(
                offsets[e, :n],
                centroid_offset_batch(cov.mass[cut][None], cov.centroid[cut][None], member, positions[e, :n][None])[0],
            )
            sizes.add(int(n))
        venv.step(rng.uniform(-1, 1, (8, venv.num_agents, 2)))
    assert len(sizes) > 3


def test_shaped_adapter_pickles_mid_episode():
    """Checkpoints pickle the adapter (`training.checkpoints`): a copy taken mid-episode
    continues with the same transitions, the shaping's state included."""
    import pickle

    adapter = make_supply_vec_env(2, "paper1", 5, "difference", {"tau": 32.0}, "log_delta", 1e-5, "centroid")
    adapter.seed(7)
    adapter.reset()
    rng = np.random.default_rng(0)
    for _ in range(3):
        adapter.step(rng.uniform(-1, 1, (adapter.num_envs, 2)))
    twin = pickle.loads(pickle.dumps(adapter))
    for _ in range(4):  # through the episode end at step 5
        actions = rng.uniform(-1, 1, (adapter.num_envs, 2))
        a, b = adapter.step(actions), twin.step(actions)
        assert all(np.array_equal(x, y) for x, y in zip(a[:3], b[:3]))


def test_adapter_refuses_what_it_cannot_run():
    from supply_env.training.config import ConfigError

    with pytest.raises(ConfigError, match="render_mode"):
        make_supply_vec_env(1, "paper1", 3, "team", {"render_mode": "rgb_array"})
    with pytest.raises(ConfigError, match="roster must be one of .* got 'open'"):
        make_supply_vec_env(1, "paper1", 3, "team", {"roster": "open"})
    with pytest.raises(ConfigError, match="needs a supply_env scenario, got 'mpe2_simple_spread'"):
        make_supply_vec_env(1, "mpe2_simple_spread", 3)


def test_train_picks_the_adapter_by_the_env_kind(capsys):
    from supply_env.training.config import ConfigError, TrainConfig
    from supply_env.training.pettingzoo_vec_env import ParallelEnvVecEnv
    from supply_env.training.sb3_backend import make_vec_env, vec_env_kind

    shaped = dict(reward="difference", cost_transform="log_delta", obs_features="centroid")
    for cfg in (
        TrainConfig(scenario="paper1"),  # the default, "auto"
        TrainConfig(scenario="paper1", env_kwargs={"roster": "variable"}),
        TrainConfig(scenario="paper1", **shaped),
        TrainConfig(scenario="paper1", vec_env="batched", reward="neighbourhood", cost_transform="log"),
    ):
        assert vec_env_kind(cfg) == "batched"
    assert vec_env_kind(TrainConfig(scenario="mpe2_simple_spread")) == "loop"
    with pytest.raises(ConfigError, match="vec_env='loop': scenario 'paper1' trains on the 'batched' adapter"):
        vec_env_kind(TrainConfig(scenario="paper1", vec_env="loop"))
    with pytest.raises(ConfigError, match="vec_env='batched': scenario 'mpe2_simple_spread' trains on the 'loop'"):
        vec_env_kind(TrainConfig(scenario="mpe2_simple_spread", vec_env="batched"))
    small = dict(n_envs=2, max_cycles=3)
    assert type(make_vec_env(TrainConfig(scenario="paper2", **small))) is SupplyVecEnv
    variable = make_vec_env(TrainConfig(scenario="paper1", env_kwargs={"roster": "variable"}, **small))
    assert type(variable) is SupplyVecEnv and variable.roster == "variable"
    pytest.importorskip("mpe2")
    assert type(make_vec_env(TrainConfig(scenario="mpe2_simple_spread", **small))) is ParallelEnvVecEnv
    assert capsys.readouterr().err == ""  # no note: nothing falls back
