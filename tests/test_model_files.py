"""Model files: digests checked on load, and the committed models read without unpickling."""

from __future__ import annotations

import json
import pickle
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from supply_env.training import model_files  # noqa: E402
from supply_env.training.evaluate import NAMED_MODELS, ModelPolicy, default_model_path  # noqa: E402

COMMITTED = sorted(set(NAMED_MODELS.values()))


def _normalises_observations(name: str) -> bool:
    """Whether a committed model keeps observation statistics (the set models scale their inputs)."""
    stem = default_model_path(next(k for k, v in NAMED_MODELS.items() if v == name)).with_suffix("")
    with np.load(str(stem) + model_files.VECNORM_ARRAYS_SUFFIX) as arrays:
        return "obs_mean" in arrays.files


#: The committed models with observation statistics.
NORMALISED = [name for name in COMMITTED if _normalises_observations(name)]


def _copy_model(name: str, folder: Path) -> Path:
    source = default_model_path(next(k for k, v in NAMED_MODELS.items() if v == name)).with_suffix("")
    for file in source.parent.glob(source.name + ".*"):
        shutil.copy(file, folder / file.name)
    return folder / name


def _observations(vecnorm, count: int, seed: int, size: int) -> np.ndarray:
    """Observations around the training statistics, some far enough out to be clipped; of order
    one for a model without observation statistics."""
    rng = np.random.default_rng(seed)
    if vecnorm.norm_obs:
        mean, std = vecnorm.obs_rms.mean, np.sqrt(vecnorm.obs_rms.var)
    else:
        mean, std = np.zeros(size), np.full(size, 0.25)
    return (mean + std * rng.normal(0.0, 4.0, (count, mean.size))).astype(np.float32)


