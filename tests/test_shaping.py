"""Credit-assigning rewards and the centroid feature (training/shaping.py)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from supply_env.training.envs import make_parallel_env  # noqa: E402
from supply_env.training.shaping import centroid_offset_batch, neighbourhood_cost_batch, squash  # noqa: E402


def neighbourhood_cost(cost, member, neighbours):
    """`neighbourhood_cost_batch` of one copy: (M, N) cost and member, (M, N, N) neighbours."""
    return neighbourhood_cost_batch(cost[None], member[None], neighbours[None], np.array([cost.shape[1]]))[0]


def centroid_offset(mass, centroid, member, positions):
    """`centroid_offset_batch` of one copy."""
    return centroid_offset_batch(mass[None], centroid[None], member[None], positions[None])[0]


def test_neighbourhood_cost_sums_own_and_neighbours_per_partition():
    # partition 0: robots 0-1-2 in a chain; partition 1: robots 0 and 2 only, neighbours
    cost = np.array([[1.0, 10.0, 100.0], [1000.0, 0.0, 10000.0]])
    member = np.array([[True, True, True], [True, False, True]])
    neighbours = np.zeros((2, 3, 3), dtype=bool)
    neighbours[0, 0, 1] = neighbours[0, 1, 0] = neighbours[0, 1, 2] = neighbours[0, 2, 1] = True
    neighbours[1, 0, 2] = neighbours[1, 2, 0] = True
    got = neighbourhood_cost(cost, member, neighbours)
    expected = [1 + 10 + 1000 + 10000, 10 + 1 + 100, 100 + 10 + 10000 + 1000]
    np.testing.assert_allclose(got, expected, rtol=1e-15)


def test_centroid_offset_is_the_mass_weighted_mean():
    mass = np.array([[3.0, 0.0], [1.0, 0.0]])
    member = np.array([[True, False], [True, True]])
    positions = np.array([[0.0, 0.0], [1.0, 1.0]])
    centroid = np.array([[[1.0, 0.0], [1.0, 1.0]], [[0.0, 2.0], [1.0, 1.0]]])
    got = centroid_offset(mass, centroid, member, positions)
    np.testing.assert_allclose(got[0], [0.75, 0.5], rtol=1e-15)
    np.testing.assert_array_equal(got[1], [0.0, 0.0])  # no mass: no direction


def test_squash_is_linear_near_zero_and_logarithmic_far():
    small = np.array([[1e-6, -2e-6]])
    np.testing.assert_allclose(squash(small), small, rtol=1e-5)
    far = np.array([[0.0, 1e4]])
    np.testing.assert_allclose(squash(far), [[0.0, np.log1p(1e4)]], rtol=1e-15)


def test_log_delta_rewards_telescope_to_the_drop_of_log_team_cost():
    eps = 1e-5
    env = make_parallel_env("paper1", 20, "team", {"tau": 32.0}, "log_delta", eps)
    _, infos = env.reset(seed=3)
    j0 = next(iter(infos.values()))["team_cost"]
    present = [a for a, i in infos.items() if i["present"]]
    rng = np.random.default_rng(0)
    total = dict.fromkeys(env.possible_agents, 0.0)
    while env.agents:
        actions = {a: rng.uniform(-0.7, 0.7, size=2) for a in env.agents}
        _, rewards, _, _, infos = env.step(actions)
        for a, r in rewards.items():
            total[a] += r
    jt = next(iter(infos.values()))["team_cost"]
    for a in env.possible_agents:
        expected = np.log(j0 + eps) - np.log(jt + eps) if a in present else 0.0
        assert total[a] == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_centroid_feature_extends_the_layout_and_matches_the_coverage():
    env = make_parallel_env("paper1", 5, "team", {"tau": 32.0}, "log", 1e-5, "centroid")
    plain = make_parallel_env("paper1", 5, "team", {"tau": 32.0}, "log", 1e-5)
    obs, infos = env.reset(seed=5)
    obs_plain, _ = plain.reset(seed=5)
    agent = env.possible_agents[0]
    assert env.observation_space(agent).shape[0] == plain.observation_space(agent).shape[0] + 2
    base = env.unwrapped
    cov, scenario = base.coverage, base.scenario
    step = scenario.v_max * scenario.dt
    expected = squash(centroid_offset(cov.mass, cov.centroid, cov.member, np.asarray(base.positions)) / step)
    for i, a in enumerate(base.present_agents):
        np.testing.assert_array_equal(obs[a][:-2], obs_plain[a])
        np.testing.assert_allclose(obs[a][-2:], expected[i], rtol=1e-6)  # float32 observation
    absent = [a for a, i in infos.items() if not i["present"]]
    for a in absent:
        np.testing.assert_array_equal(obs[a], 0.0)
        assert env.observation_space(a).contains(obs[a])


def test_neighbourhood_reward_is_minus_log_of_the_neighbourhood_cost():
    eps = 1e-5
    env = make_parallel_env("paper1", 3, "neighbourhood", {"tau": 32.0}, "log", eps)
    env.reset(seed=7)
    _, rewards, _, _, _ = env.step({a: np.zeros(2) for a in env.agents})
    cov = env.unwrapped.coverage
    values = neighbourhood_cost(cov.cost, cov.member, cov.neighbours)
    for i, a in enumerate(env.unwrapped.present_agents):
        assert rewards[a] == pytest.approx(-np.log(values[i] + eps), rel=1e-12)


def test_difference_reward_is_the_team_cost_against_robot_i_standing_still():
    from supply_env.maths.coverage import evaluate

    eps = 1e-5
    env = make_parallel_env("paper1", 4, "difference", {"tau": 32.0}, "log_delta", eps)
    _, infos = env.reset(seed=11)
    base = env.unwrapped
    present = base.present_agents
    still = present[0]  # stands still: the counterfactual is the step itself, exactly
    rng = np.random.default_rng(1)
    for _ in range(3):
        before = np.array(base.positions)
        actions = {a: rng.uniform(-0.8, 0.8, size=2) for a in env.agents}
        actions[still] = np.zeros(2)
        _, rewards, _, _, infos = env.step(actions)
        after = np.array(base.positions)
        team = next(iter(infos.values()))["team_cost"]
        assert rewards[still] == 0.0
        for i, a in enumerate(present[1:4], start=1):
            alone = after.copy()
            alone[i] = before[i]
            j_alone = evaluate(base.scenario, alone, tau=32.0).total_cost
            assert rewards[a] == pytest.approx(np.log(j_alone + eps) - np.log(team + eps), rel=1e-9, abs=1e-13)
        for a in set(env.possible_agents) - set(present):
            assert rewards[a] == 0.0


def test_shaped_reward_refuses_an_engine_whose_info_hook_is_taken():
    from supply_env.training.shaping import ShapedCostReward

    from supply_env import parallel_env

    env = parallel_env(scenario="paper1")
    env.engine.info_hook = lambda venv: {}
    with pytest.raises(ValueError, match="must have no info_hook"):
        ShapedCostReward(env, "team", "log", 1e-5)


def test_difference_reward_needs_the_log_delta_transform():
    from supply_env.training.config import ConfigError, TrainConfig, validate_train

    with pytest.raises(ConfigError, match="cost_transform.*'log_delta' with reward 'difference'"):
        validate_train(TrainConfig(reward="difference", cost_transform="log"))


@pytest.mark.parametrize(
    "name, features, scenario",
    [
        ("imitation", "none", "paper1"),
        ("scratch", "centroid", "paper1"),
        ("default", "centroid", "paper1"),
        ("scratch-paper2", "centroid", "paper2"),
    ],
)
def test_committed_models_get_the_layout_they_were_trained_on(name, features, scenario):
    from supply_env.training.config import EvalConfig
    from supply_env.training.evaluate import make_policy, run_episode

    cfg = EvalConfig(policies=[name], scenario=scenario, episodes=1, max_cycles=3, env_kwargs={"tau": 32.0})
    policy, env = make_policy(name, cfg)
    assert policy.meta.get("obs_features", "none") == features
    agent = env.possible_agents[0]
    assert env.observation_space(agent).shape == policy.model.observation_space.shape
    row = run_episode(env, policy, 10_000)
    assert row["steps"] == 3 and np.isfinite(row["J_final"])


def test_start_from_model_copies_weights_sets_std_and_checks_the_layout():
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO
    from supply_env.training.config import ConfigError
    from supply_env.training.evaluate import default_model_path
    from supply_env.training.sb3_backend import start_from_model

    path = default_model_path("scratch")
    source = PPO.load(str(path), device="cpu")

    class Blank(gym.Env):
        def __init__(self, observation_space, action_space):
            self.observation_space, self.action_space = observation_space, action_space

        def reset(self, seed=None, options=None):
            return self.observation_space.sample() * 0, {}

        def step(self, action):
            return self.observation_space.sample() * 0, 0.0, True, False, {}

    model = PPO(
        "MlpPolicy",
        Blank(source.observation_space, source.action_space),
        n_steps=8,
        batch_size=8,
        policy_kwargs={"net_arch": {"pi": [128, 128], "vf": [128, 128]}, "activation_fn": torch.nn.Tanh},
    )
    start_from_model(model, None, path, -2.0)
    for (name, mine), theirs in zip(model.policy.state_dict().items(), source.policy.state_dict().values()):
        if name != "log_std":
            assert torch.equal(mine, theirs), name
    assert torch.all(model.policy.log_std == -2.0)
    other = PPO("MlpPolicy", gym.make("Pendulum-v1"), n_steps=8, batch_size=8)
    with pytest.raises(ConfigError, match="TrainConfig.init_from: .* has observations of shape"):
        start_from_model(other, None, path, None)
