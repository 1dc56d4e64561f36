"""The paper's scenarios: Table I (simulations) and section V (hardware), as read in docs/maths.md §10."""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull

from supply_env.problem.scenario import Scenario, uniform_in_region
from supply_env.utils.validation import int_choice, positive_int

__all__ = [
    "paper",
    "hardware",
    "mixed",
    "mixed_wide",
    "mixed_papers",
    "mixed_held_out",
    "MIXED_HELD_OUT",
    "MIXED_MAX_ROBOTS",
    "MIXED_MAX_DEMANDS",
    "MIXED_WIDE_DEMAND_FACTOR",
    "MIXED_WIDE_SINGLE_TYPE",
    "MIXED_PAPERS_SHARE",
    "SQUARE",
    "HARDWARE_ARENA",
    "PAPER_MAX_ROBOTS",
    "PAPER_MAX_DEMANDS",
]

#: The simulations' region Q = [-1, 1]^2 (counter-clockwise).
SQUARE = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])

#: Hardware arena (not given in the paper; see `hardware`).
HARDWARE_ARENA = np.array([[0.0, 0.0], [9.0, 0.0], [9.0, 3.0], [0.0, 3.0]])

#: Largest team / number of demands a paper scenario can draw (for padding observations).
PAPER_MAX_ROBOTS = {1: 15, 2: 10}
PAPER_MAX_DEMANDS = {1: 2, 2: 4}

#: Largest team / number of demands of the `mixed` family (for padding observations).
MIXED_MAX_ROBOTS = 32
MIXED_MAX_DEMANDS = 4

#: `mixed_wide`'s demand-to-supply factor: log-uniform between these bounds. Paper scenario 1's
#: fixed demands over its N = 5..15 robots are 0.8 to 3.8 times `mixed`'s mean demand of a type
#: at M = 2 (25 N / 10 per demand).
MIXED_WIDE_DEMAND_FACTOR = (0.5, 4.0)

#: `mixed_wide`'s chance that a demand asks for one resource type only (as paper scenario 1's
#: first demand, d = (75, 0)).
MIXED_WIDE_SINGLE_TYPE = 0.25

#: `mixed_papers`'s chance that an episode is a draw of paper scenario 1 or 2 (half each);
#: the other episodes are `mixed`'s.
MIXED_PAPERS_SHARE = 0.5

#: The held-out variants of `mixed` (`mixed_held_out`): each takes one thing outside the family's
#: range, and gives the team and demand counts it pads to.
MIXED_HELD_OUT = {
    "mixed-n64": (64, MIXED_MAX_DEMANDS),  # twice the largest training team
    "mixed-n128": (128, MIXED_MAX_DEMANDS),  # four times
    "mixed-m6": (MIXED_MAX_ROBOTS, 6),  # more demands than any training episode
    "mixed-triangle": (MIXED_MAX_ROBOTS, MIXED_MAX_DEMANDS),  # a region shape never trained on
    "mixed-irregular": (MIXED_MAX_ROBOTS, MIXED_MAX_DEMANDS),  # another: a random convex polygon
}

_SCENARIO2_POSITIONS = np.array(
    [
        [-0.9, -0.9],
        [-0.5, -0.9],
        [0.5, -0.9],
        [0.9, -0.9],
        [0.9, 0.0],
        [0.9, 0.9],
        [0.5, 0.9],
        [-0.5, 0.9],
        [-0.9, 0.9],
        [-0.9, 0.0],
    ]
)
_SCENARIO2_SUPPLIES = np.array(
    [[1, 2], [0, 4], [5, 0], [3, 1], [15, 1], [20, 1], [16, 1], [18, 1], [1, 15], [1, 20]], dtype=np.float64
)


def _rng(seed) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        return seed
    # numpy's own message for a negative seed ("expected non-negative integer") names neither
    return np.random.default_rng(positive_int("seed", seed, minimum=0, expected="an int or a numpy Generator"))


def paper(scenario: int, seed: int | np.random.Generator = 0) -> Scenario:
    """A random draw of the paper's simulation scenario 1 or 2 (Table I).

    Scenario 1, randomised team: K = 2, mu = (-0.5, -0.5), (0.5, 0.5), d = [[75, 0], [20, 60]];
    N uniform in {5..15}, s[i, k] uniform in [0, 20], p_i uniform in Q.
    Scenario 2, randomised demand: the fixed team of 10 robots of Table I; M uniform in {2..4},
    mu_j uniform in Q, d[j, k] uniform in [0, 50].

    Both use Q = [-1, 1]^2, sigma = 0.12, Sigma = I, v_max = 0.1 m/s and dt = 0.1 s.

    Args:
        scenario: 1 or 2.
        seed: an int seed or a ``np.random.Generator`` to draw from (the generator is advanced).
    """
    int_choice("scenario", scenario, (1, 2), "Table I")
    rng = _rng(seed)
    if scenario == 1:
        n = int(rng.integers(5, 16))
        supplies = rng.uniform(0.0, 20.0, size=(n, 2))
        positions = rng.uniform(-1.0, 1.0, size=(n, 2))
        return Scenario(
            region=SQUARE,
            demand_locations=np.array([[-0.5, -0.5], [0.5, 0.5]]),
            demands=np.array([[75.0, 0.0], [20.0, 60.0]]),
            supplies=supplies,
            positions=positions,
            name="paper1",
        )
    # scenario 2
    m = int(rng.integers(2, 5))
    locations = rng.uniform(-1.0, 1.0, size=(m, 2))
    demands = rng.uniform(0.0, 50.0, size=(m, 2))
    return Scenario(
        region=SQUARE,
        demand_locations=locations,
        demands=demands,
        supplies=_SCENARIO2_SUPPLIES,
        positions=_SCENARIO2_POSITIONS,
        name="paper2",
    )