@pytest.mark.parametrize("name", COMMITTED)
def test_committed_model_loads_without_unpickling(name, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("pickle used")

    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(pickle, "loads", refuse)
    monkeypatch.setattr("stable_baselines3.PPO.load", refuse)
    policy = ModelPolicy(default_model_path(next(k for k, v in NAMED_MODELS.items() if v == name)))
    assert isinstance(policy.model, model_files._WeightsOnlyModel)
    assert policy.vecnorm is not None and not policy.vecnorm.training


@pytest.mark.parametrize("name", COMMITTED)
def test_array_path_acts_bit_identically_to_the_pickle_path(name):
    from stable_baselines3 import PPO
    from supply_env.training.model_files import learner_actions

    path = default_model_path(next(k for k, v in NAMED_MODELS.items() if v == name))
    safe = ModelPolicy(path)
    pickled_model = PPO.load(str(path), device="cpu")
    with open(path.with_suffix(".vecnormalize.pkl"), "rb") as fh:
        pickled_vecnorm = pickle.load(fh)
    pickled_vecnorm.training = False
    assert safe.vecnorm.norm_obs == pickled_vecnorm.norm_obs
    if pickled_vecnorm.norm_obs:
        for key in ("mean", "var"):
            assert np.array_equal(getattr(safe.vecnorm.obs_rms, key), getattr(pickled_vecnorm.obs_rms, key))
        assert safe.vecnorm.obs_rms.count == pickled_vecnorm.obs_rms.count
    assert (safe.vecnorm.clip_obs, safe.vecnorm.epsilon) == (pickled_vecnorm.clip_obs, pickled_vecnorm.epsilon)
    x = _observations(pickled_vecnorm, 257, seed=0, size=pickled_model.observation_space.shape[0])
    expected = learner_actions(pickled_model, pickled_vecnorm, x)
    got = safe.act(x)
    assert got.dtype == expected.dtype and got.shape == expected.shape == (257, 2)
    assert np.array_equal(got, expected)  # bit for bit
    # one robot too (torch's matmul may round differently for another batch size, on both paths)
    assert np.array_equal(safe.act(x[:1]), learner_actions(pickled_model, pickled_vecnorm, x[:1]))


def _first_line_error(excinfo) -> str:
    message = str(excinfo.value)
    assert "\n" not in message
    return message


@pytest.mark.parametrize("suffix", [".zip", ".vecnormalize.npz"])
def test_a_changed_file_is_refused_naming_it(tmp_path, suffix):
    path = _copy_model(NORMALISED[0], tmp_path)
    target = path.with_suffix("").with_name(path.stem + suffix)
    data = bytearray(target.read_bytes())
    data[len(data) // 2] ^= 0x01  # one bit
    target.write_bytes(bytes(data))
    with pytest.raises(model_files.ModelFileError) as excinfo:
        ModelPolicy(path)
    message = _first_line_error(excinfo)
    assert str(target) in message and "sha256" in message


def test_a_truncated_file_is_refused_naming_it(tmp_path):
    path = _copy_model(NORMALISED[0], tmp_path)
    path.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(model_files.ModelFileError) as excinfo:
        ModelPolicy(path)
    assert str(path) in _first_line_error(excinfo)


def test_a_truncated_file_without_digests_is_refused_in_one_line(tmp_path):
    """No metadata: the pickle path, whose damage still reads as one line naming the file."""
    path = _copy_model(NORMALISED[0], tmp_path)
    path.with_suffix(".json").unlink()
    path.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(model_files.ModelFileError) as excinfo:
        ModelPolicy(path)
    assert str(path) in _first_line_error(excinfo)


def test_bad_arrays_without_digests_are_refused_in_one_line(tmp_path):
    path = _copy_model(NORMALISED[0], tmp_path)
    meta = json.loads(path.with_suffix(".json").read_text())
    del meta[model_files.DIGESTS_KEY]
    path.with_suffix(".json").write_text(json.dumps(meta))
    arrays = path.with_suffix("").with_name(path.stem + model_files.VECNORM_ARRAYS_SUFFIX)
    arrays.write_bytes(arrays.read_bytes()[:200])
    with pytest.raises(model_files.ModelFileError) as excinfo:
        ModelPolicy(path)
    assert str(arrays) in _first_line_error(excinfo)


def test_a_pickle_inside_the_arrays_is_not_run(tmp_path):
    """An object array (pickled) in the .npz is refused by allow_pickle=False, not unpickled."""
    path = _copy_model(NORMALISED[0], tmp_path)
    meta = json.loads(path.with_suffix(".json").read_text())
    del meta[model_files.DIGESTS_KEY]
    path.with_suffix(".json").write_text(json.dumps(meta))
    arrays = path.with_suffix("").with_name(path.stem + model_files.VECNORM_ARRAYS_SUFFIX)
    with np.load(arrays) as data:
        content = {k: data[k] for k in data.files}
    content["obs_mean"] = np.array([_Boom(tmp_path / "boom")], dtype=object)
    np.savez(arrays, **content)
    with pytest.raises(model_files.ModelFileError) as excinfo:
        ModelPolicy(path)
    assert str(arrays) in _first_line_error(excinfo)
    assert not (tmp_path / "boom").exists()


class _Boom:
    """Unpickling it creates the file ``target``: the sign that code ran."""

    def __init__(self, target: Path):
        self.target = target

    def __reduce__(self):
        return (Path.touch, (self.target,))


def test_add_array_files_round_trip(tmp_path):
    """A pickled-only model (as SB3 saves it) converted by add_array_files loads without pickle."""
    path = _copy_model(NORMALISED[0], tmp_path)
    arrays = path.with_suffix("").with_name(path.stem + model_files.VECNORM_ARRAYS_SUFFIX)
    arrays.unlink()
    meta = json.loads(path.with_suffix(".json").read_text())
    del meta[model_files.DIGESTS_KEY], meta[model_files.POLICY_KEY]
    path.with_suffix(".json").write_text(json.dumps(meta))
    before = ModelPolicy(path)
    assert not isinstance(before.model, model_files._WeightsOnlyModel)
    model_files.add_array_files(path)
    after = ModelPolicy(path)
    assert isinstance(after.model, model_files._WeightsOnlyModel)
    x = _observations(before.vecnorm, 64, seed=1, size=before.model.observation_space.shape[0])
    assert np.array_equal(after.act(x), before.act(x))


def test_the_projects_saves_load_without_pickle_and_act_alike(tmp_path, monkeypatch):
    """save_checkpoint (every model and checkpoint a training writes) records the network and
    the .npz statistics, so its files load on the array path, acting as the pickle path does."""
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
    from supply_env.training import checkpoints

    venv = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]))
    venv.obs_rms.mean, venv.obs_rms.var = np.array([0.1, -0.2, 0.3]), np.array([0.5, 2.0, 9.0])
    model = PPO("MlpPolicy", venv, policy_kwargs={"net_arch": [16, 8]}, seed=0, device="cpu")
    stem = tmp_path / "model"
    checkpoints.save_checkpoint(model, stem, {"algo": "ppo"}, None)
    meta = json.loads((tmp_path / "model.json").read_text())
    assert set(meta[model_files.DIGESTS_KEY]) == {".zip", ".vecnormalize.pkl", ".vecnormalize.npz"}
    assert meta[model_files.POLICY_KEY]["net_arch"] == [16, 8]
    safe = ModelPolicy(tmp_path / "model.zip")
    assert isinstance(safe.model, model_files._WeightsOnlyModel)
    x = np.random.default_rng(2).normal(0.0, 3.0, (33, 3)).astype(np.float32)
    from supply_env.training.model_files import learner_actions

    venv.training = False
    assert np.array_equal(safe.act(x), learner_actions(model, venv, x))
    # the pickle path on the same files (no policy entry) agrees too
    del meta[model_files.POLICY_KEY]
    (tmp_path / "model.json").write_text(json.dumps(meta))
    assert np.array_equal(ModelPolicy(tmp_path / "model.zip").act(x), safe.act(x))


def test_the_cli_refuses_a_changed_model_in_one_line_with_exit_code_2(tmp_path):
    import subprocess

    path = _copy_model(NORMALISED[0], tmp_path)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    command = [
        sys.executable,
        "-m",
        "supply_env.cli",
        "evaluate",
        "--policies",
        str(path),
        "--episodes",
        "1",
        "--progress-bar",
        "false",
    ]
    run = subprocess.run([*command, "--out-dir", str(tmp_path / "out")], capture_output=True, text=True)
    assert run.returncode == 2
    # on a cold numba cache the console script says first that it will compile (docs/performance.md)
    lines = [line for line in run.stderr.strip().splitlines() if not line.startswith("supply_env: compiling")]
    assert len(lines) == 1 and str(path) in lines[0] and "sha256" in lines[0]
