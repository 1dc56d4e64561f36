"""Square arenas of any size with the paper's density: the large-arena cases of docs/large_arenas.md.

Keeping ``sigma = 0.12`` and ``Sigma = I``, the density of eqs. (6)-(8) gets sharper relative to
the arena as it grows: ``log phi`` changes by up to ``|q - p|^2 / sigma`` nats, some 8e4 on a
100 m square.
"""

from __future__ import annotations

import numpy as np

from supply_env.problem.scenario import Scenario
from supply_env.utils.validation import one_of, positive_int, positive_number, seeded_generator

__all__ = ["LAYOUTS", "square_arena"]

LAYOUTS = ("bunched", "spread", "corner")

#: Half-width of the cluster of the "bunched" and "corner" layouts, in metres.
_CLUSTER = 0.3


def square_arena(side: float, layout: str = "bunched", *, num_robots: int = 8, seed=0) -> Scenario:
    """The paper's scenario 1 scaled to the square ``[0, side]^2`` (sigma 0.12, Sigma = I).

    Demands ``d = [[75, 0], [20, 60]]`` at ``(side/4, side/4)`` and ``(3 side/4, 3 side/4)``;
    supplies uniform in [0, 20] (as Table I); v_max and dt are the paper's (0.1 m/s, 0.1 s).

    Args:
        side: the square's side in metres (> 0).
        layout: one of `LAYOUTS`, which exercise different parts of the quadrature: ``"bunched"``
            (the team in a 0.6 m cluster at the centre: a few huge cells), ``"spread"`` (uniform),
            ``"corner"`` (a 0.6 m cluster in one corner, the demands far away).
        num_robots: team size (>= 1).
        seed: int, SeedSequence or Generator for the supplies and positions.
    """
    side = positive_number("side", side)
    one_of("layout", layout, LAYOUTS)
    n = positive_int("num_robots", num_robots, minimum=1)
    rng = seeded_generator("seed", seed)
    supplies = rng.uniform(0.0, 20.0, size=(n, 2))
    if layout == "spread":
        positions = rng.uniform(0.0, side, size=(n, 2))
    else:
        half = min(_CLUSTER, 0.25 * side)
        centre = np.full(2, 0.5 * side) if layout == "bunched" else np.full(2, half)
        positions = centre + rng.uniform(-half, half, size=(n, 2))
    region = side * np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    return Scenario(
        region=region,
        demand_locations=side * np.array([[0.25, 0.25], [0.75, 0.75]]),
        demands=np.array([[75.0, 0.0], [20.0, 60.0]]),
        supplies=supplies,
        positions=positions,
        name=f"square{side:g}-{layout}",
    )
