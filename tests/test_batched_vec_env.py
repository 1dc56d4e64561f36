"""The SB3 adapter over the batched env: slots, masks, bootstrapping information, PPO runs."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("torch")

from supply_env.training.batched_vec_env import BatchedVecEnv  # noqa: E402
from supply_env.training.vec_env import MaskedRolloutBuffer, MaskedVecNormalize, attach_active_mask  # noqa: E402

import supply_env  # noqa: E402


def test_slots_mirror_the_vector_env_and_mask_absent_robots():
    kwargs = dict(scenario="paper1", max_cycles=4)
    adapter = BatchedVecEnv(supply_env.vector_env(num_envs=3, **kwargs))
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

    venv = MaskedVecNormalize(BatchedVecEnv(supply_env.vector_env(scenario="paper1", num_envs=2, tau=32.0)))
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


def _assert_same_transitions(batched, loop, steps, seed=4) -> dict[str, list]:
    """Step both adapters with the same random actions and assert equal observations,
    rewards, dones, masks and the infos SB3 and the training callbacks read, bit for bit.
    Returns what was seen: ``team_sizes`` (present robots of every episode start, per copy),
    ``rewards``, ``observations`` and ``active`` of every step, ``episodes`` (count of ended
    episodes)."""
    assert batched.num_envs == loop.num_envs
    assert batched.observation_space == loop.observation_space
    batched.seed(seed)
    loop.seed(seed)
    obs = batched.reset()
    assert np.array_equal(obs, loop.reset())
    n = loop.agents_per_env
    seen: dict[str, list] = {
        "team_sizes": list(loop.active.reshape(-1, n).sum(axis=1)),
        "rewards": [],
        "observations": [obs],
    }
    seen["episodes"], seen["active"] = [0], [loop.active.copy()]
    rng = np.random.default_rng(1)
    keys = ("active", "present", "cost", "team_cost", "TimeLimit.truncated")
    for _ in range(steps):
        actions = rng.uniform(-1, 1, size=(batched.num_envs, 2)).astype(np.float32)
        batched.step_async(actions)
        loop.step_async(actions)
        b_obs, b_rew, b_done, b_info = batched.step_wait()
        l_obs, l_rew, l_done, l_info = loop.step_wait()
        assert np.array_equal(b_obs, l_obs) and np.array_equal(b_rew, l_rew) and np.array_equal(b_done, l_done)
        assert np.array_equal(batched.active, loop.active)
        assert np.array_equal(batched.transition_active, loop.transition_active)
        for b, lp in zip(b_info, l_info):
            assert {k: b.get(k) for k in keys} == {k: lp.get(k) for k in keys}
            assert ("episode" in b) == ("episode" in lp)
            if "episode" in b:
                assert (b["episode"]["r"], b["episode"]["l"]) == (lp["episode"]["r"], lp["episode"]["l"])
                assert np.array_equal(b["terminal_observation"], lp["terminal_observation"])
        if np.any(l_done):
            ended = l_done.reshape(-1, n).all(axis=1)
            seen["team_sizes"].extend(loop.active.reshape(-1, n).sum(axis=1)[ended])
            seen["episodes"][0] += int(ended.sum())
        seen["rewards"].append(b_rew)
        seen["observations"].append(b_obs)
        seen["active"].append(loop.active.copy())
    return seen


@pytest.mark.parametrize("cost_transform", ["log", "none"])
def test_batched_adapter_gives_the_loop_adapters_transitions(cost_transform):
    """`make_batched_vec_env` and ParallelEnvVecEnv over `env_factories` (the two adapters of
    `supply-env train`) on the same arguments: equal observations, rewards, dones, masks and
    the infos SB3 and the training callbacks read, through autoresets of variable teams."""
    from supply_env.training.batched_vec_env import make_batched_vec_env
    from supply_env.training.envs import env_factories
    from supply_env.training.vec_env import ParallelEnvVecEnv

    args = (2, "paper1", 3, "individual", {"tau": 32.0})
    batched = make_batched_vec_env(*args, cost_transform, 1e-5)
    loop = ParallelEnvVecEnv(env_factories(*args, cost_transform, 1e-5))
    seen = _assert_same_transitions(batched, loop, steps=8)
    assert np.any(seen["rewards"][-1] != 0.0)


def test_scratch_recipe_shaping_gives_the_same_transitions_on_both_adapters():
    """ppo_scratch.yml's shaping (difference reward on log J, centroid feature) on the batched
    adapter (`training.shaping.BatchedShaping`) and on the loop adapter (`training.shaping`'s
    ParallelEnv wrappers): the same transitions bit for bit, over three episodes with
    autoreset of three copies whose team sizes differ (paper 1 draws N in 5..15, fixed roster)."""
    import dataclasses
    from pathlib import Path

    from supply_env.training.config import TrainConfig, load_hyperparams
    from supply_env.training.sb3_backend import make_vec_env, vec_env_kind

    recipe = Path(__file__).parents[1] / "training" / "hyperparams" / "ppo_scratch.yml"
    cfg = TrainConfig(scenario="paper1", **load_hyperparams("paper1", str(recipe)))
    assert (cfg.reward, cfg.cost_transform, cfg.obs_features) == ("difference", "log_delta", "centroid")
    assert vec_env_kind(cfg) == "batched"
    small = dataclasses.replace(cfg, n_envs=3, max_cycles=4)
    batched = make_vec_env(dataclasses.replace(small, vec_env="batched"))
    loop = make_vec_env(dataclasses.replace(small, vec_env="loop"))
    assert type(batched) is BatchedVecEnv and type(loop) is not BatchedVecEnv
    seen = _assert_same_transitions(batched, loop, steps=13)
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
def test_other_shapings_give_the_same_transitions_on_both_adapters(reward, cost_transform, obs_features):
    """The other rewards of `training.shaping.ShapedCostReward`, team and neighbourhood cost,
    level and one-step improvement: the same transitions on both adapters, bit for bit."""
    from supply_env.training.batched_vec_env import make_batched_vec_env
    from supply_env.training.envs import env_factories
    from supply_env.training.vec_env import ParallelEnvVecEnv

    args = (2, "paper1", 3, reward, {"tau": 32.0}, cost_transform, 1e-5, obs_features)
    seen = _assert_same_transitions(make_batched_vec_env(*args), ParallelEnvVecEnv(env_factories(*args)), steps=7)
    assert np.any(np.array(seen["rewards"]) != 0.0)


def test_batch_shaping_functions_equal_the_per_copy_ones():
    """`neighbourhood_cost_batch` and `centroid_offset_batch` on a vector env's coverage equal
    `training.shaping`'s functions on each copy's unpadded arrays, bit for bit (float64)."""
    from supply_env.training.shaping import (
        centroid_offset,
        centroid_offset_batch,
        neighbourhood_cost,
        neighbourhood_cost_batch,
    )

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
            alone = neighbourhood_cost(cov.cost[cut], cov.member[cut], cov.neighbours[cut + (slice(0, n),)])
            assert np.array_equal(around[e, :n], alone) and np.all(around[e, n:] == 0.0)
            assert np.array_equal(
                offsets[e, :n], centroid_offset(cov.mass[cut], cov.centroid[cut], cov.member[cut], positions[e, :n])
            )
            sizes.add(int(n))
        venv.step(rng.uniform(-1, 1, (8, venv.num_agents, 2)))
    assert len(sizes) > 3


def test_shaped_adapter_pickles_mid_episode():
    """Checkpoints pickle the adapter (`training.checkpoints`): a copy taken mid-episode
    continues with the same transitions, the shaping's state included."""
    import pickle

    from supply_env.training.batched_vec_env import make_batched_vec_env

    adapter = make_batched_vec_env(2, "paper1", 5, "difference", {"tau": 32.0}, "log_delta", 1e-5, "centroid")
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


