"""The residual set policy (training/residual_policy.py): Lloyd's step plus a learned correction.

Untrained, its deterministic action is the observation's Lloyd step, i.e. `LloydController`;
its log-probabilities are those of a Gaussian around that mean; its files load on the array
path (no pickle) and act as the trained model; the config refuses it without the step features.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import torch  # noqa: E402
from supply_env.training import model_files  # noqa: E402
from supply_env.training.config import ConfigError, TrainConfig, validate_train  # noqa: E402
from supply_env.training.evaluate import ModelPolicy  # noqa: E402
from supply_env.training.residual_policy import ResidualActorCriticPolicy, clock_basis  # noqa: E402

import supply_env  # noqa: E402
from tests.test_set_policy import config as set_policy_config  # noqa: E402

ENV_KWARGS = {"demand_slots": 4, "step_features": True}


def config(**changes) -> TrainConfig:
    """test_set_policy's small config, with the residual and the step features."""
    return set_policy_config(**({"residual_lloyd": True, "env_kwargs": dict(ENV_KWARGS)} | changes))


def build(**changes):
    from supply_env.training import sb3_backend

    cfg = validate_train(config(**changes))
    return sb3_backend.build_model(cfg, sb3_backend.training_vec_env(cfg, None, None), None, None)


def observations(seed: int = 4, steps: int = 2) -> tuple[np.ndarray, object]:
    venv = supply_env.vector_env("paper2", num_envs=1, **ENV_KWARGS)
    obs, _ = venv.reset(seed=seed)
    rng = np.random.default_rng(0)
    for _ in range(steps):
        obs, *_ = venv.step(rng.uniform(-1.0, 1.0, (1, venv.num_agents, 2)))
    return obs[0][venv.present[0]], venv.observation_layout


@pytest.mark.parametrize("bins", [0, 11])
def test_untrained_it_acts_as_lloyd(bins):
    model = build(residual_gain_bins=bins)
    assert isinstance(model.policy, ResidualActorCriticPolicy)
    x, layout = observations()
    actions, _ = model.predict(x, deterministic=True)
    # the zero network adds exactly 0 to the float32 Lloyd step
    np.testing.assert_array_equal(actions, np.clip(layout.unpack(x)["lloyd_step"], -1.0, 1.0))


def perturbed(seed: int, bins: int = 0, noise: float = 0.0):
    """A built model with its read-outs (and the gains' schedule, with ``bins``) away from zero."""
    model = build(residual_gain_bins=bins, residual_gain_noise=noise)
    generator = torch.Generator().manual_seed(seed)
    nets = [model.policy.action_net, model.policy.gain_net] + ([model.policy.schedule] if bins else [])
    with torch.no_grad():
        for net in nets:
            for parameter in net.parameters():
                parameter.normal_(0.0, 0.1, generator=generator)
    return model


def test_the_gains_noise_has_the_covariance_it_claims():
    """Samples of the gains' noise: their covariance is diag(s^2) + s_a^2 L L^T + s_b^2 C C^T."""
    model = perturbed(2, noise=0.5)
    with torch.no_grad():  # the action's own noise small, as in training (log_std_init -2.5)
        model.policy.log_std.fill_(-2.5)
    x, layout = observations(steps=60)
    fields = layout.unpack(x)
    robot = int(np.argmax(np.abs(fields["coupling_step"]).sum(1)))  # the longest coupling step
    obs = torch.as_tensor(np.repeat(x[robot : robot + 1], 40_000, axis=0))
    torch.manual_seed(3)
    with torch.no_grad():
        actions = model.policy.get_distribution(obs).sample().numpy().astype(np.float64)
    lloyd, coupling = (fields[name][robot].astype(np.float64) for name in ("lloyd_step", "coupling_step"))
    std = model.policy.log_std.exp().detach().numpy().astype(np.float64)
    expected = np.diag(std**2) + 0.25 * (np.outer(lloyd, lloyd) + np.outer(coupling, coupling))
    # an empirical covariance of n samples is off by about sqrt(2 / n) of the scale: 0.7 % at 40k
    gains_part = 0.25 * np.outer(coupling, coupling)
    assert np.abs(gains_part).max() > 0.3 * np.abs(expected).max()  # the test sees the coupling's part
    np.testing.assert_allclose(np.cov(actions.T), expected, rtol=0, atol=0.05 * np.abs(expected).max())


def test_the_optimiser_trains_the_gains_too():
    policy = build().policy
    optimised = {id(p) for group in policy.optimizer.param_groups for p in group["params"]}
    assert {id(p) for p in policy.parameters()} == optimised
    assert any(id(p) in optimised for p in policy.gain_net.parameters())