def hardware(experiment: int) -> Scenario:
    """The hardware-in-the-loop experiment 1 or 2 of section V (Figs. 1 and 4).

    Five robots, one resource type, s = (15, 10, 20, 5, 10); mu_1 = (2, 1), mu_2 = (7, 2);
    experiment 1: d = (30, 15); experiment 2 swaps them to (15, 30). The arena is not given in
    the paper: `HARDWARE_ARENA`, a 9 m x 3 m rectangle, holds both demands with 1 m to spare.
    The robots start in a small cluster (0.3 m spacing) at the arena's centre (4.5, 1.5).
    The paper's claim: the robot with s = 20 (index 2) ends at the centroid of the larger demand.
    """
    int_choice("experiment", experiment, (1, 2), "section V")
    demands = np.array([[30.0], [15.0]]) if experiment == 1 else np.array([[15.0], [30.0]])
    centre = np.array([4.5, 1.5])
    offsets = 0.3 * np.array([[-1.0, -0.5], [-1.0, 0.5], [0.0, 0.0], [1.0, -0.5], [1.0, 0.5]])
    return Scenario(
        region=HARDWARE_ARENA,
        demand_locations=np.array([[2.0, 1.0], [7.0, 2.0]]),
        demands=demands,
        supplies=np.array([[15.0], [10.0], [20.0], [5.0], [10.0]]),
        positions=centre + offsets,
        name=f"hardware{experiment}",
    )


def _regular_polygon(rng: np.random.Generator, sides: int) -> np.ndarray:
    """A regular polygon of area 4 centred at 0, at a random rotation (counter-clockwise)."""
    angles = rng.uniform(0.0, 2.0 * np.pi) + 2.0 * np.pi * np.arange(sides) / sides
    radius = np.sqrt(8.0 / (sides * np.sin(2.0 * np.pi / sides)))  # area n r^2 sin(2 pi / n) / 2 = 4
    return radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)


def _irregular_polygon(rng: np.random.Generator) -> np.ndarray:
    """The convex hull of 10 points uniform in the unit disc, moved to centroid 0 and scaled to
    area 4 (counter-clockwise)."""
    radius, angle = np.sqrt(rng.uniform(size=10)), rng.uniform(0.0, 2.0 * np.pi, size=10)
    points = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1)
    hull = points[ConvexHull(points).vertices]  # counter-clockwise in 2-D
    x, y = hull[:, 0], hull[:, 1]
    cross = x * np.roll(y, -1) - np.roll(x, -1) * y
    area = cross.sum() / 2.0
    centroid = np.array([((x + np.roll(x, -1)) * cross).sum(), ((y + np.roll(y, -1)) * cross).sum()]) / (6.0 * area)
    return (hull - centroid) * np.sqrt(4.0 / area)


def _mixed_region(rng: np.random.Generator) -> np.ndarray:
    """A convex region of area 4 (the paper's square's) centred at 0: a square, a rectangle of
    aspect 1-2, or a regular polygon of 5-8 sides, at a random rotation (counter-clockwise)."""
    kind = int(rng.integers(3))
    if kind == 2:
        return _regular_polygon(rng, int(rng.integers(5, 9)))
    aspect = 1.0 if kind == 0 else float(rng.uniform(1.0, 2.0))
    w, h = np.sqrt(4.0 * aspect), np.sqrt(4.0 / aspect)
    corners = 0.5 * np.array([[-w, -h], [w, -h], [w, h], [-w, h]])
    turn = rng.uniform(0.0, 2.0 * np.pi)
    rotation = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
    return corners @ rotation.T


def mixed(seed: int | np.random.Generator = 0) -> Scenario:
    """A draw of the any-team family: team size, demand count, region and supplies all vary.

    N uniform in {4..32}, M uniform in {1..4}, K = 2; the region one of `_mixed_region`'s
    (area 4, as the paper's square); demand locations and robots uniform in it; s[i, k]
    uniform in [0, 20] (Table I, scenario 1); d[j, k] uniform in [0, 50] N / 10 (scenario 2's
    range, scaled with the team so that supply per demand is Table I's). sigma, Sigma, v_max and
    dt are the paper's.

    Args:
        seed: an int seed or a ``np.random.Generator`` to draw from (the generator is advanced).
    """
    rng = _rng(seed)
    n = int(rng.integers(4, MIXED_MAX_ROBOTS + 1))
    m = int(rng.integers(1, MIXED_MAX_DEMANDS + 1))
    return _mixed_team(rng, _mixed_region(rng), n, m, "mixed")


