"""Where an environment's episodes come from (`resolve_source`), with the largest sizes they can have.

The environments size their spaces from a `ScenarioSource` once, at construction, and call its
``draw`` at every reset. Every piece is picklable (no lambdas), so environments can be copied
into subprocesses.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

from supply_env.problem import scenarios
from supply_env.problem.scenario import Scenario
from supply_env.problem.scenario_files import draws_positions, is_scenario_file, load_scenario, read_scenario_data

__all__ = ["SCENARIO_NAMES", "HELD_OUT_NAMES", "ScenarioSource", "resolve_source"]

#: Names accepted by the environments' ``scenario=`` argument.
SCENARIO_NAMES = ("paper1", "paper2", "mixed", "mixed-wide", "mixed-papers", "hardware1", "hardware2")

#: Also accepted: the held-out variants of ``mixed`` (`scenarios.mixed_held_out`), for evaluation.
HELD_OUT_NAMES = tuple(scenarios.MIXED_HELD_OUT)

_NAMES = SCENARIO_NAMES + HELD_OUT_NAMES  # every name `resolve_source` takes

# The families padded to `mixed`'s largest team and demand count.
_MIXED_DRAWS = {"mixed": scenarios.mixed, "mixed-wide": scenarios.mixed_wide, "mixed-papers": scenarios.mixed_papers}


@dataclass(frozen=True)
class ScenarioSource:
    """How an episode's scenario is obtained, and the largest sizes it can have."""

    label: str
    draw: Callable[[np.random.Generator], Scenario]
    max_robots: int
    max_demands: int
    num_resources: int


@dataclass(frozen=True)
class _FixedDraw:
    """The same scenario every episode."""

    scenario: Scenario

    def __call__(self, rng: np.random.Generator) -> Scenario:
        return self.scenario


def _file_source(path: str | os.PathLike) -> ScenarioSource:
    label = Path(path).stem
    data = read_scenario_data(path)
    if not draws_positions(data):
        return _sized_like(load_scenario(path), label)
    probe = load_scenario(path, rng=np.random.default_rng(0))  # validates; the sizes are fixed per file
    return _sized_like(probe, label, functools.partial(Scenario.from_dict, data))  # new starts per reset


def _named_source(name: str) -> ScenarioSource:
    if name in ("paper1", "paper2"):
        which = int(name[-1])
        return ScenarioSource(
            label=name,
            draw=functools.partial(scenarios.paper, which),
            max_robots=scenarios.PAPER_MAX_ROBOTS[which],
            max_demands=scenarios.PAPER_MAX_DEMANDS[which],
            num_resources=scenarios.paper(which, seed=0).num_resources,  # one draw, to read K (fixed)
        )
    if name in _MIXED_DRAWS:
        draw = _MIXED_DRAWS[name]
        return ScenarioSource(name, draw, scenarios.MIXED_MAX_ROBOTS, scenarios.MIXED_MAX_DEMANDS, 2)
    if name in HELD_OUT_NAMES:
        draw = functools.partial(scenarios.mixed_held_out, name)
        return ScenarioSource(name, draw, *scenarios.MIXED_HELD_OUT[name], 2)
    return _sized_like(scenarios.hardware(int(name[-1])), name)


def _sized_like(probe: Scenario, label: str, draw: Callable[..., Scenario] | None = None) -> ScenarioSource:
    """A source whose every draw has ``probe``'s sizes (by default: ``probe`` every episode)."""
    draw = _FixedDraw(probe) if draw is None else draw
    return ScenarioSource(label, draw, probe.num_robots, probe.num_demands, probe.num_resources)


def resolve_source(scenario: Any) -> ScenarioSource:
    """The `ScenarioSource` of an environment's ``scenario=`` argument (a name of
    `SCENARIO_NAMES` or `HELD_OUT_NAMES`, the path of a ``.yaml``/``.yml``/``.json`` scenario file, a `Scenario`, or
    a callable ``rng -> Scenario``)."""
    if is_scenario_file(scenario):
        return _file_source(scenario)
    if isinstance(scenario, str):
        if scenario not in _NAMES:
            raise ValueError(
                f"scenario must be one of {_NAMES}, a scenario file (.yaml, .yml, .json), a Scenario "
                f"or a callable rng -> Scenario, got {scenario!r}"
            )
        return _named_source(scenario)
    if isinstance(scenario, Scenario):
        return _sized_like(scenario, scenario.name or "custom")
    if callable(scenario):
        # Only the sizes are read from this probe draw (a fixed seed, so construction stays
        # deterministic); every episode draws from the reset seed's generator.
        probe = scenario(np.random.default_rng(0))
        if not isinstance(probe, Scenario):
            raise TypeError(f"scenario callable must return a Scenario, got {type(probe).__name__}")
        return _sized_like(probe, getattr(scenario, "__name__", "callable"), cast(Callable[..., Scenario], scenario))
    raise TypeError(f"scenario must be one of {_NAMES}, a Scenario or a callable rng -> Scenario, got {scenario!r}")