def test_the_clock_basis_interpolates_its_columns():
    clock = torch.tensor([0.0, 0.05, 0.1, 0.37, 0.999, 1.0, 1.5, -0.2], dtype=torch.float64)
    basis = clock_basis(clock, 11)
    assert basis.shape == (8, 11) and bool((basis >= 0).all())
    torch.testing.assert_close(basis.sum(1), torch.ones(8, dtype=torch.float64), rtol=0, atol=1e-12)
    # a read-out of the basis is the piecewise-linear interpolation of the columns' values
    values = torch.arange(11, dtype=torch.float64) ** 2
    expected = np.interp(clock.clamp(0, 1).numpy(), np.linspace(0, 1, 11), values.numpy())
    np.testing.assert_allclose((basis @ values).numpy(), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize(("bins", "noise"), [(0, 0.0), (6, 0.0), (0, 0.7)])
def test_log_probabilities_are_those_of_the_gaussian_around_the_gained_steps(bins, noise):
    model = perturbed(0, bins, noise)
    x, layout = observations(steps=60)
    obs = torch.as_tensor(x)
    policy = model.policy
    fields = layout.unpack(x)
    with torch.no_grad():
        actions, values, log_prob = policy(obs)
        again_values, again_log_prob, _ = policy.evaluate_actions(obs, actions)
        latent = policy.mlp_extractor.forward_actor(policy.extract_features(obs))
        gains = policy.gain_net(latent)
        if bins:  # the schedule's columns, interpolated at the clock
            weights = policy.schedule.weight.numpy()
            clock = fields["elapsed"]
            assert len(set(clock.tolist())) == 1 and clock[0] > 0  # one moment, after the start
            at_clock = [np.interp(clock, np.linspace(0, 1, bins), row) for row in weights]
            gains = gains + torch.as_tensor(np.stack(at_clock, axis=1), dtype=gains.dtype)
        alpha, beta = (policy.gain_scale * gains).numpy().T
        correction = policy.action_net(latent).numpy()
        std = policy.log_std.exp().numpy()
    lloyd, coupling = fields["lloyd_step"].astype(np.float64), fields["coupling_step"].astype(np.float64)
    mean = (1 + alpha[:, None]) * lloyd + beta[:, None] * coupling + correction
    # the action's covariance: the action's own noise, and the gains' along the two steps
    covariance = np.broadcast_to(np.diag(std.astype(np.float64) ** 2), (len(mean), 2, 2))
    if noise:
        assert np.abs(coupling).max() > 1e-3  # the gains' noise reaches the action
        covariance = covariance + noise**2 * (
            lloyd[:, :, None] * lloyd[:, None, :] + coupling[:, :, None] * coupling[:, None, :]
        )
    offset = actions.numpy().astype(np.float64) - mean
    mahalanobis = np.einsum("bi,bij,bj->b", offset, np.linalg.inv(covariance), offset)
    expected = -0.5 * mahalanobis - 0.5 * np.log(np.linalg.det(covariance)) - np.log(2 * np.pi)
    torch.testing.assert_close(again_log_prob, log_prob)
    torch.testing.assert_close(again_values, values)
    # float32 throughout: a few ulps of terms of order (a - mean)^2 / std^2
    np.testing.assert_allclose(log_prob.numpy(), expected, rtol=1e-5, atol=1e-4)
    deterministic, _ = model.predict(x, deterministic=True)
    np.testing.assert_allclose(deterministic, np.clip(mean, -1, 1), rtol=0, atol=1e-6)


@pytest.mark.parametrize("bins", [0, 11])
def test_save_and_load_round_trip_bit_for_bit(tmp_path, monkeypatch, bins):
    from supply_env.training import checkpoints

    model = perturbed(1, bins, 0.3 if bins else 0.0)
    checkpoints.save_checkpoint(model, tmp_path / "model", {"algo": "ppo"}, None)
    meta = json.loads((tmp_path / "model.json").read_text())
    spec = meta[model_files.POLICY_KEY]
    assert spec["class"] == "ResidualActorCriticPolicy"
    assert spec["features_extractor"]["kwargs"]["step_features"] is True
    assert spec.get("gain_bins", 0) == bins
    assert spec.get("gain_noise", 0.0) == (0.3 if bins else 0.0)

    def refuse(*args, **kwargs):
        raise AssertionError("pickle used")

    monkeypatch.setattr("stable_baselines3.PPO.load", refuse)
    loaded = ModelPolicy(tmp_path / "model.zip")
    assert isinstance(loaded.model.policy, ResidualActorCriticPolicy)
    assert loaded.model.policy.gain_bins == bins
    torch.testing.assert_close(loaded.model.policy.state_dict(), model.policy.state_dict(), rtol=0, atol=0)
    x, _ = observations(seed=9, steps=40)
    expected, _ = model.predict(x, deterministic=True)
    np.testing.assert_array_equal(loaded.act(x), expected)


@pytest.mark.parametrize(
    ("entry", "policy_class"),
    [
        ({"gain_bins": 1}, "ResidualActorCriticPolicy"),
        ({"gain_noise": -1.0}, "ResidualActorCriticPolicy"),
        ({"gain_noise": 1}, "ResidualActorCriticPolicy"),
        ({"gain_bins": 11}, "ActorCriticPolicy"),
    ],
)
def test_a_bad_gain_entry_is_refused_in_one_line(tmp_path, entry, policy_class):
    from supply_env.training import checkpoints

    checkpoints.save_checkpoint(build(residual_gain_bins=11), tmp_path / "model", {"algo": "ppo"}, None)
    meta = json.loads((tmp_path / "model.json").read_text())
    meta[model_files.POLICY_KEY] |= entry | {"class": policy_class}
    (tmp_path / "model.json").write_text(json.dumps(meta))
    with pytest.raises(model_files.ModelFileError, match="gain_") as error:
        ModelPolicy(tmp_path / "model.zip")
    assert "\n" not in str(error.value)


def test_a_spec_without_the_step_block_is_refused_in_one_line(tmp_path):
    from supply_env.training import checkpoints

    checkpoints.save_checkpoint(build(), tmp_path / "model", {"algo": "ppo"}, None)
    meta = json.loads((tmp_path / "model.json").read_text())
    del meta[model_files.POLICY_KEY]["features_extractor"]["kwargs"]["step_features"]
    (tmp_path / "model.json").write_text(json.dumps(meta))
    with pytest.raises(model_files.ModelFileError) as error:
        ModelPolicy(tmp_path / "model.zip")
    assert "\n" not in str(error.value)


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"env_kwargs": {"demand_slots": 4}}, "residual_lloyd"),
        ({"policy_arch": "mlp", "normalize_obs": True}, "residual_lloyd"),
        ({"residual_gain_bins": 1}, "residual_gain_bins"),
        ({"residual_gain_bins": -3}, "residual_gain_bins"),
        ({"residual_gain_bins": 2.5}, "residual_gain_bins"),
        ({"residual_gain_bins": 4, "residual_lloyd": False}, "residual_gain_bins"),
        ({"residual_gain_noise": -0.1}, "residual_gain_noise"),
        ({"residual_gain_noise": 0.3, "residual_lloyd": False}, "residual_gain_noise"),
    ],
)
def test_config_refuses_the_residual_without_what_it_reads(changes, field):
    with pytest.raises(ConfigError) as error:
        validate_train(config(**changes))
    assert str(error.value).startswith(f"TrainConfig.{field} ")


