"""Every TrainConfig field is honoured or refused by each training backend (issue 22).

Each backend declares the fields it acts on (``HONOURED``) and the fields it has no counterpart
for (``UNSUPPORTED``: the one value that means "not done"); fields that act only together with
another one (`runs.DEPENDENT_FIELDS`) go with it. A field in none of these, such as a new one
that no backend declares, fails here: setting it would otherwise be silently ignored. Needs
neither SB3 nor ray (the backends import them inside their functions).
"""

from __future__ import annotations

import dataclasses
import importlib
from pathlib import Path
from typing import Any

import pytest
from supply_env.training import runs
from supply_env.training.config import ConfigError, TrainConfig, load_hyperparams, validate_train

BACKENDS = ("sb3", "rllib")
FIELDS = [f.name for f in dataclasses.fields(TrainConfig)]
SCRATCH = Path(__file__).parents[1] / "training" / "hyperparams" / "ppo_scratch.yml"


def backend(name: str) -> Any:
    return importlib.import_module(f"supply_env.training.{name}_backend")


def other_value(value: Any) -> Any:
    """A value different from ``value`` of a like kind (the check compares, it does not coerce)."""
    if isinstance(value, bool):
        return not value
    if value is None:
        return "set"
    if isinstance(value, (int, float)):
        return value + 1
    if isinstance(value, str):
        return value + "_other"
    if isinstance(value, list):
        return [*value, 1]
    if isinstance(value, dict):
        return {**value, "other": 1}
    raise TypeError(f"no other value for {value!r}")


def accepted(module: Any) -> TrainConfig:
    """The defaults with every unsupported field at the value the backend accepts."""
    return dataclasses.replace(TrainConfig(), **{name: value for name, (value, _) in module.UNSUPPORTED.items()})


def handled(module: Any, name: str) -> bool:
    """``name`` is honoured, or refused when set (directly, or through the field it depends on)."""
    if name in module.HONOURED:
        return True
    if name in module.UNSUPPORTED:
        cfg = dataclasses.replace(accepted(module), **{name: other_value(module.UNSUPPORTED[name][0])})
        with pytest.raises(ConfigError) as error:
            module.check_config(cfg)
        message = str(error.value)
        assert "\n" not in message and message.startswith(f"TrainConfig.{name}="), message
        return True
    return name in runs.DEPENDENT_FIELDS and handled(module, runs.DEPENDENT_FIELDS[name])


@pytest.mark.parametrize("name", BACKENDS)
def test_the_declarations_name_real_fields_once(name):
    module = backend(name)
    assert module.HONOURED <= set(FIELDS) and set(module.UNSUPPORTED) <= set(FIELDS)
    assert not module.HONOURED & set(module.UNSUPPORTED)
    module.check_config(accepted(module))  # the accepted values are accepted


@pytest.mark.parametrize("field", FIELDS)
@pytest.mark.parametrize("name", BACKENDS)
def test_every_field_is_honoured_or_refused(name, field):
    assert handled(backend(name), field), f"the {name} backend neither honours nor refuses TrainConfig.{field}"


def test_sb3_defaults_are_accepted():
    backend("sb3").check_config(TrainConfig())


def test_rllib_trains_ppo_scratch_with_its_centroid_feature():
    """ppo_scratch.yml on RLlib: the env runners' env has the feature (2 more entries), the SB3 path's env."""
    from supply_env.training.envs import ENV_ARGUMENTS, make_parallel_env
    from supply_env.training.rllib_backend import check_config, env_config

    values = load_hyperparams("paper1", str(SCRATCH)) | {"backend": "rllib"}
    cfg = validate_train(TrainConfig(**values))
    assert cfg.obs_features == "centroid"
    with pytest.raises(ConfigError, match=r"^TrainConfig\.normalize_obs=True is not used by the rllib backend"):
        check_config(cfg)  # the recipe's VecNormalize has no RLlib counterpart: refused, not dropped
    cfg = dataclasses.replace(cfg, normalize_obs=False, normalize_reward=False)
    check_config(cfg)
    config = env_config(cfg)
    assert config["obs_features"] == "centroid" and config["reward"] == "difference"
    featured = make_parallel_env(**{key: config[key] for key in ENV_ARGUMENTS})
    plain = make_parallel_env(**{key: config[key] for key in ENV_ARGUMENTS} | {"obs_features": "none"})
    agent = featured.possible_agents[0]
    assert featured.observation_space(agent).shape[0] == plain.observation_space(agent).shape[0] + 2


def _strings(value: Any) -> list[str]:
    if isinstance(value, dict):
        return [s for v in value.values() for s in _strings(v)]
    if isinstance(value, list):
        return [s for v in value for s in _strings(v)]
    return [value] if isinstance(value, str) else []


def test_committed_model_metadata_names_no_machine_path():
    import json

    models = sorted((Path(__file__).parents[1] / "training" / "models").glob("*.json"))
    assert models
    for path in models:
        absolute = [s for s in _strings(json.loads(path.read_text())) if Path(s).is_absolute()]
        assert not absolute, f"{path.name}: {absolute}"


def test_the_saver_records_paths_relative_to_the_repository_or_none(tmp_path):
    inside = runs.REPOSITORY / "runs" / "x"
    cfg = TrainConfig(out_dir=str(inside), hyperparams=str(SCRATCH), init_from=str(tmp_path / "model.zip"))
    meta = runs.model_metadata(cfg, 10, [0, 1])
    assert meta["config"]["out_dir"] == "runs/x"
    assert meta["config"]["hyperparams"] == "training/hyperparams/ppo_scratch.yml"
    assert meta["config"]["init_from"] is None  # outside the repository
    assert not [s for s in _strings(meta) if Path(s).is_absolute()]


@pytest.mark.parametrize("name", BACKENDS)
def test_the_backends_are_peers(name):
    """Neither backend imports the other or train.py (which dispatches to them), anywhere in the module."""
    import ast

    tree = ast.parse(Path(backend(name).__file__).read_text())
    imported = {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.level == 1}
    others = {f"{other}_backend" for other in BACKENDS if other != name}
    assert not imported & (others | {"train"}), imported
