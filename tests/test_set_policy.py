"""The permutation-invariant set policy (issue 24, part 2; training/set_policy.py).

Order and padding of the demand and neighbour tokens do not change the action; one model's
weights act on teams of 4 to 32 robots and 1 to 4 demands; its files load on the array path
(no pickle) and act bit for bit as the trained model.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import torch  # noqa: E402
from supply_env.training import model_files  # noqa: E402
from supply_env.training.config import ConfigError, TrainConfig, validate_train  # noqa: E402
from supply_env.training.evaluate import ModelPolicy  # noqa: E402
from supply_env.training.set_policy import SetFeaturesExtractor  # noqa: E402

import supply_env  # noqa: E402
from supply_env import Scenario  # noqa: E402

ENV_KWARGS = {"demand_slots": 4, "comm_radius": 0.8}
SQUARE = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])


def config(**changes) -> TrainConfig:
    base = TrainConfig(
        scenario="paper2",
        policy_arch="set",
        normalize_obs=False,
        n_envs=2,
        n_steps=8,
        batch_size=64,
        env_kwargs=dict(ENV_KWARGS),
        progress_bar=False,
        tensorboard=False,
    )
    return dataclasses.replace(base, **changes)


@pytest.fixture(scope="module", params=[None, 100.0], ids=["plain", "centroid_gain"])
def model(request):
    from supply_env.training import sb3_backend

    cfg = validate_train(config(set_centroid_gain=request.param))
    venv = sb3_backend.training_vec_env(cfg, None, None)
    built = sb3_backend.build_model(cfg, venv, None, None)
    with torch.no_grad():  # away from the initial zero-mean head, so that actions differ from robot to robot
        for parameter in built.policy.action_net.parameters():
            parameter.normal_(0.0, 0.1, generator=torch.Generator().manual_seed(0))
    return built


def team(n: int, m: int, seed: int) -> Scenario:
    rng = np.random.default_rng(seed)
    return Scenario(
        region=SQUARE,
        demand_locations=rng.uniform(-0.9, 0.9, (m, 2)),
        demands=rng.uniform(5.0, 50.0, (m, 2)),
        supplies=rng.uniform(0.0, 20.0, (n, 2)),
        positions=rng.uniform(-0.95, 0.95, (n, 2)),
    )


def observations(scenario, steps: int = 2, **kwargs) -> tuple[np.ndarray, object]:
    """The present robots' observations (n, D) after ``steps`` random moves, and the layout."""
    venv = supply_env.vector_env(scenario, num_envs=1, **(ENV_KWARGS | kwargs))
    obs, _ = venv.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(steps):
        obs, *_ = venv.step(rng.uniform(-1.0, 1.0, (1, venv.num_agents, 2)))
    return obs[0][venv.present[0]], venv.observation_layout


def mean_action(policy, x: torch.Tensor) -> torch.Tensor:
    """The Gaussian's mean, in ``x``'s dtype (SB3's ``extract_features`` would cast to float32)."""
    features = policy.features_extractor(x)
    return policy.action_net(policy.mlp_extractor.forward_actor(features))


def shuffled(x: np.ndarray, layout, rng: np.random.Generator) -> np.ndarray:
    """``x`` with each robot's demand slots and neighbour slots in a random order (padding included)."""
    out = x.copy()
    n = x.shape[0]
    dem = out[:, layout.demands_start : layout.neighbours_start].reshape(n, layout.num_demand_slots, -1)
    nb = out[:, layout.neighbours_start : layout.features_size].reshape(n, layout.num_neighbours, -1)
    for i in range(n):
        dem[i] = dem[i, rng.permutation(layout.num_demand_slots)]
        nb[i] = nb[i, rng.permutation(layout.num_neighbours)]
    return out


def test_reordering_the_tokens_leaves_the_action_unchanged(model):
    x, layout = observations(team(12, 3, seed=1))
    fields = layout.unpack(x)
    assert 0 < fields["demand_present"].sum() < fields["demand_present"].size  # some padding in both sets
    assert 0 < fields["neighbour_present"].sum() < fields["neighbour_present"].size
    rng = np.random.default_rng(7)
    double = copy.deepcopy(model.policy).double()
    base = mean_action(double, torch.as_tensor(x, dtype=torch.float64)).detach().numpy()
    for _ in range(5):
        y = shuffled(x, layout, rng)
        assert not np.array_equal(x, y)
        moved = mean_action(double, torch.as_tensor(y, dtype=torch.float64)).detach().numpy()
        np.testing.assert_allclose(moved, base, rtol=0, atol=reorder_tolerance(double, x))


