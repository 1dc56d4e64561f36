"""Optional pairwise collision avoidance across partitions (control barrier functions).

Every pair of robots within the sensing range ``R`` gets the barrier ``h = |p_i - p_l|^2 - r^2 >= 0``
with ``dh/dt + gamma h^3 >= 0``, split equally between the two; a robot with a neighbour in range
solves eq. (10) with these rows, wall rows and a coverage slack with OSQP, the others keep eq.
(10)'s closed form. The rows, the guarantee and the defaults are derived in docs/maths.md §8.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from supply_env.control.qp import limit_speed, osqp_solve, solve_halfspace_qp
from supply_env.problem.scenario import outward_normals
from supply_env.utils.validation import optional_positive_number, positive_number

__all__ = ["CollisionAvoidance"]

_OSQP_SETTINGS = dict(verbose=False, eps_abs=1e-10, eps_rel=1e-10, polishing=True, max_iter=20000)


@dataclass(frozen=True)
class CollisionAvoidance:
    """Pairwise barrier constraints between all robots within sensing range.

    Args:
        min_distance: ``r``, the smallest allowed distance between two robots (> 0).
        sensing_range: ``R``, robots closer than this constrain each other; None: the larger
            of ``2 r`` and ``r + 4 v_max dt``. Must be > ``r``; the guarantee needs
            ``R >= r + 2 v_max dt``.
        gamma: gain of the class-K term ``gamma h^3``; None: ``1 / (dt (R^2 - r^2)^2)``, the
            largest value that keeps the discrete-time guarantee (docs/maths.md §8).
        slack_weight: cost per unit of coverage slack, in units where speeds are measured in
            ``v_max`` and the constraint is normalised by ``|a|``. With the default 1e3 the slack
            only opens when the barriers block the coverage direction almost completely. When
            the controller has its own eq. (12) ``slack_weight`` that one is used instead.
    """

    min_distance: float
    sensing_range: float | None = None
    gamma: float | None = None
    slack_weight: float = 1e3

    def __post_init__(self) -> None:
        positive_number("min_distance", self.min_distance)
        optional_positive_number("sensing_range", self.sensing_range)
        if self.sensing_range is not None and not self.sensing_range > self.min_distance:
            raise ValueError(
                f"sensing_range must be a number > min_distance={self.min_distance}, got {self.sensing_range!r}"
            )
        optional_positive_number("gamma", self.gamma)
        positive_number("slack_weight", self.slack_weight)

    def resolved(self, v_max: float, dt: float) -> tuple[float, float]:
        """``(R, gamma)`` with the defaults filled in for this speed limit and time step."""
        r = float(self.min_distance)
        big_r = max(2.0 * r, r + 4.0 * v_max * dt) if self.sensing_range is None else float(self.sensing_range)
        gamma = 1.0 / (dt * (big_r**2 - r**2) ** 2) if self.gamma is None else float(self.gamma)
        return big_r, gamma

    def guaranteed(self, v_max: float, dt: float) -> bool:
        """Whether the discrete-time no-collision guarantee (docs/maths.md §8) holds."""
        big_r, gamma = self.resolved(v_max, dt)
        r = self.min_distance
        return big_r >= r + 2.0 * v_max * dt and dt * gamma * (big_r**2 - r**2) ** 2 <= 1.0 + 1e-12

    def barriers(self, positions: np.ndarray, i: int, v_max: float, dt: float):
        """Robot i's barrier rows ``G u >= g`` (G rows unit vectors) against robots in range."""
        big_r, gamma = self.resolved(v_max, dt)
        diff = positions[i] - positions
        dist = np.linalg.norm(diff, axis=1)
        near = np.flatnonzero((dist < big_r) & (np.arange(len(positions)) != i))
        if len(near) == 0:
            return np.empty((0, 2)), np.empty(0)
        d = dist[near]
        direction = np.empty((len(near), 2))
        coincident = d <= np.finfo(float).eps * max(1.0, float(np.abs(positions).max()))
        direction[~coincident] = diff[near][~coincident] / d[~coincident, None]
        # coincident robots: a fixed, antisymmetric direction so the two push apart
        direction[coincident] = np.where((near[coincident] > i)[:, None], [[1.0, 0.0]], [[-1.0, 0.0]])
        h = d**2 - self.min_distance**2
        # 2 (p_i - p_l)^T u >= -gamma h^3 / 2   <=>   dir^T u >= -gamma h^3 / (4 |p_i - p_l|)
        rhs = -gamma * h**3 / (4.0 * np.maximum(d, self.min_distance * 1e-6))
        return direction, rhs

    def walls(self, region: np.ndarray | None, position: np.ndarray, dt: float, margin: float = 0.0):
        """Rows ``G u >= g`` (``g <= 0``) keeping ``position + dt u`` inside the region with edges moved
        in by ``margin``: a projection after the barriers were checked could close a gap."""
        if region is None:
            return np.empty((0, 2)), np.empty(0)
        outward = outward_normals(region)
        room = np.einsum("vk,vk->v", outward, region - position) - margin  # distance to each wall
        # outward . u <= room / dt   <=>   -outward . u >= -room / dt
        return -outward, -np.maximum(room, 0.0) / dt

    def solve(
        self,
        positions,
        a,
        b,
        *,
        v_max: float,
        dt: float,
        speed_limit: str = "euclidean",
        slack_weight: float | np.ndarray | None = None,
        region: np.ndarray | None = None,
        margin: float = 0.0,
    ) -> np.ndarray:
        """Velocities (N, 2) for the coverage constraints ``a u >= b`` plus the barriers.

        Args:
            positions: (N, 2).
            a, b: (N, 2), (N,) the coverage half-spaces of eq. (10).
            v_max, dt: speed limit and time step.
            speed_limit: ``"euclidean"`` or ``"box"``.
            slack_weight: the controller's eq. (12) kappa (original units; a number or one per
                robot), or None.
            region, margin: the region's vertices and the wall margin of
                `supply_env.control.simulation.step_positions`; robots with a neighbour in range then
                also keep their step inside (None: no wall rows).
        """
        positions = np.asarray(positions, dtype=np.float64)
        a = np.asarray(a, dtype=np.float64)
        b = np.asarray(b, dtype=np.float64)
        u = solve_halfspace_qp(a, b, v_max, speed_limit=speed_limit, slack_weight=slack_weight)
        kappa = None if slack_weight is None else np.broadcast_to(np.asarray(slack_weight, dtype=np.float64), (len(a),))
        for i in range(len(positions)):
            rows, rhs = self.barriers(positions, i, v_max, dt)
            if len(rows) == 0:
                continue  # nobody in range: the closed form of eq. (10) stands
            wall_rows, wall_rhs = self.walls(region, positions[i], dt, margin)
            u[i] = self._solve_one(
                a[i],
                b[i],
                np.vstack([rows, wall_rows]),
                np.r_[rhs, wall_rhs],
                v_max,
                speed_limit,
                None if kappa is None else float(kappa[i]),
            )
        return u

    def _solve_one(self, a, b, rows, rhs, v_max, speed_limit, slack_weight) -> np.ndarray:
        # variables (w, delta) with u = v_max w: speeds in units of v_max, constraint / |a|
        norm = float(np.linalg.norm(a))
        constraint_rows, lower, upper = [], [], []
        n_var = 2
        if norm > 0.0:
            beta = b / (norm * v_max)
            if speed_limit == "euclidean":
                beta = min(beta, 1.0)  # ask for no more than v_max along a: same as the closed form
            n_var = 3
            weight = self.slack_weight if slack_weight is None else slack_weight * norm / v_max
            constraint_rows += [[a[0] / norm, a[1] / norm, 1.0], [0.0, 0.0, 1.0]]
            lower += [beta, 0.0]
            upper += [np.inf, np.inf]
        scaled_rhs = rhs / v_max
        constraint_rows += [[row[0], row[1]] + [0.0] * (n_var - 2) for row in rows]
        lower += list(scaled_rhs)
        upper += [np.inf] * len(rows)
        q = np.zeros(n_var)
        if n_var == 3:
            q[2] = weight
        result = osqp_solve(n_var, q, constraint_rows, lower, upper, box=speed_limit == "box", **_OSQP_SETTINGS)
        if result.info.status_val not in (1, 2):
            return np.zeros(2)  # barriers infeasible (robots already too close): stop
        w = np.asarray(result.x[:2], dtype=np.float64)
        w = limit_speed(w[None], 1.0)[0] if speed_limit == "euclidean" else np.clip(w, -1.0, 1.0)
        return v_max * _repair(w, rows, scaled_rhs)

    def filter(self, positions, nominal, *, v_max: float, dt: float, speed_limit: str = "euclidean") -> np.ndarray:
        """Safety filter for any controller: ``min |u - u_nom|^2`` subject to the barriers.

        Args:
            positions: (N, 2).
            nominal: (N, 2) the velocities a controller or policy wants.
            v_max, dt, speed_limit: as in `solve`.
        """
        positions = np.asarray(positions, dtype=np.float64)
        nominal = np.asarray(nominal, dtype=np.float64)
        out = nominal.copy()
        for i in range(len(positions)):
            rows, rhs = self.barriers(positions, i, v_max, dt)
            if len(rows) == 0 or np.all(rows @ nominal[i] >= rhs):
                continue
            upper = np.full(len(rows), np.inf)
            q = -2.0 * nominal[i] / v_max
            result = osqp_solve(2, q, rows, rhs / v_max, upper, box=speed_limit == "box", **_OSQP_SETTINGS)
            if result.info.status_val not in (1, 2):
                out[i] = 0.0
                continue
            w = limit_speed(np.asarray(result.x, dtype=np.float64)[None], 1.0)[0]
            out[i] = v_max * _repair(w, rows, rhs / v_max)
        return out


def _repair(w: np.ndarray, rows: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Scale ``w`` down so every barrier row with ``rhs <= 0`` (which ``w = 0`` satisfies) holds
    exactly, not just to the solver's tolerance; rows with ``rhs > 0`` (already too close) are left out."""
    lhs = rows @ w
    violated = (rhs <= 0.0) & (lhs < rhs)
    if not np.any(violated):
        return w
    scale = np.min(rhs[violated] / lhs[violated])
    return w * max(0.0, min(1.0, float(scale)))