def _descent_benchmark():
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "descent_schedule.py"
    spec = importlib.util.spec_from_file_location("descent_schedule", path)
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    return bench


def test_a_hand_set_schedule_is_the_descent_benchmarks_policy():
    """benchmarks/descent_schedule.py claims its policy is this structure before PPO: the
    read-outs at zero and the schedule's columns from clock 0.6 on at (alpha, beta)."""
    from supply_env.envs.layouts import STEP_ELAPSED

    bench = _descent_benchmark()
    alpha, beta, bins = -0.8, 0.2, 11
    model = build(residual_gain_bins=bins)
    policy = model.policy
    with torch.no_grad():
        for k in range(6, bins):  # the columns at clock 0.6, 0.7, ..., 1: the hat basis ramps from 0.5
            policy.schedule.weight[:, k] = torch.tensor([alpha, beta]) / policy.gain_scale
    x, layout = observations()
    act = bench.schedule_policy(layout.steps_start, 0.5, 0.6, alpha, beta)
    for clock in (0.2, 0.5, 0.55, 0.6, 0.93):
        x[:, layout.steps_start + STEP_ELAPSED] = clock
        want = act.fn(x)
        got, _ = model.predict(x, deterministic=True)
        # float32 torch against float64 numpy on O(1) steps: a few float32 roundings apart
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)


def test_the_descent_start_model_acts_as_the_benchmarks_policy(tmp_path):
    """--write-start-model's file (what `train --init-from` starts from) acts as the script's policy."""
    from supply_env.envs.layouts import STEP_ELAPSED

    bench = _descent_benchmark()
    bench.write_start_model(tmp_path / "start.zip", 0.5, 0.6, -0.8, 0.2)
    model = ModelPolicy(tmp_path / "start.zip")  # digests checked, no pickle
    x, layout = observations()
    act = bench.schedule_policy(layout.steps_start, 0.5, 0.6, -0.8, 0.2)
    for clock in (0.3, 0.55, 0.8):
        x[:, layout.steps_start + STEP_ELAPSED] = clock
        got = model.act(x)
        np.testing.assert_allclose(got, act.fn(x), rtol=0, atol=1e-6)  # float32 against float64 roundings
