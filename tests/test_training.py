"""Tests of the training package: the PettingZoo -> SB3 adapter, masking, config, scripts.

A toy ParallelEnv with a random team size drawn at every reset (like paper scenario 1) and
observations that encode (agent, step) lets the tests check every slot of the adapter's
outputs exactly; the scripts are smoke-tested on MPE2's simple_spread_v3 and, once it exists,
on supply_env's paper scenario 1.
"""

from __future__ import annotations

import csv
import functools
import importlib.util
import json

import numpy as np
import pytest
from gymnasium import spaces

pytest.importorskip("stable_baselines3")
pytest.importorskip("torch")

from pettingzoo import ParallelEnv  # noqa: E402
from supply_env.training import config as config_mod  # noqa: E402
from supply_env.training.pettingzoo_vec_env import ParallelEnvVecEnv  # noqa: E402
from supply_env.training.vec_env import MaskedRolloutBuffer, MaskedVecNormalize, attach_active_mask  # noqa: E402

HAS_SUPPLY_ENV = importlib.util.find_spec("supply_env.envs.parallel") is not None


class ToyTeamEnv(ParallelEnv):
    """Team of a random size (a random subset of ``possible_agents``) drawn at every reset.

    Observation of agent a at step t: ``[a, t, x]`` with x a random number drawn at reset;
    reward ``-(a + 1) - x``; truncation at ``max_cycles``; with ``leave_at`` set, the agent of
    lowest index terminates at that step while the others continue.
    """

    metadata = {"name": "toy_team_v0", "render_modes": []}

    def __init__(self, max_agents: int = 4, max_cycles: int = 5, leave_at: int | None = None):
        self.possible_agents = [f"a{i}" for i in range(max_agents)]
        self.max_cycles = max_cycles
        self.leave_at = leave_at
        self.render_mode = None
        self._space = spaces.Box(-100.0, 100.0, (3,), np.float32)
        self._action = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.np_random = np.random.default_rng()
        self.agents: list[str] = []
        self.last_actions: dict[str, np.ndarray] = {}

    def observation_space(self, agent):
        return self._space

    def action_space(self, agent):
        return self._action

    def _obs(self):
        return {a: np.array([self.possible_agents.index(a), self.t, self.x[a]], np.float32) for a in self.agents}

    def reset(self, seed=None, options=None):
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        n = int(self.np_random.integers(1, len(self.possible_agents) + 1))
        chosen = sorted(self.np_random.choice(len(self.possible_agents), size=n, replace=False))
        self.agents = [self.possible_agents[i] for i in chosen]
        self.x = {a: float(self.np_random.uniform()) for a in self.agents}
        self.t = 0
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions):
        assert set(actions) == set(self.agents), "actions must be given for exactly the live agents"
        self.last_actions = dict(actions)
        self.t += 1
        obs = self._obs()
        rewards = {a: -(self.possible_agents.index(a) + 1) - self.x[a] for a in self.agents}
        trunc = {a: self.t >= self.max_cycles for a in self.agents}
        term = {a: False for a in self.agents}
        if self.leave_at is not None and self.t == self.leave_at and len(self.agents) > 1:
            term[self.agents[0]] = True
        infos = {a: {"team_cost": float(sum(self.x.values()))} for a in self.agents}
        self.agents = [a for a in self.agents if not (term[a] or trunc[a])]
        return obs, rewards, term, trunc, infos


def toy_vec(copies=2, **kwargs) -> ParallelEnvVecEnv:
    return ParallelEnvVecEnv([functools.partial(ToyTeamEnv, **kwargs) for _ in range(copies)])


# --------------------------------------------------------------------------------------------
# adapter outputs
# --------------------------------------------------------------------------------------------
def test_seed_is_supported_and_seeds_each_copy():
    venv = toy_vec(copies=3)
    assert venv.num_envs == 12
    seeds = venv.seed(7)
    assert seeds == [7] * 4 + [8] * 4 + [9] * 4
    obs = venv.reset()
    for c in range(3):
        ref_obs, _ = ToyTeamEnv().reset(seed=7 + c)
        for agent, o in ref_obs.items():
            np.testing.assert_array_equal(obs[4 * c + int(agent[1:])], o)
    venv.seed(7)
    np.testing.assert_array_equal(venv.reset(), obs)  # same seed, same first observations


