"""Controllers: the paper's minimum-energy QP controller (eq. 10) and scripted baselines.

The eq. (10) rows, the Lloyd target and the QP solve are written once over a leading copy axis
(a `Coverage` ``[j, i]`` or a `BatchCoverage` ``[e, j, i]`` alike), so copy e of
`Controller.compute_batch` is `Controller.compute` of ``batch.scenarios[e]`` alone, bit for bit.
Robots in no partition (eq. 5) always get ``u = 0``.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from supply_env.control.motion import BOUNDARY_MARGIN
from supply_env.control.qp import SPEED_LIMITS, limit_speed, solve_halfspace_qp, solve_halfspace_qp_osqp
from supply_env.control.safety import CollisionAvoidance
from supply_env.maths.coverage import (
    LOG_SAFE_RANGE,
    TIME_MODES,
    BatchCoverage,
    Coverage,
    ScenarioBatch,
    evaluate,
    evaluate_batch,
    mass_weights,
)
from supply_env.problem.scenario import Scenario
from supply_env.utils.validation import (
    boolean,
    instance,
    one_of,
    optional_positive_number,
    planar_points,
    seeded_generator,
)

__all__ = [
    "Controller",
    "ControlOutput",
    "CoverageConstraint",
    "QPController",
    "LloydController",
    "lloyd_velocities",
    "StationaryController",
    "RandomController",
    "solve_halfspace_qp",
    "solve_halfspace_qp_osqp",
]

BACKENDS = ("closed_form", "osqp")


def _check_inputs(scenario: Scenario, positions, previous_velocities):
    instance("scenario", scenario, Scenario, "a supply_env.Scenario", show_type=True)
    n = scenario.num_robots
    positions = planar_points("positions", positions, n)
    if previous_velocities is None:
        previous_velocities = np.zeros((n, 2))
    else:
        previous_velocities = planar_points("previous_velocities", previous_velocities, n)
    return positions, previous_velocities


def _check_batch(batch: ScenarioBatch, positions, previous_velocities):
    """``(positions, previous_velocities)`` as (E, N, 2) float64 (`evaluate_batch` checks values)."""
    instance("batch", batch, ScenarioBatch, "a supply_env.maths.coverage.ScenarioBatch", show_type=True)
    shape = (batch.num_copies, batch.max_robots, 2)
    positions = np.asarray(positions, dtype=np.float64)
    previous = np.zeros(shape) if previous_velocities is None else np.asarray(previous_velocities, dtype=np.float64)
    for name, value in (("positions", positions), ("previous_velocities", previous)):
        if value.shape != shape:
            raise ValueError(f"{name} must have shape {shape}, got shape {value.shape}")
    return positions, previous


def _per_copy(batch: ScenarioBatch, name: str) -> np.ndarray:
    """(E,) float64 attribute ``name`` (``v_max``, ``dt``) of every copy's scenario."""
    return np.array([getattr(sc, name) for sc in batch.scenarios], dtype=np.float64)


class _HiddenCopies:
    """The Hidden Capacity copies (`Scenario.hidden`) of the batches a controller is given: copy e
    is rebuilt only when ``batch.scenarios[e]`` is another object than at the last call."""

    def __init__(self) -> None:
        self._batch: ScenarioBatch | None = None
        self._of: list[Scenario] = []
        self._shape: tuple = ()

    def of(self, batch: ScenarioBatch) -> ScenarioBatch:
        shape = (batch.num_copies, batch.max_robots, batch.max_demands, batch.max_vertices)
        if self._batch is None or shape != self._shape:
            hidden = [sc.hidden() for sc in batch.scenarios]
            self._batch = ScenarioBatch(hidden, max_robots=shape[1], max_demands=shape[2], max_vertices=shape[3])
            self._of, self._shape = list(batch.scenarios), shape
        for e, sc in enumerate(batch.scenarios):
            if sc is not self._of[e]:
                self._batch.set(e, sc.hidden())
                self._of[e] = sc
        return self._batch

    def __deepcopy__(self, memo) -> _HiddenCopies:
        return _HiddenCopies()  # a cache: a copied controller starts with an empty one


