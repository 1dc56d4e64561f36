"""Trials of the paper's experiments: specification, parallel runner, summaries, claim check.

A trial is one simulation (`supply_env.simulate`) of one scenario draw under one controller
setting. Trials are pure functions of their `TrialSpec`, so they run in any order, in any
process, and give the same numbers.
"""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from supply_env.control.controllers import ALPHAS, Controller, LloydController, QPController
from supply_env.control.safety import CollisionAvoidance
from supply_env.control.simulation import Trajectory, pairwise_min_distance, project_to_region, simulate, simulate_batch
from supply_env.maths.coverage import evaluate
from supply_env.problem import scenarios
from supply_env.problem.scenario import Scenario
from supply_env.utils.files import atomic_write_text, complete_lines
from supply_env.utils.validation import positive_int

__all__ = [
    "TrialSpec",
    "build_scenario",
    "build_controller",
    "run_trial",
    "run_trial_batch",
    "batch_key",
    "run_trials",
    "quartiles",
    "paired_summary",
    "bootstrap_intervals",
    "compare_to_lloyd",
    "hardware_claim",
]

CAPACITIES = ("known", "hidden")
CONTROLLERS = ("qp", "lloyd")


@dataclass(frozen=True)
class TrialSpec:
    """One simulation of the reproduction.

    Attributes:
        scenario: 1 or 2 (Table I, drawn with ``seed``) or ``"hardware1"`` / ``"hardware2"``.
        trial: trial index (labels only).
        seed: seed of the scenario draw (unused for the hardware experiments).
        capacity: ``"known"`` (the paper's controller) or ``"hidden"`` (Hidden Capacity baseline).
        steps: simulated steps of ``dt`` (the scenario's, 0.1 s).
        tau: quadrature accuracy for both the controller and the reported cost.
        safety_distance: ``r`` of `supply_env.control.safety.CollisionAvoidance`, or None (off).
        cost_every: record ``J`` at least every this many steps (see `simulate`).
        keep_trajectory: return the whole `Trajectory` (for figures), not only summaries.
        perturbation: standard deviation (m) of a Gaussian nudge of the initial positions,
            drawn from ``perturbation_seed`` (sensitivity checks; 0 = none).
        perturbation_seed: seed of that nudge.
        min_start_distance: if > 0, initial positions with a pair closer than this are
            redrawn (uniformly in the region, from a stream derived from ``seed``) until every
            pair is at least this far apart; the rest of the draw is kept. The collision-
            avoidance experiment uses it: a barrier keeps a safe start safe, but no controller
            can undo a start that already violates it.
        controller: ``"qp"`` (eq. 10, the paper's) or ``"lloyd"`` (move to the mass-weighted
            centroid, `supply_env.control.controllers.LloydController`).
        alpha, alpha_gain: the QP's class-K function (`QPController`): ``"cbrt"`` (the
            paper's) or ``"linear"`` with its gain.
        sigma: the density's width sigma of eq. (6), replacing the scenario's (None: keep it;
            the hardware experiments' sigma is not stated in the paper).
    """

    scenario: int | str
    trial: int
    seed: int
    capacity: str
    steps: int
    tau: float | None
    safety_distance: float | None = None
    cost_every: int = 1
    keep_trajectory: bool = False
    perturbation: float = 0.0
    perturbation_seed: int = 0
    min_start_distance: float = 0.0
    controller: str = "qp"
    alpha: str = "cbrt"
    alpha_gain: float | None = None
    sigma: float | None = None

    def __post_init__(self) -> None:
        if self.scenario not in (1, 2, "hardware1", "hardware2"):
            raise ValueError(f"scenario must be 1, 2, 'hardware1' or 'hardware2', got {self.scenario!r}")
        if self.capacity not in CAPACITIES:
            raise ValueError(f"capacity must be one of {CAPACITIES}, got {self.capacity!r}")
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, got {self.controller!r}")
        if self.alpha not in ALPHAS:
            raise ValueError(f"alpha must be one of {ALPHAS}, got {self.alpha!r}")
        if self.sigma is not None and not (np.isfinite(self.sigma) and self.sigma > 0):
            raise ValueError(f"sigma must be a positive number or None, got {self.sigma!r}")