def test_padding_slots_are_zero_inactive_and_reward_free():
    venv = toy_vec(copies=2, max_agents=5, max_cycles=50)
    venv.seed(3)
    obs = venv.reset()
    for c, env in enumerate(venv.envs):
        live = {int(a[1:]) for a in env.agents}
        for a in range(5):
            slot = 5 * c + a
            assert venv.active[slot] == (a in live)
            if a not in live:
                assert not obs[slot].any()
    assert not venv.active.all(), "seed 3 should draw at least one smaller team"
    actions = np.random.default_rng(0).uniform(-1, 1, (venv.num_envs, 2)).astype(np.float32)
    obs2, rewards, dones, infos = venv.step(actions)
    assert not dones.any()
    for slot in range(venv.num_envs):
        assert infos[slot]["active"] == venv.transition_active[slot]
        if not venv.transition_active[slot]:
            assert rewards[slot] == 0 and not obs2[slot].any() and "episode" not in infos[slot]
    # the live agents received exactly their slot's action
    for c, env in enumerate(venv.envs):
        for agent, act in env.last_actions.items():
            np.testing.assert_array_equal(act, actions[5 * c + int(agent[1:])])


def test_truncation_sets_timelimit_truncated_and_terminal_observation():
    venv = toy_vec(copies=2, max_cycles=3)
    venv.seed(0)
    venv.reset()
    zeros = np.zeros((venv.num_envs, 2), np.float32)
    for _ in range(2):
        _, _, dones, _ = venv.step(zeros)
        assert not dones.any()
    acted = venv.active.copy()
    obs, rewards, dones, infos = venv.step(zeros)
    assert dones.all(), "every slot of a finished copy reports done (episode boundary)"
    for slot in range(venv.num_envs):
        if acted[slot]:
            info = infos[slot]
            assert info["TimeLimit.truncated"] is True
            term_obs = info["terminal_observation"]
            assert term_obs[0] == slot % 4 and term_obs[1] == 3, "terminal obs is the final step's"
            assert info["episode"]["l"] == 3
            assert info["episode"]["r"] == pytest.approx(3 * rewards[slot])
        else:
            assert "terminal_observation" not in infos[slot] and "TimeLimit.truncated" not in infos[slot]
    live = venv.active
    assert (obs[live, 1] == 0).all(), "returned observations are the reset ones"


def test_termination_is_not_marked_as_truncation_and_leaver_becomes_padding():
    venv = toy_vec(copies=1, max_agents=4, max_cycles=6, leave_at=2)
    venv.seed(1)  # seed 1 draws a team of more than one robot
    venv.reset()
    assert venv.active.sum() > 1
    first = int(np.flatnonzero(venv.active)[0])
    zeros = np.zeros((4, 2), np.float32)
    venv.step(zeros)
    obs, rewards, dones, infos = venv.step(zeros)
    assert dones[first] and infos[first]["TimeLimit.truncated"] is False
    assert "terminal_observation" in infos[first]
    assert dones.sum() == 1
    assert not venv.active[first] and not obs[first].any()
    obs, rewards, dones, infos = venv.step(zeros)
    assert not infos[first]["active"] and rewards[first] == 0