def _seen(controller, batch: ScenarioBatch, seen: ScenarioBatch | None) -> tuple[ScenarioBatch, bool]:
    """The scenarios ``controller`` evaluates, and whether to report their coverage (not the hidden copy's)."""
    if seen is not None:
        return seen, True
    if controller.hidden_capacity:
        return controller._hidden.of(batch), False
    return batch, True


@dataclass(frozen=True)
class ControlOutput:
    """What a controller computed for one step (of one scenario, or of every copy of a batch).

    Attributes:
        velocities: (N, 2) commanded velocities; (E, N, 2) from `Controller.compute_batch`.
        coverage: the coverage of the *true* scenario at the given positions if the controller
            computed it as a by-product (None otherwise): a `Coverage`, or a `BatchCoverage`
            from ``compute_batch``; `simulate` reuses its ``total_cost`` instead of evaluating
            again when it was computed with the same ``tau``.
        tau: quadrature accuracy ``coverage`` was computed with.
    """

    velocities: np.ndarray
    coverage: Coverage | BatchCoverage | None = None
    tau: float | None = None


@dataclass(frozen=True)
class CoverageConstraint:
    """The half-space of eq. (10) for every robot: ``a[i]^T u_i >= b[i]``, up to a positive factor.

    Row i is eq. (10)'s constraint divided by ``exp(log_scale[i])``, which leaves the half-space
    (and the QP's answer) unchanged. ``log_scale[i]`` is 0 (eq. (10)'s own numbers) unless a cell
    of robot i has a mass beyond ``exp(+-coverage.LOG_SAFE_RANGE)``: then it is ``log |a_i|`` and
    the row a unit normal and the speed asked along it, from the log fields (docs/maths.md §11.2).

    Attributes:
        a: (N, 2) ``-sum_j dJ_i^j/dp_i`` over the partitions containing robot i (scaled).
        b: (N,) ``sum_j (-alpha(-J_i^j) + dJ_i^j/dt)`` (scaled).
        assigned: (N,) bool, robot belongs to at least one partition.
        coverage: the evaluation the constraint was built from (on the scenario the controller
            sees: the hidden-capacity copy for the baseline).
        log_scale: (N,) the natural log of the factor row i was divided by.
    """

    a: np.ndarray
    b: np.ndarray
    assigned: np.ndarray
    coverage: Coverage
    log_scale: np.ndarray | None = None


class Controller:
    """Base class: subclasses implement `compute`; `velocities` returns its velocities."""

    def compute(self, scenario: Scenario, positions, previous_velocities=None) -> ControlOutput:
        """Velocities for one step, plus any coverage computed on the way."""
        raise NotImplementedError

    def velocities(self, scenario: Scenario, positions, previous_velocities=None) -> np.ndarray:
        """(N, 2) commanded velocities at ``positions`` (N, 2).

        ``previous_velocities`` (N, 2) are the velocities the robots moved with during the
        previous step (None: zeros); controllers that model the motion of the other robots
        (the QP's time derivatives) use them.
        """
        return self.compute(scenario, positions, previous_velocities).velocities

    def compute_batch(
        self, batch: ScenarioBatch, positions, previous_velocities=None, *, num_threads: int | None = None
    ) -> ControlOutput:
        """`compute` of every copy of ``batch``: velocities (E, N, 2), padding slots 0.

        ``positions`` and ``previous_velocities`` are (E, N, 2) (None: zeros); rows
        ``i >= num_robots[e]`` are ignored; ``num_threads`` is passed to `evaluate_batch`.
        This default runs `compute` copy by copy, in copy order (a `RandomController` draws
        copy 0's velocities first); the coverage controllers override it with one compiled
        evaluation of all copies (unless a subclass replaces their `compute`).
        """
        positions, previous_velocities = _check_batch(batch, positions, previous_velocities)
        u = np.zeros_like(positions)
        for e, sc in enumerate(batch.scenarios):
            n = sc.num_robots
            u[e, :n] = self.compute(sc, positions[e, :n], previous_velocities[e, :n]).velocities
        return ControlOutput(velocities=u)

    def reset(self, seed=None) -> None:
        """Rewind any internal randomness (no-op for deterministic controllers)."""


