"""Delivery dynamics (beyond the paper): robots hand over what they carry and demands are used up.

The rule (`transfer`), what it guarantees and what the rest of the model sees are docs/delivery.md.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from supply_env.problem.scenario import Scenario
from supply_env.utils.validation import boolean, instance, is_number, planar_points, positive_number

#: Quantities left below this fraction of ``rate * dt`` are set to 0 (docs/delivery.md, rule 4).
_RESIDUE = 1e-9

__all__ = ["Delivery", "DeliveryStep", "deliver", "transfer", "with_quantities", "as_delivery", "all_met"]


@dataclass(frozen=True)
class Delivery:
    """Settings of the delivery dynamics (validated on construction).

    Attributes:
        radius: a robot hands over supply only within this distance (m) of a demand location
            (> 0); the default 0.3 m is chosen in docs/delivery.md.
        rate: units of each resource type a robot can hand over per second (> 0).
        reward_weight: weight ``w >= 0`` of the delivery term of the environments' reward:
            robot ``i`` gets ``-cost + w * delivered`` with ``delivered`` the units it (or, for
            the team reward, the team) handed over in the step, blended like the cost. 0
            (default) keeps the reward the cost of eq. (9) on the current quantities.
        terminate_when_met: end the episode (termination) once every demand is met; False
            leaves only the truncation at ``max_cycles``.
    """

    radius: float = 0.3
    rate: float = 1.0
    reward_weight: float = 0.0
    terminate_when_met: bool = True

    def __post_init__(self) -> None:
        for name, minimum in (("radius", "> 0"), ("rate", "> 0"), ("reward_weight", ">= 0")):
            value = getattr(self, name)
            if not is_number(value):
                raise TypeError(f"Delivery.{name} must be a number, got {value!r}")
            if not np.isfinite(value) or (value <= 0 if minimum == "> 0" else value < 0):
                raise ValueError(f"Delivery.{name} must be a finite number {minimum}, got {value!r}")
            object.__setattr__(self, name, float(value))
        object.__setattr__(self, "terminate_when_met", boolean("Delivery.terminate_when_met", self.terminate_when_met))


def as_delivery(value: Any) -> Delivery | None:
    """The ``delivery=`` argument of `simulate` and the environments as a `Delivery` or None.

    Accepts None or False (no delivery), True (the defaults), a `Delivery`, or a mapping of its
    fields (as JSON ``env_kwargs`` on the command line give it).
    """
    if value is None or value is False:
        return None
    if value is True:
        return Delivery()
    if isinstance(value, Delivery):
        return value
    if isinstance(value, Mapping):
        known = [f.name for f in fields(Delivery)]
        unknown = sorted(set(value) - set(known))
        if unknown:
            raise ValueError(f"delivery has unknown field(s) {unknown}; known: {known}")
        return Delivery(**value)
    raise TypeError(f"delivery must be None, a bool, a Delivery or a mapping of its fields, got {value!r}")


@dataclass(frozen=True)
class DeliveryStep:
    """The quantities after one step of delivery.

    Attributes:
        supplies: (N, K) what each robot still carries.
        demands: (M, K) what each demand still asks for.
        given: (N, K) what each robot handed over in the step.
        delivered: (M, K) what each demand received in the step (its drop in demand).
    """

    supplies: np.ndarray
    demands: np.ndarray
    given: np.ndarray
    delivered: np.ndarray


def transfer(
    supplies: np.ndarray,
    demands: np.ndarray,
    positions: np.ndarray,
    demand_locations: np.ndarray,
    radius: float,
    amount: float,
) -> DeliveryStep:
    """One delivery step on arrays (docs/delivery.md, "The rule").

    Args:
        supplies: (N, K) carried quantities, >= 0.
        demands: (M, K) demanded quantities, >= 0.
        positions: (N, 2) robot positions.
        demand_locations: (M, 2) demand locations.
        radius: reach of a robot (m).
        amount: the most a robot hands over of one resource in the step (``rate * dt``).
    """
    s = np.asarray(supplies, dtype=np.float64)
    d = np.asarray(demands, dtype=np.float64)
    p = np.asarray(positions, dtype=np.float64)
    mu = np.asarray(demand_locations, dtype=np.float64)
    n, k_types = s.shape
    m = d.shape[0]
    gap = p[None, :, :] - mu[:, None, :]
    distance = np.hypot(gap[..., 0], gap[..., 1])  # (M, N)
    # (M, N, K): demand j within reach of robot i and still asking for resource k
    eligible = (distance <= radius)[:, :, None] & (d > 0)[:, None, :]
    ranked = np.where(eligible, distance[:, :, None], np.inf)
    nearest = np.argmin(ranked, axis=0)  # (N, K): first index among equal distances
    serves = np.take_along_axis(eligible, nearest[None], axis=0)[0] & (s > 0)  # (N, K)
    offer = np.where(serves, np.minimum(s, amount), 0.0)  # (N, K)
    flow = np.zeros((m, n, k_types))
    robot, resource = np.nonzero(serves)
    flow[nearest[robot, resource], robot, resource] = offer[robot, resource]
    offered = flow.sum(axis=1)  # (M, K)
    saturated = offered > d
    scale = np.where(saturated, d / np.where(saturated, offered, 1.0), 1.0)
    flow *= scale[:, None, :]  # scale <= 1, so every transfer stays <= its offer <= s
    given = flow.sum(axis=0)
    delivered_sum = flow.sum(axis=1)
    remaining = np.where(saturated, 0.0, np.maximum(d - delivered_sum, 0.0))
    carried = np.maximum(s - given, 0.0)  # given <= s elementwise; the max only guards rounding
    residue = _RESIDUE * amount  # rule 4: what rounding leaves behind is handed over too
    carried[carried < residue] = 0.0
    remaining[remaining < residue] = 0.0
    return DeliveryStep(supplies=carried, demands=remaining, given=s - carried, delivered=d - remaining)


def deliver(scenario: Scenario, positions, delivery: Delivery, dt: float | None = None) -> DeliveryStep:
    """One delivery step of ``scenario``'s current quantities at ``positions`` (N, 2).

    ``dt`` defaults to ``scenario.dt``.
    """
    instance("scenario", scenario, Scenario, "a supply_env.Scenario", show_type=True)
    instance("delivery", delivery, Delivery, "a supply_env.control.delivery.Delivery")
    dt = scenario.dt if dt is None else positive_number("dt", dt)
    positions = planar_points("positions", positions, scenario.num_robots)
    return transfer(
        scenario.supplies, scenario.demands, positions, scenario.demand_locations, delivery.radius, delivery.rate * dt
    )


def with_quantities(scenario: Scenario, step: DeliveryStep) -> Scenario:
    """``scenario`` with the remaining supplies and demands of ``step`` (eq. 5 re-evaluated)."""
    return scenario.replace(supplies=step.supplies, demands=step.demands)


def all_met(scenario: Scenario) -> bool:
    """Every demand is met (all remaining quantities are 0)."""
    return not bool(np.any(scenario.demands > 0))
