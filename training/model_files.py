"""Loading saved SB3 models: digests checked first, and no unpickling where arrays serve.

A model ``.zip``, a ``.vecnormalize.pkl`` and a ``.state.pkl`` are pickles: loading one runs
whatever code its author put in it (docs/reliability.md). `load_model` reads instead, where the
metadata allows, the statistics from ``.vecnormalize.npz`` (``np.load(allow_pickle=False)``) and
the weights from the zip's ``policy.pth`` (``torch.load(weights_only=True)``) into a network
built from the ``"policy"`` entry of the ``.json``. Either way every file the ``.json`` lists in
``"files_sha256"`` is checked first; a mismatch, a missing file or one that cannot be parsed is
refused with one line naming the file.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from supply_env.utils.files import InputLimitError, load_json_bounded

from .config import ConfigError

DIGESTS_KEY = "files_sha256"
"""The metadata entry mapping a file suffix (``".zip"``, ...) to that file's sha256 hex digest."""

POLICY_KEY = "policy"
"""The metadata entry describing the network (`policy_spec`), for loading without pickle."""

VECNORM_ARRAYS_SUFFIX = ".vecnormalize.npz"
VECNORM_PICKLE_SUFFIX = ".vecnormalize.pkl"
WEIGHTS_MEMBER = "policy.pth"

_POLICY_CLASSES = ("ActorCriticPolicy", "ResidualActorCriticPolicy")
"""The policy classes a ``"policy"`` entry may name (SB3's, and `training.residual_policy`'s)."""
_ACTIVATIONS = ("Tanh", "ReLU", "ELU", "LeakyReLU", "SiLU", "GELU")
_SCALARS = ("clip_obs", "clip_reward", "epsilon", "gamma")
_FLAGS = ("norm_obs", "norm_reward")


class ModelFileError(ConfigError):
    """A model file that is missing, does not match its recorded digest, or cannot be parsed."""