def test_sb3_bootstraps_at_the_time_limit():
    """Through SB3's own collect_rollouts: the stored reward of a truncated step is
    r + gamma * V(terminal_observation), and no other step is changed."""
    import torch
    from stable_baselines3 import PPO

    max_cycles = 4
    venv = toy_vec(copies=1, max_cycles=max_cycles)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=max_cycles,
        batch_size=8,
        rollout_buffer_class=MaskedRolloutBuffer,
        gamma=0.9,
        seed=0,
        device="cpu",
    )
    attach_active_mask(model)
    model._setup_learn(max_cycles * venv.num_envs, None)
    first_obs = model._last_obs.copy()
    active = venv.active.copy()
    model.collect_rollouts(model.env, model._init_callback(None), model.rollout_buffer, max_cycles)
    buffer = model.rollout_buffer
    np.testing.assert_array_equal(buffer.active, np.tile(active, (max_cycles, 1)))
    for slot in np.flatnonzero(active):
        raw = -(slot + 1) - first_obs[slot, 2]
        np.testing.assert_allclose(buffer.rewards[:-1, slot], raw, rtol=1e-6)
        term_obs = np.array([slot, max_cycles, first_obs[slot, 2]], np.float32)
        with torch.no_grad():
            v = model.policy.predict_values(model.policy.obs_to_tensor(term_obs)[0]).item()
        assert buffer.rewards[-1, slot] == pytest.approx(raw + 0.9 * v, rel=1e-5)


def test_masked_rollout_buffer_yields_active_transitions_only():
    from stable_baselines3 import PPO

    venv = toy_vec(copies=3, max_agents=5, max_cycles=7)
    model = PPO(
        "MlpPolicy", venv, n_steps=20, batch_size=16, rollout_buffer_class=MaskedRolloutBuffer, seed=0, device="cpu"
    )
    attach_active_mask(model)
    model._setup_learn(20 * venv.num_envs, None)
    model.collect_rollouts(model.env, model._init_callback(None), model.rollout_buffer, 20)
    buffer = model.rollout_buffer
    n_active = buffer.num_active
    assert 0 < n_active < buffer.active.size, "teams of several sizes were drawn"
    batches = list(buffer.get(16))
    seen = np.concatenate([b.observations.numpy() for b in batches])
    assert len(seen) == n_active
    assert np.abs(seen).sum(axis=1).min() > 0, "no zero padding observation is sampled"
    assert all(len(b.observations) <= 16 for b in batches)
    # without a mask source it behaves like SB3's RolloutBuffer (everything sampled)
    plain = MaskedRolloutBuffer(4, venv.observation_space, venv.action_space, n_envs=2)
    assert plain.num_active == 8


def test_masked_vec_normalize_ignores_padding():
    venv = toy_vec(copies=2, max_agents=5, max_cycles=50)
    norm = MaskedVecNormalize(venv, gamma=0.9)
    norm.seed(3)
    obs = norm.reset()
    raw = norm.get_original_obs()
    live = venv.active
    np.testing.assert_allclose(norm.obs_rms.mean, (0.0 * 1e-4 + raw[live].sum(0)) / (1e-4 + live.sum()), rtol=1e-3)
    assert not obs[~live].any()
    zeros = np.zeros((venv.num_envs, 2), np.float32)
    _, rewards, _, _ = norm.step(zeros)
    assert not rewards[~venv.transition_active].any()
    assert norm.ret_rms.count == pytest.approx(1e-4 + venv.transition_active.sum())


def test_adapter_rejects_mismatched_spaces():
    class Odd(ToyTeamEnv):
        def observation_space(self, agent):
            return spaces.Box(-1, 1, (4 if agent == "a1" else 3,), np.float32)

    with pytest.raises(ValueError, match="identical spaces"):
        ParallelEnvVecEnv([Odd])


class GymAsParallel(ParallelEnv):
    """A single-agent gymnasium env seen as a one-agent ParallelEnv."""

    metadata = {"name": "gym_as_parallel"}

    def __init__(self, env_id: str):
        import gymnasium as gym

        self.env = gym.make(env_id)
        self.possible_agents = ["a"]
        self.agents: list[str] = []
        self.render_mode = None

    def observation_space(self, agent):
        return self.env.observation_space

    def action_space(self, agent):
        return self.env.action_space

    def reset(self, seed=None, options=None):
        obs, info = self.env.reset(seed=seed)
        self.agents = ["a"]
        return {"a": obs}, {"a": info}

    def step(self, actions):
        obs, reward, term, trunc, info = self.env.step(actions["a"])
        if term or trunc:
            self.agents = []
        return {"a": obs}, {"a": reward}, {"a": term}, {"a": trunc}, {"a": info}