def reorder_tolerance(policy, x: np.ndarray) -> float:
    """How far reordering the tokens may move the float64 mean action: rounding alone.

    Reordering S summands moves a float64 sum by at most (S - 1) u sum|terms| (Higham, eq. 4.4).
    Each pooled feature is a sum over S tokens of convex weights times an encoded token or its
    value projection, so sum|terms| <= V, their largest magnitude; the softmax's normaliser, a
    sum of S positive terms, adds a relative (S - 1) u. The layers after the pools are
    Lipschitz with at most the product of their spectral norms (tanh is 1-Lipschitz), and a
    change of at most e in each of F features has norm at most sqrt(F) e.
    """
    extractor = policy.features_extractor
    with torch.no_grad():
        parts = extractor.split(torch.as_tensor(x, dtype=torch.float64))
        encoded = [extractor.demand(parts["demand"]), extractor.neighbour(parts["neighbour"])]
        values = [extractor.demand_pool.value(encoded[0]), extractor.neighbour_pool.value(encoded[1])]
        largest = max(float(t.abs().max()) for t in encoded + values)
        lipschitz = math.prod(
            float(torch.linalg.matrix_norm(layer.weight, ord=2))
            for layer in [*policy.mlp_extractor.policy_net, policy.action_net]
            if isinstance(layer, torch.nn.Linear)
        )
    slots = max(extractor.layout.num_demand_slots, extractor.layout.num_neighbours)
    per_feature = 2 * (slots - 1) * np.finfo(np.float64).eps * largest
    return lipschitz * math.sqrt(extractor.features_dim) * per_feature


def test_padding_contents_do_not_change_the_action(model):
    x, layout = observations(team(9, 2, seed=2))
    fields = layout.unpack(x)
    garbage = x.copy()
    n = x.shape[0]
    dem = garbage[:, layout.demands_start : layout.neighbours_start].reshape(n, layout.num_demand_slots, -1)
    nb = garbage[:, layout.neighbours_start : layout.features_size].reshape(n, layout.num_neighbours, -1)
    rng = np.random.default_rng(3)
    for tokens, mask in ((dem, fields["demand_present"] == 0), (nb, fields["neighbour_present"] == 0)):
        assert mask.any()
        values = rng.normal(0.0, 1e3, tokens[mask].shape).astype(np.float32)
        values[:, 1:][rng.random(values[:, 1:].shape) < 0.1] = np.nan  # anything but the flag
        values[:, 0] = 0.0  # the present flag of padding
        tokens[mask] = values
    before, _ = model.predict(x, deterministic=True)
    after, _ = model.predict(garbage, deterministic=True)
    np.testing.assert_array_equal(after, before)


@pytest.mark.parametrize(("n", "m"), [(4, 1), (4, 4), (32, 1), (32, 4)])
def test_one_model_acts_for_any_team_and_demand_count(model, n, m):
    x, layout = observations(team(n, m, seed=n * 10 + m), steps=1)
    assert x.shape == (n, model.observation_space.shape[0])
    actions, _ = model.predict(x, deterministic=True)
    assert actions.shape == (n, 2) and np.all(np.isfinite(actions))
    assert np.all(np.abs(actions) <= 1.0) and len({tuple(a) for a in actions}) == n  # one action per robot


def test_save_and_load_round_trip_bit_for_bit(model, tmp_path, monkeypatch):
    from supply_env.training import checkpoints

    stem = tmp_path / "model"
    checkpoints.save_checkpoint(model, stem, {"algo": "ppo"}, None)
    meta = json.loads((tmp_path / "model.json").read_text())
    entry = meta[model_files.POLICY_KEY]["features_extractor"]
    assert entry["class"] == "SetFeaturesExtractor" and entry["kwargs"]["num_demand_slots"] == 4
    assert entry["kwargs"].get("centroid_gain") == model.policy.features_extractor.centroid_gain

    def refuse(*args, **kwargs):
        raise AssertionError("pickle used")

    monkeypatch.setattr("stable_baselines3.PPO.load", refuse)
    loaded = ModelPolicy(tmp_path / "model.zip")
    assert isinstance(loaded.model, model_files._WeightsOnlyModel)
    assert isinstance(loaded.model.policy.features_extractor, SetFeaturesExtractor)
    for name, value in model.policy.state_dict().items():
        assert torch.equal(loaded.model.policy.state_dict()[name], value), name
    x, _ = observations(team(20, 3, seed=5))
    expected, _ = model.predict(x, deterministic=True)
    np.testing.assert_array_equal(loaded.act(x), expected)