def test_batched_adapter_refuses_what_it_cannot_run():
    from supply_env.training.batched_vec_env import batched_unsupported, make_batched_vec_env
    from supply_env.training.config import ConfigError

    assert batched_unsupported("paper2", {"roster": "fixed", "tau": 8.0}) is None
    assert "fixed roster" in batched_unsupported("paper1", {"roster": "variable"})
    assert "not a supply_env scenario" in batched_unsupported("mpe2_simple_spread", {})
    with pytest.raises(ConfigError, match="render_mode"):
        make_batched_vec_env(1, "paper1", 3, "team", {"render_mode": "rgb_array"})


def test_train_picks_the_batched_adapter_where_it_applies():
    from supply_env.training.batched_vec_env import BatchedVecEnv
    from supply_env.training.config import ConfigError, TrainConfig
    from supply_env.training.sb3_backend import make_vec_env, vec_env_kind
    from supply_env.training.vec_env import ParallelEnvVecEnv

    assert vec_env_kind(TrainConfig(scenario="paper1")) == "batched"  # the default, "auto"
    assert vec_env_kind(TrainConfig(scenario="paper1", vec_env="loop")) == "loop"
    assert vec_env_kind(TrainConfig(scenario="paper1", env_kwargs={"roster": "variable"})) == "loop"
    assert vec_env_kind(TrainConfig(scenario="mpe2_simple_spread")) == "loop"
    shaped = dict(reward="difference", cost_transform="log_delta", obs_features="centroid")
    assert vec_env_kind(TrainConfig(scenario="paper1", **shaped)) == "batched"
    assert vec_env_kind(TrainConfig(scenario="paper1", reward="neighbourhood", cost_transform="log")) == "batched"
    with pytest.raises(ConfigError, match="vec_env='batched'.*not a supply_env scenario"):
        vec_env_kind(TrainConfig(scenario="mpe2_simple_spread", vec_env="batched"))
    small = dict(scenario="paper2", n_envs=2, max_cycles=3)
    assert type(make_vec_env(TrainConfig(**small))) is BatchedVecEnv
    assert type(make_vec_env(TrainConfig(**small, vec_env="loop"))) is ParallelEnvVecEnv