ALPHAS = ("cbrt", "linear")


def _settings_repr(controller, *names: str) -> str:
    """``Name(setting=value, ...)`` of the named attributes."""
    return f"{type(controller).__name__}({', '.join(f'{n}={getattr(controller, n)!r}' for n in names)})"


#: ``b / |a|`` of a log-space row is clipped to this: it is the speed the constraint asks for
#: along ``a``, and any value beyond the speed limit gives the same velocity.
_ROW_CAP = 1e300


def _check_alpha(alpha, gain):
    """Validated (alpha, gain) of `QPController`: "cbrt", "linear" (gain > 0) or a callable."""
    if isinstance(alpha, str):
        if alpha not in ALPHAS:
            raise ValueError(f"alpha must be one of {ALPHAS} or a callable, got {alpha!r}")
    elif not callable(alpha):
        raise TypeError(f"alpha must be one of {ALPHAS} or a callable, got {type(alpha).__name__} {alpha!r}")
    if gain is not None and alpha != "linear":
        raise ValueError(f"alpha_gain is the gain of alpha='linear', got alpha_gain={gain!r} with alpha={alpha!r}")
    if alpha != "linear":
        return alpha, None
    gain = optional_positive_number("alpha_gain", gain)
    return alpha, 1.0 if gain is None else gain


