"""The environment's settings, validated once: what the engine and its views share.

`EnvSettings` turns the keyword arguments of the ParallelEnv and the vector env into checked
values and the fixed-roster layouts; neither env reads the other's internals.
"""

from __future__ import annotations

import difflib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, TypedDict

import numpy as np

from supply_env.control.delivery import Delivery, as_delivery
from supply_env.envs.layouts import FLOAT32_MAX, ObservationLayout, StateLayout
from supply_env.envs.rewards import REWARD_TRANSFORMS
from supply_env.maths.coverage import TIME_MODES
from supply_env.problem.scenario import Scenario
from supply_env.problem.sources import ScenarioSource, resolve_source
from supply_env.utils.validation import (
    boolean,
    is_number,
    one_of,
    optional_positive_number,
    positive_int,
)

__all__ = [
    "EnvSettings",
    "EnvOptions",
    "EnvKwargs",
    "ParallelEnvKwargs",
    "ENV_KWARGS",
    "ENV_TAU",
    "DEFAULT_NUM_NEIGHBOURS",
    "RESET_OPTIONS",
    "reset_scenario",
    "parse_reward",
]

#: Quadrature accuracy the environment uses by default (``evaluate``'s ``tau``; larger is
#: coarser and faster). Coarser than `supply_env.maths.quadrature.EVALUATE_TAU` (12): the QP
#: controller's velocities stay within 1e-5 v_max of a tight evaluation along the paper's
#: trajectories and every robot's cost within 1e-4 relative (docs/accuracy.md;
#: ``tests/test_env.py::test_default_tau_reward_accuracy``).
ENV_TAU = 24.0

#: Nearest robots in each observation by default: the mean number of Voronoi neighbours of a
#: planar point set is 6, so this covers a typical cell's neighbourhood.
DEFAULT_NUM_NEIGHBOURS = 6

#: Keys of ``reset(options=...)`` the environment reads.
RESET_OPTIONS = ("scenario",)


def reset_scenario(options: Mapping[str, Any] | None) -> Scenario | None:
    """The ``options["scenario"]`` of a reset (None without). Near-misses of a supported key are
    typos (``ValueError``); other keys belong to other layers sharing the options dict."""
    options = dict(options) if options else {}
    scenario = options.pop("scenario", None)
    for key in options:
        close = difflib.get_close_matches(key.lower(), RESET_OPTIONS, n=1, cutoff=0.75) if isinstance(key, str) else []
        if close:
            raise ValueError(f"reset() got options key {key!r}; did you mean {close[0]!r}? supported: {RESET_OPTIONS}")
    if scenario is not None and not isinstance(scenario, Scenario):
        raise TypeError(f"options['scenario'] must be a Scenario, got {type(scenario).__name__}")
    return scenario


def parse_reward(reward: Any) -> float:
    """The weight of the individual cost in the reward (MPE's local_ratio)."""
    if isinstance(reward, str):
        if reward == "individual":
            return 1.0
        if reward == "team":
            return 0.0
        raise ValueError(f"reward must be 'individual', 'team' or a float in [0, 1], got {reward!r}")
    if not is_number(reward):
        raise TypeError(f"reward must be 'individual', 'team' or a float in [0, 1], got {reward!r}")
    if not 0.0 <= float(reward) <= 1.0:
        raise ValueError(f"reward as a blend weight must lie in [0, 1], got {reward!r}")
    return float(reward)


class EnvOptions(TypedDict, total=False):
    """The environment's keyword arguments besides ``scenario``, typed once (PEP 692: the envs take
    ``**kwargs: Unpack[...]``); meanings in `supply_env.envs.parallel.SupplyCoverageParallelEnv`,
    defaults in `EnvSettings.create`."""

    max_cycles: int | None
    reward: str | float
    reward_transform: str
    num_neighbours: int
    tau: float | None
    time_mode: str
    terminate_below_cost: float | None
    max_robots: int | None
    max_demands: int | None
    delivery: Delivery | Mapping | bool | None
    comm_radius: float | None
    demand_slots: int | None
    hidden_capacity: bool
    step_features: bool


class EnvKwargs(EnvOptions, total=False):
    """`EnvOptions` and ``scenario``: the keywords of `EnvSettings.create` and the vector env."""

    scenario: str | Scenario | Callable[[np.random.Generator], Scenario]


class ParallelEnvKwargs(EnvKwargs, total=False):
    """`EnvKwargs` and the view's own ``roster`` and ``render_mode``: the ParallelEnv's keywords."""

    roster: str
    render_mode: str | None


#: The keywords of `EnvKwargs`, ``scenario`` first (the order error messages list them in).
ENV_KWARGS = ("scenario", *EnvOptions.__annotations__)