def mixed_wide(seed: int | np.random.Generator = 0) -> Scenario:
    """A draw of `mixed` with a wider range of demands: the family the paper's scenario 1 lies in.

    As `mixed`, then every demand is multiplied by one factor per episode, log-uniform in
    `MIXED_WIDE_DEMAND_FACTOR` (so some teams are short of supply and others have plenty), and
    each demand asks for one resource type only with probability `MIXED_WIDE_SINGLE_TYPE` (the
    other type's entry set to 0). `mixed` scales its demands with the team, so its
    demand-to-supply ratio depends on M alone in expectation, and it never draws a 0; paper
    scenario 1 keeps its demands fixed over 5-15 robots and has a 0.

    Args:
        seed: an int seed or a ``np.random.Generator`` to draw from (the generator is advanced).
    """
    rng = _rng(seed)
    base = mixed(rng)
    m, k = base.demands.shape
    low, high = np.log(MIXED_WIDE_DEMAND_FACTOR)
    factor = np.exp(rng.uniform(low, high))
    single = rng.random(m) < MIXED_WIDE_SINGLE_TYPE
    dropped = rng.integers(k, size=m)  # the type a single-type demand does not ask for
    demands = base.demands * factor
    demands[single, dropped[single]] = 0.0
    return base.replace(demands=demands, name="mixed-wide")


def mixed_papers(seed: int | np.random.Generator = 0) -> Scenario:
    """A draw of `mixed`, or of one of the paper's two simulation scenarios (`paper`).

    With probability `MIXED_PAPERS_SHARE` the episode is a draw of paper scenario 1 or 2 (each
    equally likely), otherwise a draw of `mixed`. Both paper scenarios lie inside `mixed`'s
    padding (at most 15 robots and 4 demands, K = 2), so one observation layout serves all three.
    A model trained on `mixed` alone sees paper scenario 1's fixed demands only as a rare
    corner of the family; this family trains on them directly, with `mixed` kept so that what
    was learnt about other teams is not forgotten.

    Args:
        seed: an int seed or a ``np.random.Generator`` to draw from (the generator is advanced).
    """
    rng = _rng(seed)
    if rng.random() < MIXED_PAPERS_SHARE:
        return paper(1 if rng.random() < 0.5 else 2, rng)
    return mixed(rng)


def mixed_held_out(variant: str, seed: int | np.random.Generator = 0) -> Scenario:
    """A draw of a held-out variant of `mixed`: the family's draw with one thing outside its range.

    ``"mixed-n64"`` and ``"mixed-n128"``: N = 64 or 128 robots (2x and 4x the family's largest
    team; demands scaled by N / 10 as in the family). ``"mixed-m6"``: M = 6 demands.
    ``"mixed-triangle"``: an equilateral triangle; ``"mixed-irregular"``: the convex hull of 10
    points uniform in a disc (3-10 sides, uneven); both of area 4 and at a random rotation.
    Everything else is drawn as in `mixed`.

    Args:
        variant: a key of `MIXED_HELD_OUT`.
        seed: an int seed or a ``np.random.Generator`` to draw from (the generator is advanced).
    """
    if variant not in MIXED_HELD_OUT:
        raise ValueError(f"variant must be one of {tuple(MIXED_HELD_OUT)}, got {variant!r}")
    rng = _rng(seed)
    n = int(rng.integers(4, MIXED_MAX_ROBOTS + 1))
    m = int(rng.integers(1, MIXED_MAX_DEMANDS + 1))
    if variant in ("mixed-n64", "mixed-n128"):
        n = MIXED_HELD_OUT[variant][0]
    if variant == "mixed-m6":
        m = MIXED_HELD_OUT[variant][1]
    if variant == "mixed-triangle":
        region = _regular_polygon(rng, 3)
    elif variant == "mixed-irregular":
        region = _irregular_polygon(rng)
    else:
        region = _mixed_region(rng)
    return _mixed_team(rng, region, n, m, variant)


def _mixed_team(rng: np.random.Generator, region: np.ndarray, n: int, m: int, name: str) -> Scenario:
    """The demands, supplies and start points of a `mixed` draw of n robots and m demands in ``region``."""
    return Scenario(
        region=region,
        demand_locations=uniform_in_region(region, m, rng),
        demands=rng.uniform(0.0, 50.0, size=(m, 2)) * (n / 10.0),
        supplies=rng.uniform(0.0, 20.0, size=(n, 2)),
        positions=uniform_in_region(region, n, rng),
        name=name,
    )