def build_scenario(spec: TrialSpec) -> Scenario:
    """The scenario of a trial: a Table I draw with the trial's seed, or a hardware setup."""
    if spec.scenario in (1, 2):
        scenario = scenarios.paper(spec.scenario, seed=spec.seed)
    else:
        scenario = scenarios.hardware(int(str(spec.scenario)[-1]))
    if spec.sigma is not None:
        scenario = scenario.replace(sigma=float(spec.sigma))
    if spec.perturbation > 0:
        rng = np.random.default_rng(spec.perturbation_seed)
        nudged = scenario.positions + spec.perturbation * rng.normal(size=scenario.positions.shape)
        scenario = scenario.replace(positions=project_to_region(scenario.region, nudged))
    if spec.min_start_distance > 0 and pairwise_min_distance(scenario.positions[None])[0] < spec.min_start_distance:
        scenario = scenario.replace(positions=_spread_positions(scenario, spec.min_start_distance, spec.seed))
    return scenario


def _spread_positions(scenario: Scenario, distance: float, seed: int, attempts: int = 10_000) -> np.ndarray:
    """Uniform positions in the region's bounding box, rejected until inside and pairwise >= distance."""
    rng = np.random.default_rng([seed, 1])  # a stream of its own: the Table I draw is unchanged
    lo, hi = scenario.region.min(axis=0), scenario.region.max(axis=0)
    for _ in range(attempts):
        p = rng.uniform(lo, hi, scenario.positions.shape)
        if np.all(scenario.contains(p)) and pairwise_min_distance(p[None])[0] >= distance:
            return p
    raise RuntimeError(f"no start with all {scenario.num_robots} robots {distance} m apart in {attempts} draws")


def build_controller(spec: TrialSpec) -> Controller:
    """The trial's controller: the paper's QP (with its alpha, capacity setting, safety layer) or Lloyd."""
    hidden = spec.capacity == "hidden"
    if spec.controller == "lloyd":
        return LloydController(hidden_capacity=hidden, tau=spec.tau)
    safety = None if spec.safety_distance is None else CollisionAvoidance(spec.safety_distance)
    return QPController(
        hidden_capacity=hidden, tau=spec.tau, collision_avoidance=safety, alpha=spec.alpha, alpha_gain=spec.alpha_gain
    )


def run_trial(spec: TrialSpec) -> dict:
    """Simulate one trial; returns a flat row of results (plus ``"trajectory"`` if kept)."""
    scenario = build_scenario(spec)
    start = time.perf_counter()
    trajectory = simulate(scenario, build_controller(spec), spec.steps, tau=spec.tau, cost_every=spec.cost_every)
    return trial_row(spec, scenario, trajectory, time.perf_counter() - start)


def batch_key(spec: TrialSpec) -> tuple | None:
    """Trials with the same key can be simulated together (`run_trial_batch`); None for a
    trial `simulate_batch` does not cover (collision avoidance)."""
    if spec.safety_distance is not None:
        return None
    return (spec.controller, spec.capacity, spec.steps, spec.tau, spec.alpha, spec.alpha_gain)


def run_trial_batch(specs: list[TrialSpec]) -> list[dict]:
    """`run_trial` of trials sharing one `batch_key`, simulated side by side as copies
    (`supply_env.control.simulation.simulate_batch`): the same rows, except ``wall_time_s``,
    which is the batch's wall time shared equally among its trials."""
    keys = {batch_key(spec) for spec in specs}
    if None in keys or len(keys) != 1:
        raise ValueError(f"run_trial_batch needs trials of one batch_key, got {sorted(map(str, keys))}")
    first = specs[0]
    built = [build_scenario(spec) for spec in specs]
    start = time.perf_counter()
    trajectories = simulate_batch(
        built,
        first.controller,
        first.steps,
        hidden_capacity=first.capacity == "hidden",
        tau=first.tau,
        controller_tau=first.tau,
        alpha=first.alpha,
        alpha_gain=1.0 if first.alpha_gain is None else first.alpha_gain,
        cost_every=[spec.cost_every for spec in specs],
    )
    wall = (time.perf_counter() - start) / len(specs)
    return [trial_row(spec, sc, traj, wall) for spec, sc, traj in zip(specs, built, trajectories)]