class QPController(Controller):
    """The paper's minimum-energy coverage controller, eq. (10).

    Per robot ``i`` (docs/maths.md §7), summing over the partitions ``j`` containing it::

        a_i = -sum_j dJ_i^j/dp_i
        b_i =  sum_j (-alpha(-J_i^j) + dJ_i^j/dt)       # alpha = cbrt: -alpha(-J) = cbrt(J)
        u_i = argmin |u|^2  s.t.  a_i^T u >= b_i,  speed limit

    The time derivatives ``dJ_i^j/dt`` come from the other robots' previous-step velocities.

    The paper's ``alpha(x) = cbrt(x)`` is not invariant to the density's scale: where the
    constraint is active the speed is ``cbrt(J) / |grad J|``, which falls like ``scale^(-2/3)``
    when the density is multiplied by ``scale`` (robots all but stop on large arenas,
    docs/large_arenas.md). ``alpha(x) = gain * x`` ("linear") asks the cost to decay like
    ``exp(-gain t)`` at a speed ``gain J / |grad J|`` that does not depend on the scale.

    Args:
        hidden_capacity: the paper's Hidden Capacity baseline (section IV): the controller sees
            ``scenario.hidden()`` (``s -> 1[s > 0]``, ``d -> 1[d > 0]``); partitions are the
            same and any cost reported elsewhere still uses the true capacities.
        time_mode: passed to `supply_env.maths.coverage.evaluate` (``"paper"``, ``"full"``,
            ``"none"``, ...).
        tau: quadrature accuracy passed to ``evaluate`` (None: its default).
        speed_limit: ``"euclidean"`` (``|u| <= v_max``, the paper's) or ``"box"``.
        v_max: speed limit; None uses ``scenario.v_max``.
        slack_weight: kappa of eq. (12) (soft constraint, cost ``kappa * delta``); None (the
            default) keeps eq. (10)'s hard constraint.
        backend: ``"closed_form"`` (default, vectorised) or ``"osqp"`` (same QP, per robot).
        collision_avoidance: a `supply_env.control.safety.CollisionAvoidance` to add pairwise barrier
            constraints across partitions (off by default: the paper has none).
        alpha: the extended class-K function of eq. (10): ``"cbrt"`` (the paper's,
            ``alpha(x) = x^(1/3)``, the default), ``"linear"`` (``alpha(x) = alpha_gain * x``),
            or a callable mapping an array of ``x = -J_i^j <= 0`` to an array of the same shape
            (vectorised; it should be increasing with ``alpha(0) = 0``, which is the caller's
            to ensure; non-finite results raise FloatingPointError at the step).
        alpha_gain: the gain of ``alpha="linear"`` in 1/s (default 1.0); only with "linear".

    Where eq. (10) is undefined the robot gets ``u = 0``: a robot in no partition, a robot
    whose ``a_i = 0`` (the constraint is void or infeasible), and a robot coinciding with
    another of its partition (``Coverage.degenerate``: the cells jump with the direction of
    any motion, so `evaluate` sets that partition's derivatives to 0). Two robots that start
    at exactly the same point therefore stay together under this controller; the
    environment's actions, or any other motion, separate them.
    """

    def __init__(
        self,
        hidden_capacity: bool = False,
        *,
        time_mode: str = "paper",
        tau: float | None = None,
        speed_limit: str = "euclidean",
        v_max: float | None = None,
        slack_weight: float | None = None,
        backend: str = "closed_form",
        collision_avoidance: CollisionAvoidance | None = None,
        alpha="cbrt",
        alpha_gain: float | None = None,
    ) -> None:
        self.hidden_capacity = boolean("hidden_capacity", hidden_capacity)
        self.alpha, self.alpha_gain = _check_alpha(alpha, alpha_gain)
        # checked here, else the first velocities() call fails, mid-run
        self.time_mode = one_of("time_mode", time_mode, TIME_MODES)
        self.tau = optional_positive_number("tau", tau)
        self.speed_limit = one_of("speed_limit", speed_limit, SPEED_LIMITS)
        self.v_max = optional_positive_number("v_max", v_max)
        self.slack_weight = optional_positive_number("slack_weight", slack_weight)
        self.backend = one_of("backend", backend, BACKENDS)
        self.collision_avoidance = instance(
            "collision_avoidance",
            collision_avoidance,
            CollisionAvoidance,
            "a supply_env.control.safety.CollisionAvoidance or None",
            allow_none=True,
        )
        self._hidden = _HiddenCopies()

    def __repr__(self) -> str:
        names = ("hidden_capacity", "time_mode", "tau", "speed_limit", "v_max", "slack_weight", "backend")
        return _settings_repr(self, *names, "collision_avoidance", "alpha", "alpha_gain")

    def decay(self, cost: np.ndarray) -> np.ndarray:
        """``-alpha(-J)`` of eq. (10) for an array of costs ``J >= 0`` (same shape)."""
        if self.alpha == "cbrt":
            return np.cbrt(cost)  # alpha odd: -cbrt(-J) = cbrt(J); J ** (1/3) is NaN for J < 0
        if self.alpha == "linear":
            return self.alpha_gain * cost
        assert callable(self.alpha)  # checked at construction: a name above or a callable
        value = np.asarray(self.alpha(-cost), dtype=np.float64)
        if value.shape != np.shape(cost):
            raise ValueError(f"alpha must return an array of shape {np.shape(cost)}, got shape {value.shape}")
        return -value

    def scaled_decay(self, cov: Coverage | BatchCoverage, log_scale: np.ndarray) -> np.ndarray:
        """``-alpha(-J_i^j) exp(-log_scale[i])`` for every cell (..., M, N), ``log_scale`` (..., N).

        cbrt and linear work from ``log_cost``, finite where J overflows (docs/maths.md §11.2); a
        callable alpha needs J itself, and a J past float64 raises FloatingPointError naming the cell.
        """
        assert cov.log_cost is not None  # every Coverage from evaluate has it
        per_cell = log_scale[..., None, :]
        if self.alpha == "cbrt":
            return np.exp(cov.log_cost / 3.0 - per_cell)
        if self.alpha == "linear":
            return self.alpha_gain * np.exp(cov.log_cost - per_cell)
        if not np.all(np.isfinite(cov.cost)):
            *copy_index, j, i = (int(k) for k in np.argwhere(~np.isfinite(cov.cost))[0])
            where = "".join(f"copy {k}: " for k in copy_index)
            raise FloatingPointError(
                f"{where}alpha is a callable and J of robot {i} in partition {j} is "
                f"exp({float(cov.log_cost[(*copy_index, j, i)]):.6g}), beyond float64: a callable "
                f'alpha needs J as a number (use alpha="cbrt" or "linear", which work from log J)'
            )
        with np.errstate(over="ignore", under="ignore"):
            return self.decay(cov.cost) * np.exp(-per_cell)

    def _log_space_rows(self, cov) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every robot's eq. (10) row divided by ``|a_i|``, from the log fields (docs/maths.md §11.2):
        unit normals (..., N, 2), ``b / |a|`` (..., N) clipped to +-_ROW_CAP and ``log |a|`` (..., N)."""
        assert cov.dcost_dp_over_mass is not None and cov.dcost_dt_over_mass is not None and cov.log_mass is not None
        top = np.max(np.where(cov.member, cov.log_mass, -np.inf), axis=-2)
        top = np.where(np.isfinite(top), top, 0.0)  # robots without mass: rows of zeros below
        weight = np.exp(cov.log_mass - top[..., None, :])  # 0 for non-members and empty cells (log m = -inf)
        a_top = -np.sum(weight[..., None] * cov.dcost_dp_over_mass, axis=-3)
        norm = np.hypot(a_top[..., 0], a_top[..., 1])
        moving = norm > 0
        safe = np.where(moving, norm, 1.0)
        log_norm = top + np.log(safe)
        with np.errstate(over="ignore"):  # alpha(J) / |a| past float64: clipped, as any b >= v_max |a|
            decay = np.where(cov.member, self.scaled_decay(cov, log_norm), 0.0)
            b = np.sum(decay + (weight / safe[..., None, :]) * cov.dcost_dt_over_mass, axis=-2)
        b = np.where(moving, np.clip(b, -_ROW_CAP, _ROW_CAP), 0.0)
        return a_top / safe[..., None], b, log_norm

    def rows(self, cov: Coverage | BatchCoverage) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Eq. (10)'s ``(a, b, log_scale)`` of every robot from an evaluation with derivatives.

        ``cov`` is a `Coverage` (rows (N, 2), (N,), (N,)) or a `BatchCoverage` (a leading copy
        axis); partitions are axis -2 of its (..., M, N) fields. See `CoverageConstraint` for
        the scaling. Raises FloatingPointError for a non-finite row, naming the robot.
        """
        assert cov.dcost_dp is not None and cov.dcost_dt is not None and cov.log_mass is not None  # derivatives=True
        extreme = np.isfinite(cov.log_mass) & (np.abs(cov.log_mass) > LOG_SAFE_RANGE)
        wide = np.any(extreme, axis=-2)  # robots whose row is built in log space
        plain = cov.member & ~wide[..., None, :]
        with np.errstate(over="ignore", invalid="ignore"):  # wide robots' plain sums are replaced
            # eq. (10) left side: -sum_j dJ_i^j/dp_i, i.e. minus the gradient of J_i (docs/maths.md §7)
            a = -np.sum(np.where(plain[..., None], cov.dcost_dp, 0.0), axis=-3)
            # eq. (10) right side: sum_j -alpha(-J_i^j) + dJ_i^j/dt
            b = np.sum(np.where(plain, self.decay(cov.cost) + cov.dcost_dt, 0.0), axis=-2)
        log_scale = np.zeros(wide.shape)
        if np.any(wide):
            a[wide], b[wide], log_scale[wide] = (x[wide] for x in self._log_space_rows(cov))
        finite = np.isfinite(a).all(axis=-1) & np.isfinite(b)
        if not np.all(finite):
            *copy_index, i = (int(k) for k in np.argwhere(~finite)[0])
            where = "".join(f"copy {k}: " for k in copy_index)
            raise FloatingPointError(f"{where}non-finite QP constraint for robot {i}")
        return a, b, log_scale

    def constraint(self, scenario: Scenario, positions, previous_velocities=None) -> CoverageConstraint:
        """The half-space ``a_i^T u >= b_i`` of eq. (10) for every robot (no speed limit)."""
        positions, previous_velocities = _check_inputs(scenario, positions, previous_velocities)
        seen = scenario.hidden() if self.hidden_capacity else scenario
        cov = evaluate(seen, positions, previous_velocities, derivatives=True, time_mode=self.time_mode, tau=self.tau)
        a, b, log_scale = self.rows(cov)
        assigned = np.any(cov.member, axis=0)
        return CoverageConstraint(a=a, b=b, assigned=assigned, coverage=cov, log_scale=log_scale)

    def _solve(self, a, b, log_scale, assigned, scenarios: list[Scenario], positions) -> np.ndarray:
        """The QP of eq. (10) for rows (E, N, 2), (E, N) of the copies ``scenarios``: the closed form
        for all robots at once, OSQP and collision avoidance copy by copy."""
        v_max = np.array([sc.v_max if self.v_max is None else self.v_max for sc in scenarios])
        slack = self.slack_weight
        if slack is not None and np.any(log_scale):
            # kappa delta is in J's units: a row divided by exp(s) needs kappa exp(s)
            with np.errstate(over="ignore"):
                slack = slack * np.exp(log_scale)
        e_count, n = b.shape
        if self.collision_avoidance is None and self.backend == "closed_form":
            flat_slack = slack.reshape(-1) if isinstance(slack, np.ndarray) else slack
            limit = np.broadcast_to(v_max[:, None], (e_count, n)).reshape(-1)
            u = solve_halfspace_qp(
                a.reshape(-1, 2), b.reshape(-1), limit, speed_limit=self.speed_limit, slack_weight=flat_slack
            ).reshape(e_count, n, 2)  # pyright: ignore
        else:
            u = np.zeros((e_count, n, 2))
            for e, sc in enumerate(scenarios):
                k = sc.num_robots
                copy_slack = slack[e, :k] if isinstance(slack, np.ndarray) else slack
                u[e, :k] = self._solve_copy(a[e, :k], b[e, :k], copy_slack, float(v_max[e]), sc, positions[e, :k])
        return np.where(assigned[..., None], u, 0.0)

    def _solve_copy(self, a, b, slack, v_max: float, scenario: Scenario, positions) -> np.ndarray:
        """The per-robot-only options on one copy: OSQP, or collision avoidance."""
        if self.collision_avoidance is not None:
            return self.collision_avoidance.solve(
                positions,
                a,
                b,
                v_max=v_max,
                dt=scenario.dt,
                speed_limit=self.speed_limit,
                slack_weight=slack,
                region=scenario.region,
                margin=BOUNDARY_MARGIN * scenario.diameter,
            )
        return solve_halfspace_qp_osqp(a, b, v_max, speed_limit=self.speed_limit, slack_weight=slack)

    def compute(self, scenario: Scenario, positions, previous_velocities=None) -> ControlOutput:
        """Solve eq. (10) for every robot; see the class docstring."""
        positions, previous_velocities = _check_inputs(scenario, positions, previous_velocities)
        con = self.constraint(scenario, positions, previous_velocities)
        assert con.log_scale is not None  # constraint() always sets it
        u = self._solve(con.a[None], con.b[None], con.log_scale[None], con.assigned[None], [scenario], positions[None])
        true_coverage = None if self.hidden_capacity else con.coverage
        return ControlOutput(velocities=u[0], coverage=true_coverage, tau=self.tau)

    def compute_batch(
        self,
        batch: ScenarioBatch,
        positions,
        previous_velocities=None,
        *,
        seen: ScenarioBatch | None = None,
        num_threads: int | None = None,
    ) -> ControlOutput:
        """`compute` of every copy, from one compiled evaluation; see `Controller.compute_batch`.

        ``seen``: the scenarios evaluated (None: ``batch``, or its hidden copy with
        ``hidden_capacity``); the speed limits are ``batch``'s. When given, the output's
        ``coverage`` is the evaluation of ``seen``.
        """
        own = type(self).compute is QPController.compute and type(self).constraint is QPController.constraint
        if not own:  # a subclass's own step: run it per copy
            return super().compute_batch(batch, positions, previous_velocities, num_threads=num_threads)
        positions, previous_velocities = _check_batch(batch, positions, previous_velocities)
        seen, true = _seen(self, batch, seen)
        cov = evaluate_batch(
            seen,
            positions,
            previous_velocities,
            derivatives=True,
            time_mode=self.time_mode,
            tau=self.tau,
            num_threads=num_threads,
        )
        a, b, log_scale = self.rows(cov)
        u = self._solve(a, b, log_scale, np.any(cov.member, axis=1), batch.scenarios, positions)
        return ControlOutput(velocities=u, coverage=cov if true else None, tau=self.tau)