def test_a_malformed_extractor_entry_is_refused_in_one_line(model, tmp_path):
    from supply_env.training import checkpoints

    checkpoints.save_checkpoint(model, tmp_path / "model", {"algo": "ppo"}, None)
    meta = json.loads((tmp_path / "model.json").read_text())
    meta[model_files.POLICY_KEY]["features_extractor"]["kwargs"]["num_neighbours"] = "six"
    (tmp_path / "model.json").write_text(json.dumps(meta))
    with pytest.raises(model_files.ModelFileError) as error:
        ModelPolicy(tmp_path / "model.zip")
    assert "features_extractor.kwargs is incomplete or malformed" in str(error.value)
    assert "\n" not in str(error.value)


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"normalize_obs": True}, "normalize_obs"),
        ({"obs_features": "centroid"}, "obs_features"),
        ({"scenario": "mpe2_simple_spread"}, "scenario"),
        ({"policy_arch": "graph"}, "policy_arch"),
        ({"policy_arch": "mlp", "obs_features": "centroid", "env_kwargs": {"hidden_capacity": True}}, "obs_features"),
        ({"policy_arch": "mlp", "normalize_obs": True, "set_centroid_gain": 100.0}, "set_centroid_gain"),
        ({"set_centroid_gain": 0.0}, "set_centroid_gain"),
    ],
)
def test_config_refuses_what_the_set_policy_cannot_do(changes, field):
    with pytest.raises(ConfigError) as error:
        validate_train(config(**changes))
    assert str(error.value).startswith(f"TrainConfig.{field} ")


def test_the_centroid_gain_channels_read_the_offset_in_steps(model):
    extractor = model.policy.features_extractor
    x, layout = observations(team(12, 3, seed=4))
    parts = extractor.split(torch.as_tensor(x))
    offsets = torch.as_tensor(layout.unpack(x)["demand_relative_centroid"])
    present = parts["demand_mask"][..., None]
    if extractor.centroid_gain is None:
        assert parts["demand"].shape[-1] == layout.demand_slot_size - 1
        return
    assert parts["demand"].shape[-1] == layout.demand_slot_size + 1
    expected = torch.where(present, torch.tanh(100.0 * offsets), 0.0)
    torch.testing.assert_close(parts["demand"][..., -2:], expected, rtol=0, atol=0)
    assert 0.1 < float(parts["demand"][..., -2:].abs().max()) <= 1.0  # the channel is not saturated flat at 0


def test_the_default_architecture_is_unchanged():
    assert TrainConfig().policy_arch == "mlp"


def test_supply_env_train_and_evaluate_with_the_set_policy(tmp_path):
    """`supply-env train` with ppo_set.yml (a tiny run) writes a model that `supply-env evaluate`
    loads and runs on paper2, where it trained, and on paper1 (same K, same layout)."""
    from pathlib import Path

    from supply_env.training import evaluate, train

    recipe = Path(__file__).parents[1] / "training" / "hyperparams" / "ppo_set.yml"
    args = ["--hyperparams", str(recipe), "--scenario", "paper2", "--total-timesteps", "640", "--n-envs", "2"]
    args += ["--n-steps", "16", "--batch-size", "160", "--n-epochs", "2", "--eval-freq", "0"]
    args += ["--checkpoint-freq", "0", "--progress-bar", "false", "--tensorboard", "false"]
    assert train.main([*args, "--out-dir", str(tmp_path), "--run-name", "set"]) == 0
    model = tmp_path / "set" / "model.zip"
    meta = json.loads(model.with_suffix(".json").read_text())
    assert (
        meta["config"]["policy_arch"] == "set"
        and meta["policy"]["features_extractor"]["kwargs"]["num_demand_slots"] == 4
    )
    for scenario in ("paper2", "paper1"):
        out = tmp_path / f"eval_{scenario}"
        common = ["--policies", str(model), "--scenario", scenario, "--episodes", "2", "--max-cycles", "5"]
        assert evaluate.main([*common, "--progress-bar", "false", "--out-dir", str(out)]) == 0
        assert "ppo:model" in (out / "results.md").read_text()