def trial_row(spec: TrialSpec, scenario: Scenario, trajectory: Trajectory, wall: float) -> dict:
    """The flat result row of one simulated trial."""
    distances = trajectory.min_distance()
    path_length = np.sum(np.linalg.norm(np.diff(trajectory.positions, axis=0), axis=-1), axis=0)
    row = {
        **{
            k: v
            for k, v in asdict(spec).items()
            if k not in ("keep_trajectory", "perturbation", "perturbation_seed", "min_start_distance")
        },
        "num_robots": scenario.num_robots,
        "num_demands": scenario.num_demands,
        "initial_cost": float(trajectory.total_cost[0]),
        "final_cost": trajectory.final_cost,
        "initial_min_distance": float(distances[0]),
        "min_distance": float(distances.min()),
        # robots whose whole path is shorter than 1 % of the region's diameter
        "robots_stalled": int(np.sum(path_length < 0.01 * scenario.diameter)),
        "total_supply": float(scenario.supplies.sum()),
        "total_demand": float(scenario.demands.sum()),
        "wall_time_s": wall,
    }
    if spec.min_start_distance > 0:  # was the trial's own draw replaced by a spread-out start?
        original = build_scenario(replace(spec, min_start_distance=0.0))
        row["start_redrawn"] = bool(pairwise_min_distance(original.positions[None])[0] < spec.min_start_distance)
    if spec.keep_trajectory:
        row["trajectory"] = trajectory
    return row


def _worker_init() -> None:
    # one BLAS thread per worker: the arrays are small and the workers already fill the cores
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def _spec_key(spec: TrialSpec) -> str:
    return json.dumps(asdict(spec), sort_keys=True)


def _load_checkpoint(path: Path | None) -> dict[str, dict]:
    """Finished trials of a checkpoint file; a line cut by a kill (no newline yet) is ignored."""
    if path is None:
        return {}
    lines = complete_lines(path)
    if path.is_file() and not path.read_text().endswith("\n") and path.stat().st_size:
        atomic_write_text(path, "".join(line + "\n" for line in lines))  # drop the cut line before appending
    done = {}
    for line in lines:
        if line.strip():
            entry = json.loads(line)
            done[entry["spec"]] = entry["row"]
    return done