def test_adapter_is_bitwise_equivalent_to_sb3_dummy_vec_env():
    """With one agent per copy and no padding, adapter + MaskedVecNormalize + MaskedRolloutBuffer
    must train exactly like SB3's DummyVecEnv + VecNormalize + RolloutBuffer (Pendulum-v1
    truncates at 200 steps, so time-limit bootstrapping is exercised 6 times)."""
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    def run(ours: bool):
        if ours:
            venv = MaskedVecNormalize(ParallelEnvVecEnv([functools.partial(GymAsParallel, "Pendulum-v1")] * 3))
            kwargs = {"rollout_buffer_class": MaskedRolloutBuffer}
        else:
            venv = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")] * 3))
            kwargs = {}
        model = PPO("MlpPolicy", venv, n_steps=256, batch_size=64, n_epochs=2, seed=1, device="cpu", **kwargs)
        if ours:
            attach_active_mask(model)
        model.learn(256 * 3 * 2)
        return [p.detach().numpy().copy() for p in model.policy.parameters()], venv.obs_rms.mean, venv.ret_rms.var

    ref, ours = run(False), run(True)
    for a, b in zip(ref[0], ours[0]):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ref[1], ours[1])
    np.testing.assert_array_equal(ref[2], ours[2])


@pytest.mark.parametrize("cost_transform", ["none", "log"])
def test_adapter_gives_the_same_transitions_with_both_rosters(cost_transform):
    """supply_env's fixed roster (absent robots live but flagged) and variable roster (absent
    robots not agents) pad the same slots, and the present robots' transitions are identical
    (the fixed roster's observations carry one more entry, the presence flag), across an
    automatic reset to a new team."""
    from supply_env.training.envs import env_factories

    runs = {}
    for roster in ("fixed", "variable"):
        fns = env_factories(2, "paper1", 3, "team", {"roster": roster}, cost_transform)
        venv = ParallelEnvVecEnv(fns)
        venv.seed(5)
        record = [(venv.reset(), venv.active.copy(), None, None, None)]
        rng = np.random.default_rng(0)
        for _ in range(7):
            actions = rng.uniform(-1, 1, (venv.num_envs, 2)).astype(np.float32)
            obs, rewards, dones, infos = venv.step(actions)
            record.append((obs, venv.active.copy(), rewards, dones, [i.get("episode") for i in infos]))
        runs[roster] = record
    features = runs["variable"][0][0].shape[1]
    assert runs["fixed"][0][0].shape[1] == features + 1
    assert not runs["fixed"][0][1].all(), "seed 5 should draw a team smaller than 15"
    for (obs_f, act_f, rew_f, done_f, ep_f), (obs_v, act_v, rew_v, done_v, ep_v) in zip(
        runs["fixed"], runs["variable"]
    ):
        np.testing.assert_array_equal(act_f, act_v)
        np.testing.assert_array_equal(obs_f[:, :features], obs_v)
        np.testing.assert_array_equal(obs_f[:, features], act_f.astype(np.float32))  # the presence flag
        if rew_f is not None:
            np.testing.assert_array_equal(rew_f, rew_v)
            np.testing.assert_array_equal(done_f, done_v)
            assert [e is None for e in ep_f] == [e is None for e in ep_v]
            assert [e["r"] for e in ep_f if e] == [e["r"] for e in ep_v if e]
    assert any(done.all() for _, _, _, done, _ in runs["fixed"][1:])  # an automatic reset happened


def test_imitation_data_and_evaluation_rows_are_the_same_with_both_rosters():
    """DAgger's data holds present robots only, and an evaluation row counts the drawn team."""
    from supply_env.training.envs import make_parallel_env
    from supply_env.training.evaluate import run_episode
    from supply_env.training.imitation import collect

    from supply_env.policies.scripted import LloydPolicy

    data, rows = {}, {}
    for roster in ("fixed", "variable"):
        env = make_parallel_env("paper1", 3, "team", {"roster": roster})
        teacher = LloydPolicy(env, tau=env.tau)
        data[roster] = collect(env, teacher, None, [5, 6])
        rows[roster] = run_episode(env, teacher, 5)
    (x_f, y_f), (x_v, y_v) = data["fixed"], data["variable"]
    np.testing.assert_array_equal(x_f[:, :-1], x_v)
    np.testing.assert_array_equal(x_f[:, -1], 1.0)  # no absent robot's zeros among them
    np.testing.assert_array_equal(y_f, y_v)
    assert rows["fixed"] == rows["variable"] and rows["fixed"]["num_robots"] < 15


