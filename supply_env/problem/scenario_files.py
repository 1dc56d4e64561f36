"""Scenario files: a `Scenario` as YAML or JSON (the format is docs/scenario_files.md).

A file holds the mapping of `Scenario.to_dict` and is read with `Scenario.from_dict`, so a bad
field fails with the constructor's own message, prefixed by the file's path; a file written by
`save_scenario` reads back to the same scenario bit for bit. YAML needs PyYAML (the ``dev`` and
``train`` extras); JSON needs nothing.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from supply_env.problem.scenario import Scenario
from supply_env.utils.files import load_json_bounded, load_yaml_bounded, yaml_module

__all__ = ["SUFFIXES", "is_scenario_file", "read_scenario_data", "load_scenario", "save_scenario", "draws_positions"]

#: File name endings of scenario files.
SUFFIXES = (".yaml", ".yml", ".json")


def is_scenario_file(value: Any) -> bool:
    """Whether ``value`` is a path (str or os.PathLike) ending in one of `SUFFIXES`."""
    return isinstance(value, (str, os.PathLike)) and Path(value).suffix.lower() in SUFFIXES


def read_scenario_data(path: str | os.PathLike) -> dict[str, Any]:
    """The raw mapping of a scenario file (before `Scenario.from_dict`), read within the limits
    of `supply_env.utils.files.load_yaml_bounded` (size, no YAML aliases, depth, node count)."""
    if not is_scenario_file(path):
        raise ValueError(f"scenario file must end in one of {SUFFIXES}, got {str(path)!r}")
    path = Path(path)
    if path.suffix.lower() == ".json":
        data = load_json_bounded(path, what="scenario file")
    else:
        data = load_yaml_bounded(path, what="scenario file")
    if not isinstance(data, Mapping):
        raise ValueError(f"{path}: a scenario file holds a mapping of field -> value, got {type(data).__name__}")
    return dict(data)


def draws_positions(data: Mapping[str, Any]) -> bool:
    """Whether the file's start positions are a random-draw spec without its own seed (so every
    episode draws new ones)."""
    positions = data.get("positions")
    return isinstance(positions, Mapping) and positions.get("seed") is None


def load_scenario(path: str | os.PathLike, rng: np.random.Generator | None = None) -> Scenario:
    """The `Scenario` of a YAML or JSON file; ``rng`` draws random start positions if the file
    asks for them without a seed. Errors name the file, the field and the value."""
    data = read_scenario_data(path)
    try:
        return Scenario.from_dict(data, rng=rng)
    except (TypeError, ValueError) as error:
        raise type(error)(f"{path}: {error}") from error


def save_scenario(scenario: Scenario, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
    """Write ``scenario`` (its `Scenario.to_dict`) as YAML or JSON, chosen by the file ending.

    An existing file is kept unless ``overwrite`` (then ``FileExistsError``).
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a supply_env.Scenario, got {type(scenario).__name__}")
    if not is_scenario_file(path):
        raise ValueError(f"scenario file must end in one of {SUFFIXES}, got {str(path)!r}")
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"scenario file {str(path)!r} exists; pass overwrite=True to replace it")
    data = scenario.to_dict()
    if path.suffix.lower() == ".json":
        text = json.dumps(data, indent=2) + "\n"
    else:  # lists of numbers in flow style: one row per line
        text = yaml_module().safe_dump(data, sort_keys=False, default_flow_style=None)
    path.write_text(text)
    return path
