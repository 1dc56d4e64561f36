"""The problem data of one coverage episode: region, demands, supplies, robots, parameters.

`Scenario` is an immutable, validated container. Everything downstream (cells, density,
integrals, controllers, environments) takes a `Scenario` and arrays of robot positions.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from supply_env.utils.validation import instance, positive_number

__all__ = ["Scenario", "outward_normals", "uniform_in_region"]

#: Tolerance for "inside the region": a point may lie this far outside an edge line (relative
#: to the region's diameter) and still count as inside, so robots exactly on the boundary,
#: or pushed there by floating-point rounding, are accepted (`Scenario.contains`).
INSIDE_RTOL = 1e-9


def _as_array(name: str, value, shape_desc: str, ndim: int, last: int | None = None) -> np.ndarray:
    """A finite float64 copy of a field, read-only: `Scenario` caches what it derives from it."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"Scenario.{name} must be a numeric array of shape {shape_desc}, got {value!r}") from exc
    if arr.ndim != ndim or (last is not None and arr.shape[-1] != last):
        raise ValueError(f"Scenario.{name} must have shape {shape_desc}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = float(arr[~np.isfinite(arr)].ravel()[0])
        raise ValueError(f"Scenario.{name} must be finite, got a value {bad!r}")
    arr.setflags(write=False)
    return arr


def _convex_ccw(region: np.ndarray) -> np.ndarray:
    """Return the region's vertices counter-clockwise, or raise if not a convex polygon."""
    if region.shape[0] < 3:
        raise ValueError(f"Scenario.region needs at least 3 vertices, got {region.shape[0]}")
    scale = float(np.max(np.ptp(region, axis=0)))
    if scale <= 0.0:
        raise ValueError(f"Scenario.region is degenerate (all vertices coincide): {region.tolist()}")
    edges = np.roll(region, -1, axis=0) - region
    lengths = np.hypot(edges[:, 0], edges[:, 1])
    if np.any(lengths <= 1e-12 * scale):
        k = int(np.argmin(lengths))
        raise ValueError(f"Scenario.region has a repeated vertex at index {k}: {region[k].tolist()}")
    area2 = _twice_area(region)
    if abs(area2) <= 1e-12 * scale * scale:
        raise ValueError(f"Scenario.region is degenerate (zero area): {region.tolist()}")
    if area2 < 0.0:  # clockwise: reverse to counter-clockwise
        region = region[::-1].copy()
        edges = np.roll(region, -1, axis=0) - region
    cross = edges[:, 0] * np.roll(edges[:, 1], -1) - edges[:, 1] * np.roll(edges[:, 0], -1)
    if np.any(cross < -1e-12 * scale * scale):
        k = int(np.argmin(cross))
        raise ValueError(
            f"Scenario.region must be convex; the turn at vertex {(k + 1) % len(region)} "
            f"({region[(k + 1) % len(region)].tolist()}) is reflex"
        )
    # Convex with all left turns but winding more than once = self-intersecting (a star).
    angles = np.arctan2(edges[:, 1], edges[:, 0])
    turning = np.sum(np.mod(np.diff(np.append(angles, angles[0])) + np.pi, 2 * np.pi) - np.pi)
    if abs(turning - 2 * np.pi) > 1e-6:
        raise ValueError(f"Scenario.region is self-intersecting: {region.tolist()}")
    region.setflags(write=False)
    return region


def _twice_area(region: np.ndarray) -> float:
    """Twice the signed area (shoelace, relative to a vertex: no cancellation far from the origin)."""
    rel = region - region[0]
    return float(np.sum(rel[:, 0] * np.roll(rel[:, 1], -1) - np.roll(rel[:, 0], -1) * rel[:, 1]))


def outward_normals(region: np.ndarray) -> np.ndarray:
    """(V, 2) outward unit normals of a CCW polygon's edges (edge k: vertex k -> k+1)."""
    e = np.roll(region, -1, axis=0) - region
    return np.stack([e[:, 1], -e[:, 0]], axis=1) / np.hypot(e[:, 0], e[:, 1])[:, None]


def _outside_distance(region: np.ndarray, points: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Signed distance beyond the farthest edge line (<= 0 inside a CCW convex region), given the
    region's `outward_normals`."""
    rel = points[:, None, :] - region[None]  # relative to each edge's start: no cancellation
    return np.max(rel[..., 0] * normal[:, 0] + rel[..., 1] * normal[:, 1], axis=1)


#: Fields of a scenario's dict form (`Scenario.to_dict`), in order; ``_REQUIRED`` must be given.
DICT_FIELDS = (
    "name",
    "region",
    "demand_locations",
    "demands",
    "supplies",
    "positions",
    "sigma",
    "Sigma",
    "v_max",
    "dt",
)
_REQUIRED = ("region", "demand_locations", "demands", "supplies", "positions")
#: Most rows of each array field in a scenario's dict form (`Scenario.from_dict`): robots,
#: demands and region vertices. The paper's scenarios have at most 15 robots, 5 demands and 5
#: vertices; the limits refuse a hostile file before its arrays are built, and keep the
#: engine's per-(demand, robot) arrays under a million entries, not real problems.
MAX_ROBOTS = 4096
MAX_DEMANDS = 256
MAX_VERTICES = 1024
#: Most resource types (columns of ``supplies`` and ``demands``) in the dict form.
MAX_RESOURCES = 64
# (field, most rows, most columns, what a row is) for the dict form's size check
_DICT_LIMITS = (
    ("region", MAX_VERTICES, 2, "vertices"),
    ("demand_locations", MAX_DEMANDS, 2, "demands"),
    ("demands", MAX_DEMANDS, MAX_RESOURCES, "demands"),
    ("supplies", MAX_ROBOTS, MAX_RESOURCES, "robots"),
    ("positions", MAX_ROBOTS, 2, "robots"),
)
#: Scalar fields of the dict form that may be given as numeric strings (as array entries may).
_DICT_SCALARS = ("sigma", "v_max", "dt")
#: Keys of a random-draw spec given as ``positions`` (`Scenario.from_dict`).
DRAW_KEYS = ("draw", "seed")
_DRAWS = ("uniform",)


def uniform_in_region(region: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` points uniform in the CCW convex ``region`` (rejection from its bounding box)."""
    lo, hi = region.min(axis=0), region.max(axis=0)
    normal = outward_normals(region)
    points = np.empty((0, 2))
    for _ in range(10_000):  # a convex polygon fills > 1/2 of its bounding box unless very thin
        batch = rng.uniform(lo, hi, size=(max(count, 16), 2))
        points = np.concatenate([points, batch[_outside_distance(region, batch, normal) < 0.0]])
        if len(points) >= count:
            return points[:count]
    raise ValueError(f"Scenario.region is too thin to draw {count} positions in it by rejection: {region.tolist()}")


def _check_dict_size(name: str, value: Any, max_rows: int, max_columns: int, rows: str) -> None:
    """Refuse an array field of the dict form with more rows or columns than its limit, from
    the lengths alone (before numpy builds anything from it)."""
    if isinstance(value, (str, bytes, Mapping)) or not hasattr(value, "__len__"):
        return  # not an array: the constructor names the field and the value
    if len(value) > max_rows:
        raise ValueError(f"Scenario.{name} has {len(value)} rows, more than the limit of {max_rows} {rows}")
    for row in value:
        if hasattr(row, "__len__") and not isinstance(row, (str, bytes)) and len(row) > max_columns:
            raise ValueError(f"Scenario.{name} has a row of {len(row)} entries, more than the limit of {max_columns}")


def _number_from_string(value: Any) -> Any:
    """A numeric string as its float (``"3e-1"`` -> 0.3), as array entries are read; anything
    else unchanged (the constructor then names the field and the value)."""
    if isinstance(value, str):
        try:
            return float(value.strip())
        except ValueError:
            return value
    return value


def _draw_positions(spec: Mapping, region, count: int, rng: np.random.Generator | None) -> np.ndarray:
    """Start positions from a random-draw spec ``{"draw": "uniform", "seed": optional int}``."""
    unknown = sorted(set(spec) - set(DRAW_KEYS))
    if unknown:
        raise ValueError(f"Scenario.positions draw spec has unknown key(s) {unknown}; known: {list(DRAW_KEYS)}")
    if spec.get("draw") not in _DRAWS:
        raise ValueError(f"Scenario.positions draw must be one of {list(_DRAWS)}, got {spec.get('draw')!r}")
    seed = spec.get("seed")
    if seed is not None:
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"Scenario.positions seed must be an int >= 0, got {seed!r}")
        rng = np.random.default_rng(seed)
    elif rng is None:
        raise ValueError(
            f"Scenario.positions is a random-draw spec without a seed ({dict(spec)!r}): pass rng (a numpy Generator)"
        )
    region = _convex_ccw(_as_array("region", region, "(V, 2)", 2, 2).copy())
    return uniform_in_region(region, count, rng)


def _readonly(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Scenario:
    """One instance of the supply-and-demand coverage problem (paper section III).

    Attributes:
        region: (V, 2) vertices of the convex region Q, stored counter-clockwise (a clockwise
            input is reversed).
        demand_locations: (M, 2) demand locations mu_j, inside Q.
        demands: (M, K) demanded quantities d[j, k] >= 0.
        supplies: (N, K) carried quantities s[i, k] >= 0.
        positions: (N, 2) initial robot positions p_i, inside Q.
        sigma: kernel width (> 0) of eqs. (7)-(8); the paper uses 0.12.
        Sigma: (2, 2) symmetric positive-definite kernel covariance; the paper uses I.
        v_max: speed limit in m/s (> 0); the paper uses 0.1.
        dt: simulation time step in s (> 0); the paper gives none, default 0.1.
        name: a label for plots and logs.

    Validation runs on construction; every failure is a ``ValueError`` (or ``TypeError`` for
    non-numeric input) naming the field and the offending value.
    """

    region: np.ndarray
    demand_locations: np.ndarray
    demands: np.ndarray
    supplies: np.ndarray
    positions: np.ndarray
    sigma: float = 0.12
    Sigma: np.ndarray = field(default_factory=lambda: np.eye(2))
    v_max: float = 0.1
    dt: float = 0.1
    name: str = ""

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        region = _convex_ccw(_as_array("region", self.region, "(V, 2)", 2, 2).copy())
        set_("region", region)
        mu = _as_array("demand_locations", self.demand_locations, "(M, 2)", 2, 2)
        d = _as_array("demands", self.demands, "(M, K)", 2)
        s = _as_array("supplies", self.supplies, "(N, K)", 2)
        p = _as_array("positions", self.positions, "(N, 2)", 2, 2)
        set_("demand_locations", mu)
        set_("demands", d)
        set_("supplies", s)
        set_("positions", p)
        if d.shape[0] != mu.shape[0]:
            raise ValueError(
                f"Scenario.demands has {d.shape[0]} rows but demand_locations has {mu.shape[0]} (one row per demand)"
            )
        if s.shape[0] != p.shape[0]:
            raise ValueError(
                f"Scenario.supplies has {s.shape[0]} rows but positions has {p.shape[0]} (one row per robot)"
            )
        if s.shape[1] != d.shape[1]:
            raise ValueError(f"Scenario.supplies has {s.shape[1]} resource types but demands has {d.shape[1]}")
        if mu.shape[0] == 0:
            raise ValueError("Scenario.demand_locations must hold at least one demand, got shape (0, 2)")
        if p.shape[0] == 0:
            raise ValueError("Scenario.positions must hold at least one robot, got shape (0, 2)")
        if d.shape[1] == 0:
            raise ValueError("Scenario.demands must have at least one resource type, got shape (M, 0)")
        for name, arr in (("demands", d), ("supplies", s)):
            if np.any(arr < 0):
                idx = tuple(int(x) for x in np.argwhere(arr < 0)[0])
                raise ValueError(f"Scenario.{name} must be >= 0, got {float(arr[idx])!r} at index {idx}")
        # Each entry may be finite while a sum overflows: dbar_j = sum_k d[j,k] (eq. 7) and
        # w_l^j = sum_{k: d[j,k] > 0} s[l,k] (eq. 8) enter the density through their logs.
        with np.errstate(over="ignore"):  # an overflow is what is being detected
            dbar, w = self.total_demand, self.kernel_weights
        if not np.all(np.isfinite(dbar)):
            j = int(np.flatnonzero(~np.isfinite(dbar))[0])
            raise ValueError(
                f"Scenario.demands of demand {j} sum to {float(dbar[j])!r} (float64 overflow): {d[j].tolist()}"
            )
        if not np.all(np.isfinite(w)):
            j, i = (int(x) for x in np.argwhere(~np.isfinite(w))[0])
            raise ValueError(
                f"Scenario.supplies of robot {i} sum to {float(w[j, i])!r} over the resources demand {j} "
                f"asks for (float64 overflow): {s[i].tolist()}"
            )
        tol = INSIDE_RTOL * self.diameter
        for name, arr in (("positions", p), ("demand_locations", mu)):
            out = _outside_distance(region, arr, self.edge_normals)
            if np.any(out > tol):
                k = int(np.argmax(out))
                raise ValueError(f"Scenario.{name}[{k}] = {arr[k].tolist()} lies outside the region")
        for name in ("sigma", "v_max", "dt"):
            set_(name, positive_number(f"Scenario.{name}", getattr(self, name)))
        cov = _as_array("Sigma", self.Sigma, "(2, 2)", 2, 2)
        if cov.shape != (2, 2):
            raise ValueError(f"Scenario.Sigma must have shape (2, 2), got shape {cov.shape}")
        if not np.allclose(cov, cov.T, rtol=1e-12, atol=1e-12 * np.max(np.abs(cov))):
            raise ValueError(f"Scenario.Sigma must be symmetric, got {cov.tolist()}")
        if np.min(np.linalg.eigvalsh(cov)) <= 0.0:
            raise ValueError(f"Scenario.Sigma must be positive definite, got {cov.tolist()}")
        set_("Sigma", cov)
        instance("Scenario.name", self.name, str, "a str")

    # --- sizes -----------------------------------------------------------------------------
    @property
    def num_robots(self) -> int:
        """N, the number of robots."""
        return int(self.positions.shape[0])

    @property
    def num_demands(self) -> int:
        """M, the number of demand locations (= partitions)."""
        return int(self.demand_locations.shape[0])

    @property
    def num_resources(self) -> int:
        """K, the number of resource types."""
        return int(self.demands.shape[1])

    # --- derived quantities ------------------------------------------------------------------
    # (cached: the fields are read-only; the arrays returned are read-only too)
    @cached_property
    def membership(self) -> np.ndarray:
        """(M, N) bool: robot i is in partition j, eq. (5): some k with d[j,k] > 0 and s[i,k] > 0."""
        return _readonly(((self.demands > 0).astype(np.int64) @ (self.supplies > 0).T.astype(np.int64)) > 0)

    @cached_property
    def kernel_weights(self) -> np.ndarray:
        """(M, N) w_l^j = sum over k with d[j,k] > 0 of s[l,k] (eq. 8's capacity factor)."""
        return _readonly((self.demands > 0).astype(np.float64) @ self.supplies.T)

    @cached_property
    def total_demand(self) -> np.ndarray:
        """(M,) dbar_j = sum_k d[j,k] (eq. 7's demand factor)."""
        return _readonly(self.demands.sum(axis=1))

    @cached_property
    def precision(self) -> np.ndarray:
        """(2, 2) A = Sigma^{-1} / sigma, so that the kernels are exp(-x^T A x)."""
        return _readonly(np.linalg.inv(self.Sigma) / self.sigma)

    @cached_property
    def edge_normals(self) -> np.ndarray:
        """(V, 2) outward unit normals of the region's edges (edge k: vertex k -> k+1)."""
        return _readonly(outward_normals(self.region))

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the region."""
        lo, hi = self.region.min(axis=0), self.region.max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    @cached_property
    def diameter(self) -> float:
        """Largest distance between two points of the region."""
        diff = self.region[:, None, :] - self.region[None, :, :]
        return float(np.sqrt(np.max(np.sum(diff * diff, axis=-1))))

    @property
    def area(self) -> float:
        """Area of the region."""
        return 0.5 * _twice_area(self.region)

    def contains(self, points, tol: float | None = None) -> np.ndarray:
        """Whether each of the (P, 2) points lies in the region (boundary included)."""
        points = np.atleast_2d(np.asarray(points, dtype=np.float64))
        tol = INSIDE_RTOL * self.diameter if tol is None else tol
        return _outside_distance(self.region, points, self.edge_normals) <= tol

    # --- dict form (scenario files: supply_env.problem.scenario_files) ------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain data (str, float and nested lists) that `from_dict` turns back into this scenario.

        Keys are `DICT_FIELDS`; arrays become nested lists of floats (exact: float64 values
        survive JSON and YAML unchanged), the region counter-clockwise as stored.
        """
        out: dict[str, Any] = {"name": self.name}
        for name in DICT_FIELDS[1:]:
            value = getattr(self, name)
            out[name] = value.tolist() if isinstance(value, np.ndarray) else float(value)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], rng: np.random.Generator | None = None) -> Scenario:
        """The scenario of a mapping with the keys of `to_dict` (``name``, ``sigma``, ``Sigma``,
        ``v_max`` and ``dt`` may be left out for the defaults).

        ``positions`` may be a random-draw spec instead of a list: ``{"draw": "uniform"}`` draws
        one start per robot (row of ``supplies``) uniformly in the region from ``rng``, or from
        ``{"draw": "uniform", "seed": 3}``'s own seed. Bad values raise the constructor's
        messages (naming the field and the value); unknown or missing keys name the key.
        Numeric strings are numbers (``sigma: "3e-1"``), in scalars as in arrays. Arrays longer
        than `MAX_ROBOTS`, `MAX_DEMANDS`, `MAX_VERTICES` rows or `MAX_RESOURCES` columns are
        refused before they are built.
        """
        if not isinstance(data, Mapping):
            raise TypeError(f"Scenario.from_dict needs a mapping of field -> value, got {type(data).__name__}")
        unknown = sorted(set(data) - set(DICT_FIELDS), key=str)
        if unknown:
            raise ValueError(f"Scenario has no field(s) {unknown}; fields: {list(DICT_FIELDS)}")
        missing = [name for name in _REQUIRED if name not in data]
        if missing:
            raise ValueError(f"Scenario.{missing[0]} is missing (required fields: {list(_REQUIRED)})")
        values = dict(data)
        for name, max_rows, max_columns, rows in _DICT_LIMITS:
            _check_dict_size(name, values[name], max_rows, max_columns, rows)
        for name in _DICT_SCALARS:
            if name in values:
                values[name] = _number_from_string(values[name])
        if isinstance(values["positions"], Mapping):
            count = _as_array("supplies", values["supplies"], "(N, K)", 2).shape[0]
            values["positions"] = _draw_positions(values["positions"], values["region"], count, rng)
        return cls(**values)

    # --- copies ----------------------------------------------------------------------------
    def replace(self, **changes) -> Scenario:
        """A validated copy with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    def hidden(self) -> Scenario:
        """The Hidden Capacity copy of section IV: s -> 1[s > 0], d -> 1[d > 0].

        Partitions (eq. 5) are unchanged; only the capacities the controller sees are binarised.
        """
        return self.replace(
            supplies=(self.supplies > 0).astype(np.float64),
            demands=(self.demands > 0).astype(np.float64),
            name=(self.name + " (hidden)") if self.name else "hidden",
        )

    def __repr__(self) -> str:
        return (
            f"Scenario(name={self.name!r}, N={self.num_robots}, M={self.num_demands}, "
            f"K={self.num_resources}, region={self.region.tolist()}, sigma={self.sigma}, "
            f"v_max={self.v_max}, dt={self.dt})"
        )