def lloyd_velocities(cov: Coverage | BatchCoverage, positions, dt, v_max, gain: float | None = None) -> np.ndarray:
    """Lloyd's command ``gain (c_i - p_i)`` towards the mass-weighted centroid ``c_i`` of robot
    i's cells, speed-limited (`LloydController`), for fields (..., M, N) and positions
    (..., N, 2); ``dt`` and ``v_max`` are numbers or broadcast against (..., N, 2); ``gain``
    None is ``1 / dt``. Robots whose cells all have zero mass get 0."""
    assert cov.log_mass is not None  # every evaluation has it
    mass = mass_weights(cov.member, cov.mass, cov.log_mass)  # (..., M, N), finite on any arena
    total = mass.sum(axis=-2)  # (..., N)
    weighted = np.einsum("...jn,...jnk->...nk", mass, cov.centroid)
    moving = total > 0
    target = np.where(moving[..., None], weighted / np.where(moving, total, 1.0)[..., None], positions)
    return limit_speed((1.0 / dt if gain is None else gain) * (target - positions), v_max)  # pyright: ignore


class LloydController(Controller):
    """Classic Lloyd-style move-to-centroid, mass-weighted over the robot's partitions.

    Target of robot i: ``c_i = sum_j m_i^j c_i^j / sum_j m_i^j`` over its partitions; command
    ``u_i = gain (c_i - p_i)`` with the Euclidean speed limit. The default gain ``1 / dt`` is
    Lloyd's algorithm (jump to the centroid) whenever the centroid is within one step's reach.
    Robots whose cells all have zero mass stay put.

    Args:
        hidden_capacity: compute centroids on ``scenario.hidden()`` (as for `QPController`).
        tau: quadrature accuracy passed to ``evaluate``.
        gain: proportional gain in 1/s; None uses ``1 / scenario.dt``.
        v_max: speed limit; None uses ``scenario.v_max``.
    """

    def __init__(
        self,
        hidden_capacity: bool = False,
        *,
        tau: float | None = None,
        gain: float | None = None,
        v_max: float | None = None,
    ) -> None:
        self.hidden_capacity = boolean("hidden_capacity", hidden_capacity)
        self.tau = optional_positive_number("tau", tau)
        self.gain = optional_positive_number("gain", gain)
        self.v_max = optional_positive_number("v_max", v_max)
        self._hidden = _HiddenCopies()

    def __repr__(self) -> str:
        return _settings_repr(self, "hidden_capacity", "tau", "gain", "v_max")

    def _velocities(self, cov: Coverage | BatchCoverage, positions, dt, v_max) -> np.ndarray:
        return lloyd_velocities(cov, positions, dt, v_max, self.gain)

    def compute(self, scenario: Scenario, positions, previous_velocities=None) -> ControlOutput:
        """Move each robot towards its mass-weighted centroid; see the class docstring."""
        positions, _ = _check_inputs(scenario, positions, previous_velocities)
        seen = scenario.hidden() if self.hidden_capacity else scenario
        cov = evaluate(seen, positions, tau=self.tau)
        v_max = scenario.v_max if self.v_max is None else self.v_max
        u = self._velocities(cov, positions, scenario.dt, v_max)
        return ControlOutput(velocities=u, coverage=None if self.hidden_capacity else cov, tau=self.tau)

    def compute_batch(
        self,
        batch: ScenarioBatch,
        positions,
        previous_velocities=None,
        *,
        seen: ScenarioBatch | None = None,
        num_threads: int | None = None,
    ) -> ControlOutput:
        """`compute` of every copy, from one compiled evaluation; ``seen`` as for
        `QPController.compute_batch`."""
        if type(self).compute is not LloydController.compute:  # a subclass's own step: run it per copy
            return super().compute_batch(batch, positions, previous_velocities, num_threads=num_threads)
        positions, _ = _check_batch(batch, positions, previous_velocities)
        seen, true = _seen(self, batch, seen)
        cov = evaluate_batch(seen, positions, tau=self.tau, num_threads=num_threads)
        v_max = _per_copy(batch, "v_max") if self.v_max is None else np.full(batch.num_copies, self.v_max)
        u = self._velocities(cov, positions, _per_copy(batch, "dt")[:, None, None], v_max[:, None, None])
        u[np.arange(batch.max_robots)[None, :] >= batch.num_robots[:, None]] = 0.0  # padding slots
        return ControlOutput(velocities=u, coverage=cov if true else None, tau=self.tau)