def sha256_file(path: str | Path) -> str:
    """The sha256 hex digest of the file at ``path``."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def read_metadata(stem: Path) -> dict[str, Any]:
    """``<stem>.json`` as a dict ({} if there is none)."""
    path = Path(str(stem) + ".json")
    if not path.is_file():
        return {}
    try:  # bounded like every input document (size, depth, values)
        meta = load_json_bounded(path, what="model metadata")
    except InputLimitError as error:
        raise ModelFileError(f"model metadata {str(path)!r}: {error}") from None
    if not isinstance(meta, dict):
        raise ModelFileError(f"model metadata {str(path)!r} must hold a JSON object, got {type(meta).__name__}")
    return meta


def check_digests(stem: Path, meta: dict[str, Any]) -> None:
    """Every file ``meta["files_sha256"]`` lists exists beside ``stem`` and matches its digest."""
    digests = meta.get(DIGESTS_KEY) or {}
    if not isinstance(digests, dict):
        raise ModelFileError(f"model metadata {str(stem) + '.json'!r}: {DIGESTS_KEY} must be an object")
    for suffix, digest in digests.items():
        path = Path(str(stem) + str(suffix))
        if not path.is_file():
            raise ModelFileError(f"model file {str(path)!r} is listed in {str(stem) + '.json'!r} but missing")
        if sha256_file(path) != digest:
            raise ModelFileError(
                f"model file {str(path)!r} does not match the sha256 recorded in {str(stem) + '.json'!r} "
                "(changed or truncated); refusing to load it"
            )


def policy_spec(model: Any) -> dict[str, Any]:
    """What `load_model` needs to rebuild ``model``'s network without unpickling: layer sizes,
    activation, observation size and the action box (its dtype decides the actions' dtype)."""
    policy = model.policy
    low, high = np.unique(policy.action_space.low), np.unique(policy.action_space.high)
    if low.size != 1 or high.size != 1:
        raise ValueError("policy_spec supports action boxes with one bound for every entry")
    net_arch = policy.net_arch
    extractor = _extractor_spec(policy)
    spec = extractor | {
        "class": type(policy).__name__,
        "net_arch": {"pi": list(net_arch["pi"]), "vf": list(net_arch["vf"])}
        if isinstance(net_arch, dict)
        else list(net_arch),
        "activation": policy.activation_fn.__name__,
        "observation_dim": int(np.prod(policy.observation_space.shape)),
        "action_dim": int(np.prod(policy.action_space.shape)),
        "action_low": float(low[0]),
        "action_high": float(high[0]),
        "action_dtype": np.dtype(policy.action_space.dtype).name,
    }
    # a residual policy's schedule and gains' noise (absent: none, the files made before them)
    spec |= {name: getattr(policy, name) for name in _RESIDUAL_OPTIONS if getattr(policy, name, 0)}
    return spec


_RESIDUAL_OPTIONS = ("gain_bins", "gain_noise")
"""`training.residual_policy.ResidualActorCriticPolicy`'s options a model file records (when set)."""

_EXTRACTOR_KEY = "features_extractor"


def _extractor_spec(policy: Any) -> dict[str, Any]:
    """``{"features_extractor": {"class", "kwargs"}}`` for a `training.set_policy.SetFeaturesExtractor`,
    {} for SB3's default flattening (the specs of the MLP models stay as they were)."""
    kwargs = policy.features_extractor_kwargs
    name = policy.features_extractor_class.__name__
    if name == "FlattenExtractor" and not kwargs:
        return {}
    if name != "SetFeaturesExtractor":
        raise ValueError(f"policy_spec supports SB3's FlattenExtractor and SetFeaturesExtractor, got {name}")
    return {_EXTRACTOR_KEY: {"class": name, "kwargs": dict(kwargs)}}


def _extractor_arguments(spec: dict[str, Any], where: str) -> dict[str, Any]:
    """The ``features_extractor_class`` / ``_kwargs`` of ``spec``'s `_EXTRACTOR_KEY` entry (none: {})."""
    entry = spec.get(_EXTRACTOR_KEY)
    if entry is None:
        return {}
    from .set_policy import ACTIVATIONS, SetFeaturesExtractor

    where = f"{where}.{_EXTRACTOR_KEY}"
    if not isinstance(entry, dict) or entry.get("class") != "SetFeaturesExtractor":
        raise ModelFileError(f"{where}.class must be 'SetFeaturesExtractor', got {entry!r}")
    kwargs = entry.get("kwargs")
    counts = ("num_resources", "num_demand_slots", "num_neighbours", "embed_dim")
    ok = (
        isinstance(kwargs, dict)
        and set(kwargs) - {"centroid_gain", "step_features"} == {*counts, "presence", "activation"}
        and (
            kwargs.get("centroid_gain") is None
            or type(kwargs["centroid_gain"]) is float
            and kwargs["centroid_gain"] > 0
        )
        and type(kwargs.get("step_features", False)) is bool
        and all(type(kwargs[name]) is int and kwargs[name] >= 0 for name in counts)
        and type(kwargs["presence"]) is bool
        and kwargs["activation"] in ACTIVATIONS
    )
    if not ok or not isinstance(kwargs, dict):
        raise ModelFileError(f"{where}.kwargs is incomplete or malformed, got {kwargs!r}")
    return {"features_extractor_class": SetFeaturesExtractor, "features_extractor_kwargs": dict(kwargs)}


def array_form(model: Any) -> tuple[dict[str, Any] | None, bytes | None]:
    """``(policy_spec, .vecnormalize.npz bytes)`` of a model being saved, each None where the
    array form does not serve (another policy class, Dict observations, no normaliser)."""
    try:
        spec = policy_spec(model) if type(model.policy).__name__ in _POLICY_CLASSES else None
    except (AttributeError, TypeError, ValueError):
        spec = None
    vecnorm = model.get_vec_normalize_env()
    try:
        arrays = None if vecnorm is None else vecnorm_arrays(vecnorm)
    except ValueError:
        arrays = None
    return spec, arrays


def vecnorm_arrays(vecnorm: Any) -> bytes:
    """The ``.vecnormalize.npz`` bytes of a ``VecNormalize``: its statistics and settings."""
    if vecnorm.norm_obs_keys is not None or isinstance(getattr(vecnorm, "obs_rms", None), dict):
        raise ValueError("vecnorm_arrays supports Box observations only")
    arrays: dict[str, np.ndarray] = {}
    if vecnorm.norm_obs:  # SB3 keeps observation statistics only then
        arrays |= {
            "obs_mean": np.asarray(vecnorm.obs_rms.mean),
            "obs_var": np.asarray(vecnorm.obs_rms.var),
            "obs_count": np.asarray(vecnorm.obs_rms.count, dtype=np.float64),
        }
    arrays |= {
        "ret_mean": np.asarray(vecnorm.ret_rms.mean),
        "ret_var": np.asarray(vecnorm.ret_rms.var),
        "ret_count": np.asarray(vecnorm.ret_rms.count, dtype=np.float64),
    }
    arrays |= {name: np.asarray(getattr(vecnorm, name), dtype=np.float64) for name in _SCALARS}
    arrays |= {name: np.asarray(bool(getattr(vecnorm, name))) for name in _FLAGS}
    buffer = io.BytesIO()
    np.savez(buffer, allow_pickle=False, **arrays)
    return buffer.getvalue()


def load_vecnorm_arrays(path: Path) -> Any:
    """A frozen ``VecNormalize`` (no wrapped env; ``normalize_obs`` only) from a ``.npz`` of
    `vecnorm_arrays`, read without pickle; SB3's own ``normalize_obs`` then does the maths."""
    from stable_baselines3.common.running_mean_std import RunningMeanStd
    from stable_baselines3.common.vec_env import VecNormalize

    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
        vecnorm = VecNormalize.__new__(VecNormalize)
        ret_rms = RunningMeanStd(shape=arrays["ret_mean"].shape)
        ret_rms.mean, ret_rms.var, ret_rms.count = arrays["ret_mean"], arrays["ret_var"], float(arrays["ret_count"])
        state: dict[str, Any] = {"ret_rms": ret_rms, "norm_obs_keys": None, "training": False}
        state |= {name: float(arrays[name]) for name in _SCALARS}
        state |= {name: bool(arrays[name]) for name in _FLAGS}
        if state["norm_obs"]:
            obs_rms = RunningMeanStd(shape=arrays["obs_mean"].shape)
            obs_rms.mean, obs_rms.var = arrays["obs_mean"], arrays["obs_var"]
            obs_rms.count = float(arrays["obs_count"])
            state["obs_rms"] = obs_rms
        for name in ("obs_mean", "obs_var", "ret_mean", "ret_var"):
            if name in arrays and arrays[name].dtype.kind != "f":
                raise ValueError(f"{name} must hold floats, got dtype {arrays[name].dtype}")
    except (OSError, ValueError, KeyError, TypeError, zipfile.BadZipFile, EOFError) as error:
        raise ModelFileError(
            f"model file {str(path)!r} is not a valid statistics .npz ({_first_line(error)})"
        ) from None
    for name, value in state.items():  # what VecNormalize.__setstate__ restores, read from arrays
        setattr(vecnorm, name, value)
    vecnorm.venv = None
    return vecnorm


class _WeightsOnlyModel:
    """The part of ``PPO`` evaluation uses (``predict``, ``policy``), around a network whose
    weights came from ``torch.load(weights_only=True)``."""

    def __init__(self, policy: Any):
        self.policy = policy
        # read by the observation-layout checks of evaluate and render, as on a PPO model
        self.observation_space = policy.observation_space
        self.action_space = policy.action_space

    def predict(self, observation: np.ndarray, deterministic: bool = False) -> tuple[np.ndarray, None]:
        """``PPO.predict``: it hands over to the policy's ``predict``."""
        return self.policy.predict(observation, deterministic=deterministic)


def _no_optimiser(parameters: Any, lr: float, **kwargs: Any) -> None:
    """What a loaded policy gets for an optimiser: nothing (it takes no step). Any torch optimiser
    would import ``torch._dynamo`` on construction, seconds before an evaluation's first step."""
    return None


def load_policy_weights(path: Path, spec: dict[str, Any]) -> Any:
    """The network of ``spec`` (`policy_spec`) with the weights of the zip's ``policy.pth``,
    read with ``torch.load(weights_only=True)`` (no code runs); a `_WeightsOnlyModel`."""
    import torch
    from gymnasium import spaces
    from stable_baselines3.common.policies import ActorCriticPolicy

    where = f"model metadata {str(path.with_suffix('.json'))!r}: {POLICY_KEY}"
    if spec.get("class") not in _POLICY_CLASSES:
        raise ModelFileError(f"{where}.class must be one of {_POLICY_CLASSES}, got {spec.get('class')!r}")
    if spec.get("activation") not in _ACTIVATIONS:
        raise ModelFileError(f"{where}.activation must be one of {_ACTIVATIONS}, got {spec.get('activation')!r}")
    try:
        observation_space = spaces.Box(-np.inf, np.inf, (int(spec["observation_dim"]),), np.float32)
        action_space = spaces.Box(
            float(spec["action_low"]),
            float(spec["action_high"]),
            (int(spec["action_dim"]),),
            np.dtype(str(spec["action_dtype"])),  # type: ignore[arg-type]
        )
        net_arch = spec["net_arch"]
    except (KeyError, TypeError, ValueError) as error:
        raise ModelFileError(f"{where} is incomplete or malformed ({_first_line(error)})") from None
    extractor = _extractor_arguments(spec, where)
    try:
        with zipfile.ZipFile(path) as archive:
            raw = archive.read(WEIGHTS_MEMBER)
        state = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except (OSError, KeyError, RuntimeError, EOFError, ValueError, zipfile.BadZipFile) as error:
        raise ModelFileError(
            f"model file {str(path)!r}: cannot read its {WEIGHTS_MEMBER} ({_first_line(error)})"
        ) from None
    policy_class: Any = ActorCriticPolicy
    arguments = dict(extractor)
    options = {name: spec[name] for name in _RESIDUAL_OPTIONS if name in spec}
    if spec["class"] == "ResidualActorCriticPolicy":
        from .residual_policy import ResidualActorCriticPolicy

        policy_class = ResidualActorCriticPolicy
        arguments |= options  # checked and bounded by the constructor (a ValueError below)
    elif options:
        raise ModelFileError(
            f"{where}.gain_bins and gain_noise are for class 'ResidualActorCriticPolicy', not {spec['class']!r}"
        )
    try:
        policy = policy_class(
            observation_space,
            action_space,
            lambda _: 0.0,  # the learning-rate schedule: no optimiser step is taken
            net_arch=net_arch,
            activation_fn=getattr(torch.nn, spec["activation"]),
            optimizer_class=_no_optimiser,  # pyright: ignore[reportArgumentType]
            **arguments,
        )
    except ValueError as error:  # the extractor's layout does not fit observation_dim, a bad option
        raise ModelFileError(f"{where} is inconsistent ({_first_line(error)})") from None
    try:
        policy.load_state_dict(state, strict=True)
    except (RuntimeError, TypeError) as error:
        raise ModelFileError(
            f"model file {str(path)!r}: its {WEIGHTS_MEMBER} does not fit {where} ({_first_line(error)})"
        ) from None
    policy.set_training_mode(False)
    return _WeightsOnlyModel(policy)


def load_model(path: Path) -> tuple[Any, Any, dict[str, Any]]:
    """``(model, vecnorm or None, metadata)`` of the model ``path`` (a ``.zip``), digests checked.

    Without unpickling when the metadata has a `POLICY_KEY` entry and the statistics (if any)
    are in ``.vecnormalize.npz`` form; else through ``PPO.load`` and pickle (code execution:
    the module docstring). Raises `ModelFileError` (one line naming the file) for a file that
    fails its digest or cannot be parsed."""
    stem = path.with_suffix("")
    meta = read_metadata(stem)
    check_digests(stem, meta)
    arrays = Path(str(stem) + VECNORM_ARRAYS_SUFFIX)
    pickled = Path(str(stem) + VECNORM_PICKLE_SUFFIX)
    spec = meta.get(POLICY_KEY)
    if isinstance(spec, dict) and (arrays.is_file() or not pickled.is_file()):
        model = load_policy_weights(path, spec)
        return model, load_vecnorm_arrays(arrays) if arrays.is_file() else None, meta
    return _load_pickled(path), _load_pickled_vecnorm(pickled) if pickled.is_file() else None, meta


def add_array_files(path: Path) -> dict[str, Any]:
    """For a model ``path`` you trust (it is unpickled): write its ``.vecnormalize.npz``, and
    add `POLICY_KEY` and the digests of the model's files to its ``.json``, so that `load_model`
    reads it without pickle from then on. Returns the new metadata."""
    stem = path.with_suffix("")
    meta = read_metadata(stem)
    check_digests(stem, meta)
    pickled = Path(str(stem) + VECNORM_PICKLE_SUFFIX)
    model = _load_pickled(path)
    suffixes = [".zip"]
    if pickled.is_file():
        Path(str(stem) + VECNORM_ARRAYS_SUFFIX).write_bytes(vecnorm_arrays(_load_pickled_vecnorm(pickled)))
        suffixes += [VECNORM_ARRAYS_SUFFIX, VECNORM_PICKLE_SUFFIX]
    meta[POLICY_KEY] = policy_spec(model)
    meta[DIGESTS_KEY] = {suffix: sha256_file(str(stem) + suffix) for suffix in suffixes}
    Path(str(stem) + ".json").write_text(json.dumps(meta, indent=2) + "\n")
    return meta


def _load_pickled(path: Path) -> Any:
    from stable_baselines3 import PPO

    try:
        return PPO.load(str(path), device="cpu")
    except Exception as error:  # whatever a damaged zip or pickle raises, as one line naming the file
        raise ModelFileError(f"model file {str(path)!r} cannot be loaded ({_first_line(error)})") from None


def _load_pickled_vecnorm(path: Path) -> Any:
    import pickle

    try:
        with open(path, "rb") as fh:
            vecnorm = pickle.load(fh)  # SB3's own format (VecNormalize.save pickles itself)
    except Exception as error:  # as in _load_pickled
        raise ModelFileError(f"model file {str(path)!r} cannot be loaded ({_first_line(error)})") from None
    vecnorm.training = False
    return vecnorm


def _first_line(error: BaseException) -> str:
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0]}" if text else type(error).__name__


def learner_actions(model: Any, vecnorm: Any, x: np.ndarray, deterministic: bool = True) -> np.ndarray:
    """The model's actions (n, 2) for stacked observations ``x`` (n, D), normalised by
    ``vecnorm`` (None: as they are); ``deterministic`` takes the Gaussian's mean."""
    x = np.asarray(x, dtype=np.float32)
    if vecnorm is not None:
        x = vecnorm.normalize_obs(x)
    actions, _ = model.predict(x, deterministic=deterministic)
    return actions


def stacked_call(act: Callable[[np.ndarray], Any], observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``act`` on the robots' observations stacked (n, D) float32, its (n, 2) actions as a dict."""
    agents = list(observations)
    if not agents:
        return {}
    actions = np.asarray(act(np.stack([np.asarray(observations[a], dtype=np.float32) for a in agents])))
    return {agent: actions[i] for i, agent in enumerate(agents)}