def run_trials(
    specs: list[TrialSpec],
    workers: int = 1,
    desc: str = "trials",
    progress: bool = True,
    checkpoint: Path | None = None,
    batch: int = 1,
) -> list[dict]:
    """Run trials in ``workers`` processes (1: in this process) with a tqdm progress bar.

    Results come back in the order of ``specs`` whatever order they finish in. With a
    ``checkpoint`` (a JSON-lines file) every finished trial is appended to it and trials
    already in it (same spec, field for field) are not run again; trials that keep their
    trajectory are always run.

    ``batch`` > 1 simulates up to that many trials of the same setting (`batch_key`) together
    in this process (`run_trial_batch`: one compiled coverage call per step for all of them,
    on numba's threads), with the same rows as one at a time; trials it does not cover
    (collision avoidance) still run one by one in ``workers`` processes.
    """
    from tqdm.auto import tqdm

    positive_int("workers", workers, minimum=1)
    results: list[dict | None] = [None] * len(specs)
    done = _load_checkpoint(checkpoint)
    for k, spec in enumerate(specs):
        if not spec.keep_trajectory and _spec_key(spec) in done:
            results[k] = done[_spec_key(spec)]
    todo = [k for k in range(len(specs)) if results[k] is None]
    if checkpoint is not None and len(todo) < len(specs):
        print(f"note: {len(specs) - len(todo)} of {len(specs)} trials already done ({checkpoint.name})", flush=True)

    def finished(k: int, row: dict) -> None:
        results[k] = row
        if checkpoint is not None and not specs[k].keep_trajectory:
            with checkpoint.open("a") as handle:
                handle.write(json.dumps({"spec": _spec_key(specs[k]), "row": row}) + "\n")
        bar.update()

    bar = tqdm(total=len(specs), initial=len(specs) - len(todo), desc=desc, disable=not progress, unit="sim")
    positive_int("batch", batch, minimum=1)
    if batch > 1:
        groups: dict[tuple, list[int]] = {}
        for k in todo:
            key = batch_key(specs[k])
            if key is not None:
                groups.setdefault(key, []).append(k)
        for members in groups.values():
            for start in range(0, len(members), batch):
                chunk = members[start : start + batch]
                for k, row in zip(chunk, run_trial_batch([specs[k] for k in chunk])):
                    finished(k, row)
        todo = [k for k in todo if results[k] is None]
    if workers == 1:
        for k in todo:
            finished(k, run_trial(specs[k]))
    else:
        import multiprocessing

        # slowest first (hidden capacity evaluates twice per step; scenario 2 has more cells)
        order = sorted(todo, key=lambda k: (specs[k].capacity != "hidden", specs[k].scenario != 2, k))
        context = multiprocessing.get_context("fork" if os.name == "posix" else "spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_worker_init) as pool:
            futures = {pool.submit(run_trial, specs[k]): k for k in order}
            for future in as_completed(futures):
                finished(futures[future], future.result())
    bar.close()
    missing = [k for k, row in enumerate(results) if row is None]
    if missing:  # every future has finished or raised by now
        raise RuntimeError(f"trials {missing} returned no result")
    return [row for row in results if row is not None]


# --------------------------------------------------------------------------------------------
# Summaries
# --------------------------------------------------------------------------------------------
def quartiles(values) -> dict:
    """Median and quartiles (numpy's default linear interpolation) of finite values."""
    values = np.asarray(values, dtype=np.float64)
    q1, median, q3 = np.percentile(values, [25, 50, 75])
    return {"n": int(values.size), "median": float(median), "q1": float(q1), "q3": float(q3)}


def paired_summary(known, hidden, *, rng: np.random.Generator | None = None, resamples: int = 10_000) -> dict:
    """Paired comparison of final costs from the same initial states.

    Returns the quartiles of each, the fraction of pairs where known < hidden (ties count
    half), the median ratio hidden / known, and the two-sided Wilcoxon signed-rank p-value of
    the log ratio (None when fewer than 2 pairs). With a generator ``rng``, also ``"ci"``: the
    bootstrap 95 % intervals of `bootstrap_intervals`.
    """
    known = np.asarray(known, dtype=np.float64)
    hidden = np.asarray(hidden, dtype=np.float64)
    if known.shape != hidden.shape:
        raise ValueError(f"known and hidden must pair up, got shapes {known.shape} and {hidden.shape}")
    wins = np.mean(np.where(known < hidden, 1.0, np.where(known == hidden, 0.5, 0.0)))
    log_ratio = np.log(hidden / known)
    p_value = None
    if known.size >= 2 and np.any(log_ratio != 0):
        from scipy.stats import wilcoxon

        p_value = float(wilcoxon(log_ratio).pvalue)  # pyright: ignore[reportAttributeAccessIssue]  (scipy's stub returns a bare tuple type)
    return {
        "known": quartiles(known),
        "hidden": quartiles(hidden),
        "known_wins": float(wins),
        "median_ratio_hidden_over_known": float(np.exp(np.median(log_ratio))),
        "wilcoxon_p": p_value,
        **({} if rng is None else {"ci": bootstrap_intervals(known, hidden, rng, resamples)}),
    }


def bootstrap_intervals(known, hidden, rng: np.random.Generator, resamples: int = 10_000, level: float = 0.95) -> dict:
    """Percentile bootstrap intervals of the paired statistics of `paired_summary`.

    The pairs (same initial state) are resampled with replacement, ``resamples`` times, from
    ``rng`` (all the randomness): each resample gives the median of known, the median of
    hidden, the median ratio hidden / known and the fraction of pairs with known < hidden.
    Returns ``{statistic: [low, high]}``, the ``(1 - level) / 2`` and ``(1 + level) / 2``
    quantiles of the resampled statistic.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy Generator, got {type(rng).__name__}")
    known = np.asarray(known, dtype=np.float64)
    hidden = np.asarray(hidden, dtype=np.float64)
    n = known.size
    index = rng.integers(0, n, size=(resamples, n))
    wins = np.where(known < hidden, 1.0, np.where(known == hidden, 0.5, 0.0))
    samples = {
        "known_median": np.median(known[index], axis=1),
        "hidden_median": np.median(hidden[index], axis=1),
        "median_ratio_hidden_over_known": np.exp(np.median(np.log(hidden / known)[index], axis=1)),
        "known_wins": wins[index].mean(axis=1),
    }
    tails = [50.0 * (1.0 - level), 50.0 * (1.0 + level)]
    return {name: [float(x) for x in np.percentile(v, tails)] for name, v in samples.items()}


def compare_to_lloyd(qp_rows: list[dict], lloyd_rows: list[dict], factor: float = 10.0) -> dict:
    """Trials where the QP's final cost is more than ``factor`` times Lloyd's on the same draw.

    Rows pair up by trial. Returns the fraction of such trials, their indices, and the medians
    of what distinguishes them (team size, stalled robots, initial cost, supply over demand)
    for those trials and for the rest.
    """
    lloyd = {r["trial"]: r for r in lloyd_rows}
    pairs = [(r, lloyd[r["trial"]]) for r in qp_rows if r["trial"] in lloyd]
    ratio = np.array([q["final_cost"] / max(l["final_cost"], np.finfo(float).tiny) for q, l in pairs])
    bad = ratio > factor

    def medians(mask) -> dict:
        chosen = [q for (q, _), m in zip(pairs, mask) if m]
        if not chosen:
            return {}
        return {
            "trials": len(chosen),
            "num_robots": float(np.median([q["num_robots"] for q in chosen])),
            "qp_robots_stalled": float(np.median([q["robots_stalled"] for q in chosen])),
            "initial_cost": float(np.median([q["initial_cost"] for q in chosen])),
            "supply_over_demand": float(np.median([q["total_supply"] / q["total_demand"] for q in chosen])),
            "qp_final_cost": float(np.median([q["final_cost"] for q in chosen])),
        }

    return {
        "factor": factor,
        "pairs": len(pairs),
        "fraction_above": float(bad.mean()) if pairs else float("nan"),
        "trials_above": [int(q["trial"]) for (q, _), b in zip(pairs, bad) if b],
        "median_ratio_qp_over_lloyd": float(np.exp(np.median(np.log(ratio)))) if pairs else float("nan"),
        "above": medians(bad),
        "rest": medians(~bad),
    }


def hardware_claim(trajectory: Trajectory, tau: float | None = None) -> dict:
    """Check the paper's hardware claim (docs/maths.md §10) on a simulated hardware experiment.

    The claim: the robot with the largest supply ends at the centroid of the larger demand.
    It "holds" here when, at the final step, that robot's nearest centroid (over its
    partitions) belongs to the larger demand's partition, it is nearer to the larger demand's
    location than to any other demand location, and it has covered at least half of its
    initial distance to it (so a robot that stayed in the middle does not pass by a hair).
    Distances are returned so a reader can judge how clearly.
    """
    scenario = trajectory.scenario
    robot = int(np.argmax(scenario.supplies.sum(axis=1)))
    larger = int(np.argmax(scenario.demands.sum(axis=1)))
    final = trajectory.positions[-1]
    cov = evaluate(scenario, final, tau=tau)
    members = np.flatnonzero(cov.member[:, robot])
    to_centroid = np.linalg.norm(cov.centroid[:, robot] - final[robot], axis=1)
    to_demand = np.linalg.norm(scenario.demand_locations - final[robot], axis=1)
    nearest_centroid = int(members[np.argmin(to_centroid[members])])
    nearest_demand = int(np.argmin(to_demand))
    start_to_demand = np.linalg.norm(scenario.demand_locations - trajectory.positions[0][robot], axis=1)
    return {
        "experiment": scenario.name,
        "robot": robot,
        "robot_supply": float(scenario.supplies[robot].sum()),
        "larger_demand": larger,
        "final_position": final[robot].tolist(),
        "distance_to_centroids": to_centroid.tolist(),
        "distance_to_demands": to_demand.tolist(),
        "initial_distance_to_demands": start_to_demand.tolist(),
        "nearest_centroid": nearest_centroid,
        "nearest_demand": nearest_demand,
        "holds": bool(
            nearest_centroid == larger
            and nearest_demand == larger
            and to_demand[larger] <= 0.5 * start_to_demand[larger]
        ),
        "final_cost": trajectory.final_cost,
        "initial_cost": float(trajectory.total_cost[0]),
    }