class StationaryController(Controller):
    """Every robot stays where it is (``u = 0``): the do-nothing reference."""

    def __repr__(self) -> str:
        return "StationaryController()"

    def compute(self, scenario: Scenario, positions, previous_velocities=None) -> ControlOutput:
        """Zero velocities."""
        positions, _ = _check_inputs(scenario, positions, previous_velocities)
        return ControlOutput(velocities=np.zeros_like(positions))


class RandomController(Controller):
    """Velocities drawn uniformly from the speed disc ``|u| <= v_max``, independently per step.

    All randomness comes from the generator built from ``seed`` (never global state);
    `reset()` rewinds it to its state at construction, `reset(seed)` re-seeds it. Robots in no
    partition stay put, as for every controller.

    Args:
        seed: int, `np.random.SeedSequence` or `np.random.Generator` (required).
        v_max: disc radius; None uses ``scenario.v_max``.
    """

    def __init__(self, seed, *, v_max: float | None = None) -> None:
        if seed is None:
            raise TypeError(
                "seed must be an int, SeedSequence or Generator, got None "
                "(RandomController never uses unseeded randomness)"
            )
        self.rng = seeded_generator("seed", seed)
        self._initial = copy.deepcopy(self.rng)
        self.v_max = optional_positive_number("v_max", v_max)

    def __repr__(self) -> str:
        return f"RandomController(v_max={self.v_max})"

    def reset(self, seed=None) -> None:
        """Rewind the generator (``seed=None``) or re-seed it."""
        self.rng = copy.deepcopy(self._initial) if seed is None else seeded_generator("seed", seed)

    def compute(self, scenario: Scenario, positions, previous_velocities=None) -> ControlOutput:
        """Uniform samples from the disc of radius ``v_max`` (area-uniform: radius ~ sqrt)."""
        positions, _ = _check_inputs(scenario, positions, previous_velocities)
        n = len(positions)
        v_max = scenario.v_max if self.v_max is None else self.v_max
        radius = v_max * np.sqrt(self.rng.random(n))
        angle = 2.0 * np.pi * self.rng.random(n)
        u = radius[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
        u = np.where(np.any(scenario.membership, axis=0)[:, None], u, 0.0)  # eq. (5): in a partition
        return ControlOutput(velocities=u)
