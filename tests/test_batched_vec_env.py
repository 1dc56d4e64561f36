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
    batched.seed(4)
    loop.seed(4)
    assert np.array_equal(batched.reset(), loop.reset())
    rng = np.random.default_rng(1)
    keys = ("active", "present", "cost", "team_cost", "TimeLimit.truncated", "episode")
    for _ in range(8):
        actions = rng.uniform(-1, 1, size=(batched.num_envs, 2)).astype(np.float32)
        batched.step_async(actions)
        loop.step_async(actions)
        b_obs, b_rew, b_done, b_info = batched.step_wait()
        l_obs, l_rew, l_done, l_info = loop.step_wait()
        assert np.array_equal(b_obs, l_obs) and np.array_equal(b_rew, l_rew) and np.array_equal(b_done, l_done)
        assert np.array_equal(batched.active, loop.active)
        assert np.array_equal(batched.transition_active, loop.transition_active)
        for b, lp in zip(b_info, l_info):
            assert {k: b.get(k) for k in keys if k != "episode"} == {k: lp.get(k) for k in keys if k != "episode"}
            assert ("episode" in b) == ("episode" in lp)
            if "episode" in b:
                assert (b["episode"]["r"], b["episode"]["l"]) == (lp["episode"]["r"], lp["episode"]["l"])
                assert np.array_equal(b["terminal_observation"], lp["terminal_observation"])
    assert np.any(b_rew != 0.0)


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
    from supply_env.training.train import make_vec_env, vec_env_kind
    from supply_env.training.vec_env import ParallelEnvVecEnv

    assert vec_env_kind(TrainConfig(scenario="paper1")) == "batched"  # the default, "auto"
    assert vec_env_kind(TrainConfig(scenario="paper1", vec_env="loop")) == "loop"
    assert vec_env_kind(TrainConfig(scenario="paper1", env_kwargs={"roster": "variable"})) == "loop"
    assert vec_env_kind(TrainConfig(scenario="mpe2_simple_spread")) == "loop"
    with pytest.raises(ConfigError, match="vec_env='batched'.*not a supply_env scenario"):
        vec_env_kind(TrainConfig(scenario="mpe2_simple_spread", vec_env="batched"))
    small = dict(scenario="paper2", n_envs=2, max_cycles=3)
    assert type(make_vec_env(TrainConfig(**small))) is BatchedVecEnv
    assert type(make_vec_env(TrainConfig(**small, vec_env="loop"))) is ParallelEnvVecEnv