@dataclass(frozen=True, eq=False)
class EnvSettings:
    """Validated environment arguments (see `supply_env.envs.parallel.SupplyCoverageParallelEnv`).

    ``local_ratio`` is the individual cost's weight in the reward; ``observation_layout`` is
    the fixed roster's (with the presence flag). ``max_demands`` pads the engine's arrays,
    ``demand_slots`` (the observation's demand slots) may be smaller or larger: with fewer
    slots than ``max_demands`` each robot's slots hold its nearest demands
    (`supply_env.envs.layouts.build_observations_batch`).
    """

    source: ScenarioSource
    max_cycles: int | None
    reward: str | float
    local_ratio: float
    reward_transform: str
    num_neighbours: int
    tau: float | None
    time_mode: str
    terminate_below_cost: float | None
    delivery: Delivery | None
    max_robots: int
    max_demands: int
    comm_radius: float | None
    demand_slots: int
    hidden_capacity: bool
    step_features: bool
    observation_layout: ObservationLayout
    state_layout: StateLayout

    @classmethod
    def create(
        cls,
        *,
        scenario: str | Scenario | Callable[[np.random.Generator], Scenario] = "paper1",
        max_cycles: int | None = 500,
        reward: str | float = "individual",
        reward_transform: str = "none",
        num_neighbours: int = DEFAULT_NUM_NEIGHBOURS,
        tau: float | None = ENV_TAU,
        time_mode: str = "paper",
        terminate_below_cost: float | None = None,
        max_robots: int | None = None,
        max_demands: int | None = None,
        delivery: Delivery | Mapping | bool | None = None,
        comm_radius: float | None = None,
        demand_slots: int | None = None,
        hidden_capacity: bool = False,
        step_features: bool = False,
    ) -> EnvSettings:
        """Check every argument (a one-line error naming it) and derive the layouts."""
        source = resolve_source(scenario)
        max_cycles = positive_int("max_cycles", max_cycles, allow_none=True)
        local_ratio = parse_reward(reward)
        reward_transform = one_of("reward_transform", reward_transform, REWARD_TRANSFORMS)
        num_neighbours = positive_int("num_neighbours", num_neighbours, minimum=0)
        tau = optional_positive_number("tau", tau)
        time_mode = one_of("time_mode", time_mode, TIME_MODES)
        terminate_below_cost = optional_positive_number("terminate_below_cost", terminate_below_cost, or_zero=True)
        parsed_delivery = as_delivery(delivery)
        robots = positive_int("max_robots", max_robots, allow_none=True) or source.max_robots
        demands = positive_int("max_demands", max_demands, allow_none=True) or source.max_demands
        if robots < source.max_robots:
            raise ValueError(f"max_robots must be >= {source.max_robots} (the scenario's largest team), got {robots}")
        if demands < source.max_demands:
            raise ValueError(f"max_demands must be >= {source.max_demands} (the scenario's largest M), got {demands}")
        assert num_neighbours is not None  # (not allow_none)
        comm_radius = optional_positive_number("comm_radius", comm_radius)
        slots = positive_int("demand_slots", demand_slots, allow_none=True) or demands
        hidden = boolean("hidden_capacity", hidden_capacity)
        steps = boolean("step_features", step_features)
        return cls(
            source=source,
            max_cycles=max_cycles,
            reward=reward,
            local_ratio=local_ratio,
            reward_transform=reward_transform,
            num_neighbours=num_neighbours,
            tau=tau,
            time_mode=time_mode,
            terminate_below_cost=terminate_below_cost,
            delivery=parsed_delivery,
            max_robots=robots,
            max_demands=demands,
            comm_radius=comm_radius,
            demand_slots=slots,
            hidden_capacity=hidden,
            step_features=steps,
            observation_layout=ObservationLayout(
                source.num_resources, slots, num_neighbours, presence=True, step_features=steps
            ),
            state_layout=StateLayout(source.num_resources, robots, demands),
        )

    def check_fits(self, scenario: Scenario) -> None:
        """Raise ``ValueError`` if ``scenario`` does not fit the padding and the spaces."""
        lay = self.observation_layout
        for name, count, padding in (
            ("robots", scenario.num_robots, self.max_robots),
            ("demands", scenario.num_demands, self.max_demands),
        ):
            if count > padding:
                raise ValueError(f"scenario has {count} {name} but the env is padded for {padding}; pass max_{name}")
        if scenario.num_resources != lay.num_resources:
            raise ValueError(
                f"scenario has {scenario.num_resources} resource types but the env's spaces were built for {lay.num_resources}"
            )
        for name in ("supplies", "demands"):  # observed raw, as float32: beyond its range they read inf
            largest = float(np.max(getattr(scenario, name)))
            if largest > FLOAT32_MAX:
                raise ValueError(
                    f"scenario {name} reach {largest!r}, beyond float32's range ({FLOAT32_MAX:.3g}) of the observations"
                )

    def draw(self, rng: np.random.Generator) -> Scenario:
        """The next episode's scenario from the source, checked to fit."""
        scenario = self.source.draw(rng)
        if not isinstance(scenario, Scenario):
            raise TypeError(f"scenario callable must return a Scenario, got {type(scenario).__name__}")
        self.check_fits(scenario)
        return scenario