def test_log_cost_reward_transforms_the_raw_cost_and_keeps_info():
    from supply_env.training.envs import LogCostReward

    env = LogCostReward(ToyTeamEnv(max_agents=3, max_cycles=4), eps=1e-3)
    env.reset(seed=0)
    assert env.agents == env.unwrapped.agents and env.possible_agents == ["a0", "a1", "a2"]
    raw = {a: -(int(a[1:]) + 1) - env.unwrapped.x[a] for a in env.agents}
    _, rewards, _, _, infos = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    for agent, r in rewards.items():
        assert r == pytest.approx(-np.log(-raw[agent] + 1e-3))
        assert "team_cost" in infos[agent]
    with pytest.raises(config_mod.ConfigError, match="log_eps"):
        LogCostReward(ToyTeamEnv(), eps=0.0)


# --------------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------------
def test_config_layers_and_errors(tmp_path):
    from supply_env.training.train import parse_args

    cfg = parse_args(["--scenario", "mpe2_simple_spread"])
    assert cfg.max_cycles == 25 and cfg.n_envs == 8  # from ppo.yml
    cfg = parse_args(
        [
            "--scenario",
            "mpe2_simple_spread",
            "--n-envs",
            "3",
            "--net_arch",
            "32",
            "16",
            "--env-kwargs",
            '{"N": 2}',
            "--target-kl",
            "none",
        ]
    )
    assert cfg.n_envs == 3 and cfg.net_arch == [32, 16] and cfg.env_kwargs == {"N": 2} and cfg.target_kl is None
    with pytest.raises(config_mod.ConfigError, match=r"TrainConfig\.gamma .*1\.5"):
        parse_args(["--gamma", "1.5"])
    with pytest.raises(config_mod.ConfigError, match=r"--n-steps: invalid literal for int\(\) with base 10: 'many'"):
        parse_args(["--n-steps", "many"])
    bad = tmp_path / "bad.yml"
    bad.write_text("paper1:\n  learning_rat: 1.0e-3\n")
    with pytest.raises(config_mod.ConfigError, match="unknown TrainConfig field 'learning_rat'"):
        parse_args(["--hyperparams", str(bad)])
    good = tmp_path / "good.yml"
    good.write_text("paper1:\n  learning_rate: 3e-4\n  n_epochs: 4\n")  # "3e-4" is a YAML string
    cfg = parse_args(["--hyperparams", str(good), "--n-epochs", "2"])
    assert cfg.learning_rate == 3e-4 and cfg.n_epochs == 2