def test_auto_says_why_it_falls_back_to_the_loop(capsys):
    from supply_env.training.config import TrainConfig
    from supply_env.training.sb3_backend import make_vec_env

    make_vec_env(TrainConfig(scenario="paper1", n_envs=1, max_cycles=3))
    assert capsys.readouterr().err == ""
    make_vec_env(TrainConfig(scenario="paper1", n_envs=1, max_cycles=3, env_kwargs={"roster": "variable"}))
    assert capsys.readouterr().err.strip() == (
        "note: --vec-env auto runs the loop adapter (training/vec_env.py): "
        "the batched env has the fixed roster only (env_kwargs roster)"
    )


def test_scratch_recipe_trains_the_same_model_on_both_adapters(tmp_path):
    """`supply-env train` with ppo_scratch.yml on each adapter (the same seed, two short PPO
    updates): the same transitions make the same model, weights and normalisation statistics
    bit for bit."""
    import io
    import json
    import zipfile
    from pathlib import Path

    import torch
    from supply_env.training import train

    recipe = Path(__file__).parents[1] / "training" / "hyperparams" / "ppo_scratch.yml"
    argv = ["--hyperparams", str(recipe), "--scenario", "paper1", "--n-envs", "2", "--n-steps", "16"]
    argv += ["--batch-size", "120", "--n-epochs", "2", "--max-cycles", "10", "--total-timesteps", "960"]
    argv += ["--eval-freq", "0", "--checkpoint-freq", "0", "--tensorboard", "false", "--progress-bar", "false"]
    argv += ["--out-dir", str(tmp_path), "--seed", "3"]
    weights, statistics = {}, {}
    for kind in ("loop", "batched"):
        run = train.train(train.parse_args([*argv, "--vec-env", kind, "--run-name", kind]))
        with zipfile.ZipFile(run / "model.zip") as archive:
            weights[kind] = torch.load(io.BytesIO(archive.read("policy.pth")))
        statistics[kind] = (run / "model.vecnormalize.pkl").read_bytes()
    assert weights["loop"].keys() == weights["batched"].keys()
    assert all(torch.equal(weights["loop"][k], weights["batched"][k]) for k in weights["loop"])
    assert statistics["loop"] == statistics["batched"]
    assert json.loads((run / "model.json").read_text())["num_timesteps"] == 960  # 2 rollouts of 2 x 15 x 16