# --------------------------------------------------------------------------------------------
# scripts
# --------------------------------------------------------------------------------------------
def _first_update(run_dir):
    with open(run_dir / "progress.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r.get("train/loss")]
    return {k: v for k, v in rows[0].items() if k.startswith("train/")}


SMOKE = [
    "--scenario",
    "mpe2_simple_spread",
    "--total-timesteps",
    "3072",
    "--n-envs",
    "4",
    "--n-steps",
    "128",
    "--batch-size",
    "256",
    "--n-epochs",
    "2",
    "--progress-bar",
    "false",
    "--checkpoint-freq",
    "1536",
]


def test_train_smoke_reload_and_evaluate(tmp_path):
    from supply_env.training import evaluate, train

    assert train.main([*SMOKE, "--out-dir", str(tmp_path), "--run-name", "a"]) == 0
    run = tmp_path / "a"
    for name in (
        "config.yaml",
        "command.txt",
        "progress.csv",
        "model.zip",
        "model.vecnormalize.pkl",
        "model.json",
        "learning_curves.png",
        "checkpoints/ppo_1536.zip",
        "checkpoints/ppo_1536.vecnormalize.pkl",
    ):
        assert (run / name).is_file(), name
    assert "--total-timesteps 3072" in (run / "command.txt").read_text()
    meta = json.loads((run / "model.json").read_text())
    assert meta["scenario"] == "mpe2_simple_spread" and meta["num_timesteps"] == 3072
    assert list((run / "tb").iterdir()), "TensorBoard events written"

    out = tmp_path / "eval"
    assert (
        evaluate.main(
            [
                "--scenario",
                "mpe2_simple_spread",
                "--policies",
                str(run / "model.zip"),
                "random",
                "--episodes",
                "1",
                "--max-cycles",
                "25",
                "--out-dir",
                str(out),
                "--progress-bar",
                "false",
            ]
        )
        == 0
    )
    with open(out / "episodes.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["policy"] for r in rows] == ["ppo:model", "random"]
    assert all(int(r["steps"]) == 25 and np.isfinite(float(r["J_final"])) for r in rows)
    assert (out / "boxplot.png").is_file() and (out / "results.md").is_file()
    # a model's episodes are reused only while the model file is byte-identical (sha256)
    again = [
        "--scenario",
        "mpe2_simple_spread",
        "--policies",
        str(run / "model.zip"),
        "--episodes",
        "1",
        "--max-cycles",
        "25",
        "--progress-bar",
        "false",
        "--reuse",
        str(out),
    ]
    assert evaluate.main([*again, "--out-dir", str(tmp_path / "eval2")]) == 0
    assert list(csv.DictReader(open(tmp_path / "eval2" / "episodes.csv", newline="")))[0] == rows[0]
    assert json.loads((out / "models.json").read_text()) == json.loads((tmp_path / "eval2" / "models.json").read_text())

    # resume the run folder with a larger total: its latest checkpoint (the end of training)
    # continues to the new total, and progress.csv is appended to: the rows of iterations at
    # 1536 and 3072 stay, the update of 3072 is logged with the rollout of 4608 (as in one
    # longer run), then the last update's row
    before = list(csv.DictReader(open(run / "progress.csv", newline="")))
    assert [r["time/total_timesteps"] for r in before] == ["1536", "3072", ""]
    assert train.main([*SMOKE, "--total-timesteps", "4608", "--resume", str(run)]) == 0
    assert json.loads((run / "model.json").read_text())["num_timesteps"] == 4608
    rows = list(csv.DictReader(open(run / "progress.csv", newline="")))
    assert rows[:2] == before[:2]
    assert [r["time/total_timesteps"] for r in rows] == ["1536", "3072", "4608", ""]
    assert [r["time/iterations"] for r in rows] == ["1", "2", "3", ""]
    assert (run / "command.txt").read_text().count("supply-env train") == 2


def test_same_seed_gives_identical_first_update(tmp_path):
    from supply_env.training import train

    args = [
        *SMOKE,
        "--total-timesteps",
        "1536",
        "--checkpoint-freq",
        "0",
        "--tensorboard",
        "false",
        "--out-dir",
        str(tmp_path),
    ]
    train.main([*args, "--run-name", "s0a", "--seed", "5"])
    train.main([*args, "--run-name", "s0b", "--seed", "5"])
    train.main([*args, "--run-name", "s1", "--seed", "6"])
    a, b, c = (_first_update(tmp_path / n) for n in ("s0a", "s0b", "s1"))
    assert a == b
    assert a["train/loss"] != c["train/loss"]


def test_evaluate_reuses_matching_scripted_episodes(tmp_path):
    from supply_env.training import evaluate

    common = [
        "--scenario",
        "mpe2_simple_spread",
        "--policies",
        "random",
        "--max-cycles",
        "5",
        "--progress-bar",
        "false",
    ]
    evaluate.main([*common, "--episodes", "3", "--out-dir", str(tmp_path / "a")])
    evaluate.main([*common, "--episodes", "2", "--out-dir", str(tmp_path / "b"), "--reuse", str(tmp_path / "a")])
    evaluate.main([*common, "--episodes", "2", "--out-dir", str(tmp_path / "c"), "--seed", "1"])
    read = lambda d: list(csv.DictReader(open(tmp_path / d / "episodes.csv", newline="")))  # noqa: E731
    a, b, c = read("a"), read("b"), read("c")
    assert b == a[:2], "the first two episodes are reused verbatim"
    assert [r["seed"] for r in c] == ["1", "2"]
    with pytest.raises(config_mod.ConfigError, match="EvalConfig.policies"):
        evaluate.main([*common, "--policies", "nope.zip", "--out-dir", str(tmp_path / "d")])


def test_learning_curves_plot_from_a_run_folder(tmp_path):
    from supply_env.training.curves import plot_learning_curves

    (tmp_path / "eval.csv").write_text("timesteps,final_J_median,mean_J_median\n0,2.0,3.0\n100,1.0,2.0\n")
    (tmp_path / "progress.csv").write_text("time/total_timesteps,rollout/ep_rew_mean\n100,-3.0\n")
    out = plot_learning_curves(tmp_path, tmp_path / "curves.png", references={"qp": (0.5, 0.7)})
    assert out.stat().st_size > 10_000


@pytest.mark.skipif(not HAS_SUPPLY_ENV, reason="supply_env.envs.parallel not available")
def test_paper1_smoke_with_dagger_warm_start_reload_and_evaluate(tmp_path):
    """The real env end to end: DAgger warm start from Lloyd, a PPO update on padded teams,
    reload, and one evaluation episode against the QP controller on the same scenario."""
    from supply_env.training import evaluate, train

    args = [
        "--scenario",
        "paper1",
        "--total-timesteps",
        "1920",
        "--n-envs",
        "1",
        "--n-steps",
        "128",
        "--batch-size",
        "256",
        "--n-epochs",
        "1",
        "--max-cycles",
        "8",
        "--bc-rounds",
        "2",
        "--bc-episodes",
        "1",
        "--bc-epochs",
        "2",
        "--eval-episodes",
        "1",
        "--eval-freq",
        "1920",
        "--checkpoint-freq",
        "0",
        "--progress-bar",
        "false",
        "--tensorboard",
        "false",
        "--out-dir",
        str(tmp_path),
        "--run-name",
        "p1",
    ]
    assert train.main(args) == 0
    run = tmp_path / "p1"
    bc = list(csv.DictReader(open(run / "bc.csv", newline="")))
    assert [int(r["round"]) for r in bc] == [0, 1] and int(bc[1]["samples"]) > int(bc[0]["samples"])
    assert len(list(csv.DictReader(open(run / "eval.csv", newline="")))) == 2  # before and after PPO
    out = tmp_path / "eval"
    assert (
        evaluate.main(
            [
                "--policies",
                str(run / "model.zip"),
                "qp",
                "--episodes",
                "1",
                "--max-cycles",
                "3",
                "--out-dir",
                str(out),
                "--progress-bar",
                "false",
            ]
        )
        == 0
    )
    rows = list(csv.DictReader(open(out / "episodes.csv", newline="")))
    assert [r["policy"] for r in rows] == ["ppo:model", "qp"]
    assert rows[0]["J_initial"] == rows[1]["J_initial"] and rows[0]["num_robots"] == rows[1]["num_robots"]
    assert all(float(r["J_final"]) > 0 for r in rows)


def test_actor_regression_fits_a_teacher():
    from stable_baselines3 import PPO
    from supply_env.training.imitation import fit_actor

    venv = toy_vec(copies=1)
    model = PPO("MlpPolicy", venv, n_steps=8, batch_size=8, seed=0, device="cpu")
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (512, 3)).astype(np.float32)
    y = np.clip(x[:, :2] * 0.5, -1, 1)
    first = fit_actor(model, None, x, y, epochs=1, batch_size=64, learning_rate=1e-3, rng=rng)
    last = fit_actor(model, None, x, y, epochs=40, batch_size=64, learning_rate=1e-3, rng=rng)
    assert last < 0.1 * first
