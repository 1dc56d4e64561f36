"""Reproduce the paper's experiments: ``supply-env reproduce [options]``.

Parts (``--parts``, default all but ``tau``):

* ``fig2``     -- ``--trials`` (paper: 50) trials of each Table I scenario, each simulated with
  known and with hidden capacities from the same initial state, and with Lloyd (known
  capacities) from the same state; box plots of the final cost ``J``, a CSV of every trial,
  and a summary (median, quartiles, paired fraction of trials where known beats hidden,
  Wilcoxon signed-rank p-value, bootstrap 95 % intervals on the medians, the paired ratio and
  the fraction, from a generator seeded by ``--seed``; the trials where the QP ends more than
  10x above Lloyd on the same draw).
* ``fig3``     -- the final configurations and cost curves of one trial per scenario (trial 0
  of ``fig2``, re-used when ``fig2`` ran too).
* ``hardware`` -- the hardware experiments 1 and 2 (Figs. 1 and 4) and a check of the paper's
  claim that the robot with the largest supply ends at the centroid of the larger demand,
  for the QP with the paper's ``alpha = cbrt``, the QP with linear alpha (``--alpha-gain``),
  Lloyd, and the QP with cbrt at each ``--hardware-sigmas`` reading of the unstated sigma;
  final configurations and cost curves (Fig. 4 style) per experiment.
* ``safety``   -- the first ``--safety-trials`` trials of each scenario with and without collision
  avoidance (`supply_env.control.safety`) from the same start, with every pair at least ``r`` apart
  (a Table I draw that puts two robots closer has its positions redrawn): minimum distance
  seen and final cost, known vs hidden, with and without it.
* ``delivery`` -- beyond the paper (not run by default): supplies are handed over and demands
  used up (`supply_env.control.delivery`); time to meet all demand and demand left at the horizon
  for QP, QP-hidden, Lloyd and random over ``--trials`` episodes of each Table I scenario, or
  of the ``--scenario`` file's scenario (`supply_env.baselines.delivery`).
* ``tau``      -- the quadrature check that justifies ``--tau``: errors of ``J`` and of the
  controller's velocities at candidate ``tau`` values against a tight reference, and how a
  trial's final ``J`` moves under the change of tau compared with a 1e-9 m nudge of its start.

Every result goes to ``--out`` (default ``results/``, git-ignored) together with the exact
command line and the resolved configuration (``config.json``).
"""

from __future__ import annotations

import csv
import json
import platform
import shlex
import sys
import time
import typing
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import tyro

from supply_env.problem.scenario_files import load_scenario
from supply_env.utils.files import atomic_path, atomic_write_text
from supply_env.utils.flags import ConfigError, Flag
from supply_env.utils.flags import parse as parse_flags

from . import delivery, figures
from .experiments import (
    TrialSpec,
    compare_to_lloyd,
    hardware_claim,
    paired_summary,
    quartiles,
    run_trials,
)

Part = Literal["fig2", "fig3", "hardware", "safety", "tau", "delivery"]
PARTS: tuple[str, ...] = typing.get_args(Part)
DEFAULT_PARTS: tuple[Part, ...] = ("fig2", "fig3", "hardware", "safety")

#: Quadrature accuracy of the reproduction (the ``tau`` part measures it): at 16 the cost is
#: within 4e-6 and the controller's velocities within 6e-4 v_max of a tight reference on states
#: along the paper's trajectories, while at 24 the velocity error reaches 1e-2 v_max.
TRIAL_TAU = 16.0


@dataclass(frozen=True)
class Config:
    """Reproduce Figs. 1-4 of Coffey & Pierson (Table I scenarios, hardware experiments) with the
    QP controller and the Hidden Capacity baseline."""

    parts: tuple[Part, ...] = DEFAULT_PARTS
    """Which experiments to run."""
    trials: int = 50
    """Trials per scenario (paper: 50)."""
    steps: int = 500
    """Steps of dt = 0.1 s per simulation (500 = 50 s)."""
    hardware_steps: int = 1000
    """Steps for the hardware experiments (1000 = 100 s)."""
    tau: float | None = TRIAL_TAU
    """Quadrature accuracy for controller and cost (larger = coarser); 0 or none: evaluate's default."""
    seed: int = 0
    """Trial t draws its scenario with seed + t."""
    workers: int = 1
    """Worker processes."""
    batch: int = 16
    """Simulate up to this many trials of one setting together (one compiled coverage call per step for all of them, on numba's threads; the same results as one at a time; 1: one at a time in --workers processes; collision-avoidance trials always run one at a time)."""
    out: Annotated[Path, tyro.conf.arg(aliases=("--out-dir",))] = Path("results")
    """Output folder (results, the command line in command.txt, the resolved options in config.json)."""
    cost_every: int = 10
    """Record J of hidden-capacity runs every this many steps (known capacity: every step for free); trial 0 always every step."""
    safety_distance: float = 0.1
    """Collision-avoidance distance r in metres (safety part)."""
    safety_trials: int = 20
    """Trials per scenario (safety part)."""
    tau_candidates: tuple[float, ...] = (12.0, 16.0, 24.0, 32.0)
    """Coarse tau values to compare with the default (tau part)."""
    tau_trials: int = 4
    """Trials per scenario whose states the tau part samples."""
    bootstrap: int = 10_000
    """Bootstrap resamples for the Fig. 2 intervals."""
    alpha_gain: float = 1.0
    """Gain of the linear alpha in the hardware part, 1/s."""
    hardware_sigmas: tuple[float, ...] = ()
    """Readings of the hardware experiments' unstated sigma to run with the paper's QP (none by default)."""
    tau_sensitivity: Flag = True
    """Tau part: besides the per-state errors, the trajectory-sensitivity simulations (--no-tau-sensitivity: false)."""
    progress: Annotated[Flag, tyro.conf.arg(aliases=("--progress-bar",))] = True
    """Progress bars, as --progress-bar of train and evaluate (--no-progress: false)."""
    resume: Flag = False
    """Re-use the finished trials recorded in --out/checkpoint_*.jsonl by an interrupted run with the same settings (delete them after code changes)."""
    scenario: Path | None = None
    """A scenario file (YAML or JSON, docs/scenario_files.md) for the delivery part, instead of Table I scenarios 1 and 2."""


#: spellings of false that the command has always taken
_NO_FLAGS = {"--no-progress": "--progress=false", "--no-tau-sensitivity": "--tau-sensitivity=false"}


def parse_args(argv: list[str] | None) -> Config:
    """The options of ``argv`` (default ``sys.argv[1:]``), checked; bad input raises `ConfigError`."""
    argv = [_NO_FLAGS.get(arg, arg) for arg in (sys.argv[1:] if argv is None else argv)]
    cfg = parse_flags(Config, argv, prog="supply-env reproduce")
    return validate(
        replace(cfg, parts=tuple(dict.fromkeys(cfg.parts)), tau=None if cfg.tau == 0 else cfg.tau)  # 0: the default
    )


def validate(cfg: Config) -> Config:
    """Range checks of ``cfg`` (each error names the flag); returns ``cfg``."""

    def check(ok: bool, name: str, requirement: str) -> None:
        if not ok:
            value = getattr(cfg, name)
            raise ConfigError(
                f"--{name.replace('_', '-')} {requirement}, got {list(value) if isinstance(value, tuple) else value}"
            )

    check(len(cfg.parts) > 0, "parts", f"must name at least one of {PARTS}")
    if cfg.scenario is not None:
        if "delivery" not in cfg.parts:
            raise ConfigError("--scenario applies to the delivery part only; add --parts delivery")
        try:
            load_scenario(cfg.scenario, rng=np.random.default_rng(0))
        except (OSError, ValueError, TypeError) as error:
            raise ConfigError(f"--scenario: {error}") from None
    counts = ("trials", "steps", "hardware_steps", "workers", "batch", "cost_every", "safety_trials", "tau_trials")
    for name in (*counts, "bootstrap"):
        check(getattr(cfg, name) >= 1, name, "must be >= 1")
    check(cfg.tau is None or (cfg.tau > 0 and np.isfinite(cfg.tau)), "tau", "must be >= 0")
    check(cfg.safety_distance > 0, "safety_distance", "must be > 0")
    check(all(t > 0 for t in cfg.tau_candidates), "tau_candidates", "must be > 0")
    check(bool(np.isfinite(cfg.alpha_gain)) and cfg.alpha_gain > 0, "alpha_gain", "must be > 0")
    check(all(np.isfinite(x) and x > 0 for x in cfg.hardware_sigmas), "hardware_sigmas", "must be > 0")
    return cfg


# --------------------------------------------------------------------------------------------
def _write_csv(path: Path, rows: list[dict]) -> None:
    fields = [k for k in rows[0] if k not in ("trajectory", "cost_curve")]
    with atomic_path(path) as tmp, tmp.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def _checkpoint(cfg: Config, part: str) -> Path:
    """The part's checkpoint file; emptied unless --resume."""
    path = cfg.out / f"checkpoint_{part}.jsonl"
    if not cfg.resume and path.exists():
        path.unlink()
    return path


def _specs(cfg: Config, scenario: int, trials: range, capacity: str, **extra) -> list[TrialSpec]:
    return [
        TrialSpec(
            scenario=scenario,
            trial=t,
            seed=cfg.seed + t,
            capacity=capacity,
            steps=cfg.steps,
            tau=cfg.tau,
            cost_every=1 if t == 0 else cfg.cost_every,
            keep_trajectory=t == 0,
            **extra,
        )
        for t in trials
    ]


def run_fig2(cfg: Config, report: dict) -> list[dict]:
    specs = [s for sc in (1, 2) for cap in ("known", "hidden") for s in _specs(cfg, sc, range(cfg.trials), cap)]
    lloyd = [
        TrialSpec(**{**s.__dict__, "controller": "lloyd", "keep_trajectory": False, "cost_every": cfg.cost_every})
        for sc in (1, 2)
        for s in _specs(cfg, sc, range(cfg.trials), "known")
    ]
    start = time.perf_counter()
    all_rows = run_trials(
        specs + lloyd,
        cfg.workers,
        desc="Fig. 2 simulations",
        progress=cfg.progress,
        checkpoint=_checkpoint(cfg, "fig2"),
        batch=cfg.batch,
    )
    wall = time.perf_counter() - start
    rows, lloyd_rows = all_rows[: len(specs)], all_rows[len(specs) :]
    _write_csv(cfg.out / "fig2_trials.csv", all_rows)
    summary = {}
    for sc in (1, 2):
        known = [r["final_cost"] for r in rows if r["scenario"] == sc and r["capacity"] == "known"]
        hidden = [r["final_cost"] for r in rows if r["scenario"] == sc and r["capacity"] == "hidden"]
        rng = np.random.default_rng([cfg.seed, sc])  # the bootstrap's only randomness
        summary[f"scenario{sc}"] = paired_summary(known, hidden, rng=rng, resamples=cfg.bootstrap)
        summary[f"scenario{sc}"]["lloyd"] = compare_to_lloyd(
            [r for r in rows if r["scenario"] == sc and r["capacity"] == "known"],
            [r for r in lloyd_rows if r["scenario"] == sc],
        )
        summary[f"scenario{sc}"]["lloyd"]["final_cost"] = quartiles(
            [r["final_cost"] for r in lloyd_rows if r["scenario"] == sc]
        )
    report["fig2"] = {
        "wall_time_s": wall,
        "simulations": len(specs) + len(lloyd),
        "workers": cfg.workers,
        "batch": cfg.batch,
        "summary": summary,
    }
    figures.fig2_boxplot(
        all_rows,
        cfg.out / "fig2_boxplot.png",
        title_note=f"{cfg.trials} trials per scenario, {cfg.steps} steps of 0.1 s, tau = {cfg.tau}",
        intervals={sc: summary[f"scenario{sc}"]["ci"] for sc in (1, 2)},
    )
    print(
        f"\nFig. 2: {len(specs) + len(lloyd)} simulations of {cfg.steps} steps in {wall:.1f} s wall time "
        f"with {cfg.workers} worker(s)"
    )
    return rows


def run_fig3(cfg: Config, report: dict, fig2_rows: list[dict] | None) -> None:
    if fig2_rows is None:
        specs = [s for sc in (1, 2) for cap in ("known", "hidden") for s in _specs(cfg, sc, range(1), cap)]
        fig2_rows = run_trials(specs, cfg.workers, desc="Fig. 3 simulations", progress=cfg.progress, batch=cfg.batch)
    report["fig3"] = {}
    for sc in (1, 2):
        runs = {r["capacity"]: r["trajectory"] for r in fig2_rows if r["scenario"] == sc and r["trial"] == 0}
        panels = [
            (f"{cap} capacity, t = {runs[cap].times[-1]:.0f} s", runs[cap].scenario, runs[cap].positions[-1])
            for cap in ("known", "hidden")
        ]
        curves = {f"{cap} capacity": (runs[cap].times, runs[cap].total_cost) for cap in ("known", "hidden")}
        path = cfg.out / f"fig3_scenario{sc}.png"
        try:
            figures.configuration_figure(
                panels,
                curves,
                path,
                tau=cfg.tau,
                title=f"Scenario {sc}, trial 0 (seed {cfg.seed}): final configurations and cost",
            )
        except (ImportError, AttributeError) as error:  # plotting helper missing or changed
            print(f"Fig. 3: configuration panels unavailable ({error}); cost plot only")
            figures.cost_curves(curves, path, title=f"Scenario {sc}, trial 0: cost over time")
        report["fig3"][f"scenario{sc}"] = {
            cap: {"final_cost": runs[cap].final_cost, "initial_cost": float(runs[cap].total_cost[0])}
            for cap in ("known", "hidden")
        }
        with atomic_path(cfg.out / f"fig3_scenario{sc}.npz") as tmp:
            np.savez_compressed(
                tmp,
                **{
                    f"{cap}_{k}": getattr(runs[cap], k)
                    for cap in ("known", "hidden")
                    for k in ("positions", "velocities", "total_cost")
                },
            )


def hardware_variants(cfg: Config) -> list[tuple[str, str, dict]]:
    """(key, label, TrialSpec fields) of the controllers and readings the hardware part runs."""
    gain = cfg.alpha_gain
    variants = [
        ("qp_cbrt", "QP, alpha = cbrt (paper)", {}),
        ("qp_linear", f"QP, alpha = {gain:g} x", {"alpha": "linear", "alpha_gain": gain}),
        ("lloyd", "Lloyd", {"controller": "lloyd"}),
    ]
    variants += [(f"qp_cbrt_sigma{x:g}", f"QP, cbrt, sigma = {x:g}", {"sigma": x}) for x in cfg.hardware_sigmas]
    return variants


def run_hardware(cfg: Config, report: dict) -> None:
    variants = hardware_variants(cfg)
    specs = [
        TrialSpec(
            scenario=f"hardware{e}",
            trial=0,
            seed=0,
            capacity="known",
            steps=cfg.hardware_steps,
            tau=cfg.tau,
            keep_trajectory=True,
            **fields,
        )
        for e in (1, 2)
        for _, _, fields in variants
    ]
    start = time.perf_counter()
    rows = run_trials(specs, cfg.workers, desc="hardware experiments", progress=cfg.progress, batch=cfg.batch)
    wall = time.perf_counter() - start
    claims = []
    for k, e in enumerate((1, 2)):
        group = rows[k * len(variants) : (k + 1) * len(variants)]
        panels, curves = [], {}
        for (key, label, _), row in zip(variants, group):
            traj = row["trajectory"]
            claim = hardware_claim(traj, tau=cfg.tau)
            claim.update(controller=key, label=label, sigma=float(traj.scenario.sigma))
            claims.append(claim)
            verdict = "claim holds" if claim["holds"] else "claim fails"
            panels.append((f"{label}: t = {traj.times[-1]:.0f} s, {verdict}", traj.scenario, traj.positions[-1]))
            curves[label] = (traj.times, traj.total_cost)
        figures.hardware_figure(
            panels,
            curves,
            cfg.out / f"hardware_experiment{e}.png",
            tau=cfg.tau,
            title=f"Hardware experiment {e} (Figs. 1/4), simulated: final configurations and cost",
        )
    report["hardware"] = {"wall_time_s": wall, "claims": claims}
    atomic_write_text(cfg.out / "hardware_claim.json", json.dumps(claims, indent=2))


def run_safety(cfg: Config, report: dict) -> None:
    # Both runs of a trial start from the same state, with every pair at least r apart: the
    # Table I draw where it already is, else positions redrawn (TrialSpec.min_start_distance).
    r = cfg.safety_distance
    trials = range(cfg.safety_trials)
    specs = [
        s
        for sc in (1, 2)
        for cap in ("known", "hidden")
        for s in _specs(cfg, sc, trials, cap, safety_distance=r, min_start_distance=r)
    ]
    specs = [TrialSpec(**{**s.__dict__, "keep_trajectory": False}) for s in specs]
    start = time.perf_counter()
    safe = run_trials(
        specs, cfg.workers, desc="collision avoidance", progress=cfg.progress, checkpoint=_checkpoint(cfg, "safety")
    )
    wall = time.perf_counter() - start
    plain_specs = [TrialSpec(**{**s.__dict__, "safety_distance": None}) for s in specs]
    plain = run_trials(
        plain_specs,
        cfg.workers,
        desc="same starts, no collision avoidance",
        progress=cfg.progress,
        checkpoint=_checkpoint(cfg, "safety_off"),
        batch=cfg.batch,
    )
    _write_csv(cfg.out / "safety_trials.csv", safe + plain)
    summary = {}
    for sc in (1, 2):
        entry = {}
        for cap in ("known", "hidden"):
            on = sorted((x for x in safe if x["scenario"] == sc and x["capacity"] == cap), key=lambda x: x["trial"])
            off = sorted((x for x in plain if x["scenario"] == sc and x["capacity"] == cap), key=lambda x: x["trial"])
            entry[cap] = {
                "trials": len(on),
                "starts_redrawn": int(sum(x["start_redrawn"] for x in on)),
                # 0 by construction (min_start_distance); kept as the check that it held
                "trials_starting_closer_than_r": int(sum(x["initial_min_distance"] < r for x in on)),
                "min_distance_on": float(min(x["min_distance"] for x in on)),
                "trials_below_r_on": int(sum(x["min_distance"] < r for x in on)),
                "min_distance_off": float(min(x["min_distance"] for x in off)),
                "trials_below_r_off": int(sum(x["min_distance"] < r for x in off)),
                "final_cost_on": quartiles([x["final_cost"] for x in on]),
                "final_cost_off": quartiles([x["final_cost"] for x in off]),
                "median_ratio_on_over_off": float(
                    np.exp(np.median(np.log([a["final_cost"] / b["final_cost"] for a, b in zip(on, off)])))
                ),
            }
        known_on = [x["final_cost"] for x in safe if x["scenario"] == sc and x["capacity"] == "known"]
        hidden_on = [x["final_cost"] for x in safe if x["scenario"] == sc and x["capacity"] == "hidden"]
        entry["known_wins_on"] = paired_summary(known_on, hidden_on)["known_wins"]
        summary[f"scenario{sc}"] = entry
    report["safety"] = {"wall_time_s": wall, "min_distance": r, "summary": summary}


def run_tau(cfg: Config, report: dict) -> None:
    """Quadrature accuracy check that justifies ``--tau``.

    1. Per evaluation: on states sampled along trajectories (t = 0, 10 %, 33 % and 100 % of
       ``min(--steps, 300)`` steps of ``--tau-trials`` trials per scenario), the relative error of ``J`` and the error of the
       controller's velocities (known and hidden capacity, in units of ``v_max``) at each
       candidate tau and at `evaluate`'s default, against a tight reference (tau = 2).
    2. Per trajectory: the final ``J`` of trial 0 at the default tau and at ``--tau``, next to
       its spread at ``--tau`` when the initial positions are nudged by 1e-9 m -- the
       controller's trajectories are sensitive, so a single trial's final ``J`` moves by more
       under a nudge than under the change of tau.
    """
    from supply_env.control.controllers import QPController
    from supply_env.control.simulation import simulate
    from supply_env.maths.coverage import evaluate

    from .experiments import build_scenario

    start = time.perf_counter()
    reference_tau = 2.0
    states = []
    horizon = min(cfg.steps, 300)
    for sc_id in (1, 2):
        for t in range(cfg.tau_trials):
            spec = TrialSpec(scenario=sc_id, trial=t, seed=cfg.seed + t, capacity="known", steps=horizon, tau=16.0)
            scenario = build_scenario(spec)
            traj = simulate(scenario, QPController(tau=16.0), horizon, tau=16.0)
            for step in sorted({0, horizon // 10, horizon // 3, horizon}):
                previous = traj.velocities[step - 1] if step > 0 else np.zeros((scenario.num_robots, 2))
                states.append((scenario, traj.positions[step], previous))

    def measure(tau):
        cost = [evaluate(sc, p, tau=tau).total_cost for sc, p, _ in states]
        known = [QPController(tau=tau).velocities(sc, p, v) for sc, p, v in states]
        hidden = [QPController(hidden_capacity=True, tau=tau).velocities(sc, p, v) for sc, p, v in states]
        return cost, known, hidden

    ref_cost, ref_known, ref_hidden = measure(reference_tau)
    table = []
    for tau in (None, *cfg.tau_candidates):
        t0 = time.process_time()
        cost, known, hidden = measure(tau)
        cpu = (time.process_time() - t0) / len(states)
        v = [sc.v_max for sc, _, _ in states]
        err_j = [abs(a - b) / b for a, b in zip(cost, ref_cost)]
        err_k = [np.abs(a - b).max() / s for a, b, s in zip(known, ref_known, v)]
        err_h = [np.abs(a - b).max() / s for a, b, s in zip(hidden, ref_hidden, v)]
        table.append(
            {
                "tau": "default" if tau is None else tau,
                "states": len(states),
                "J_rel_err_max": max(err_j),
                "J_rel_err_median": float(np.median(err_j)),
                "u_known_err_max": max(err_k),
                "u_hidden_err_max": max(err_h),
                "u_err_median": float(np.median(err_k + err_h)),
                "cpu_ms_per_state": 1e3 * cpu,
            }
        )
    _write_csv(cfg.out / "tau_accuracy.csv", table)
    report["tau"] = {"reference_tau": reference_tau, "accuracy": table, "sensitivity": []}
    if not cfg.tau_sensitivity:
        report["tau"]["wall_time_s"] = time.perf_counter() - start
        return

    specs = []
    for sc_id in (1, 2):
        for cap in ("known", "hidden"):
            base: dict[str, Any] = dict(
                scenario=sc_id, trial=0, seed=cfg.seed, capacity=cap, steps=cfg.steps, cost_every=50
            )
            specs.append(TrialSpec(**base, tau=None))
            specs += [
                TrialSpec(**base, tau=cfg.tau, perturbation=1e-9 * (k > 0), perturbation_seed=k) for k in range(4)
            ]
    rows = run_trials(specs, cfg.workers, desc="tau: trajectory sensitivity", progress=cfg.progress, batch=cfg.batch)
    sensitivity = []
    for k in range(0, len(rows), 5):
        group = rows[k : k + 5]
        nudged = [r["final_cost"] for r in group[1:]]
        sensitivity.append(
            {
                "scenario": group[0]["scenario"],
                "capacity": group[0]["capacity"],
                "final_cost_default_tau": group[0]["final_cost"],
                "final_cost_tau": group[1]["final_cost"],
                "nudged_min": min(nudged),
                "nudged_max": max(nudged),
            }
        )
    _write_csv(cfg.out / "tau_sensitivity.csv", sensitivity)
    report["tau"] = {
        "wall_time_s": time.perf_counter() - start,
        "reference_tau": reference_tau,
        "accuracy": table,
        "sensitivity": sensitivity,
    }


# --------------------------------------------------------------------------------------------
def summary_markdown(report: dict, cfg: Config) -> str:
    """The summary tables (Markdown) of whatever parts ran."""
    lines = []
    if "fig2" in report:
        lines += _fig2_lines(report["fig2"], cfg)
    if "hardware" in report:
        lines += _hardware_lines(report["hardware"], cfg)
    if "safety" in report:
        lines += _safety_lines(report["safety"], cfg)
    if "tau" in report:
        lines += _tau_lines(report["tau"], cfg)
    if "delivery" in report:
        lines += [report["delivery"]["markdown"]]
    return "\n".join(lines)


def _fig2_lines(f2: dict, cfg: Config) -> list[str]:
    """Fig. 2: the final-cost table and the quartiles / QP-against-Lloyd table."""
    lines = [
        f"Fig. 2 -- final cost J after {cfg.steps} steps of 0.1 s, {cfg.trials} trials per "
        f"scenario, tau = {cfg.tau} ({f2['simulations']} simulations, "
        f"{f2['wall_time_s']:.0f} s wall time with {f2['workers']} worker(s)); brackets: "
        f"bootstrap 95 % intervals ({cfg.bootstrap} paired resamples, seed {cfg.seed}):",
        "",
        "| scenario | known median [95 % CI] | hidden median [95 % CI] | median hidden/known [95 % CI] "
        "| known < hidden (paired) [95 % CI] | Wilcoxon p |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for sc in (1, 2):
        s = f2["summary"][f"scenario{sc}"]
        k, h, ci = s["known"], s["hidden"], s.get("ci", {})

        def interval(name, fmt=_fmt, ci=ci):
            return f"[{fmt(ci[name][0])}, {fmt(ci[name][1])}]" if name in ci else ""

        p = "n/a" if s["wilcoxon_p"] is None else f"{s['wilcoxon_p']:.2g}"
        lines.append(
            f"| {sc} | {_fmt(k['median'])} {interval('known_median')} | "
            f"{_fmt(h['median'])} {interval('hidden_median')} | "
            f"{s['median_ratio_hidden_over_known']:.3g} "
            f"{interval('median_ratio_hidden_over_known', lambda x: f'{x:.3g}')} | "
            f"{s['known_wins']:.0%} of {k['n']} {interval('known_wins', lambda x: f'{x:.0%}')} | {p} |"
        )
    lines += [
        "",
        "Quartiles [q1, q3] of the final cost, and the paper's QP (known capacities) against Lloyd "
        "from the same draws:",
        "",
        "| scenario | known [q1, q3] | hidden [q1, q3] | Lloyd median [q1, q3] | median QP/Lloyd "
        "| QP > 10x Lloyd | those trials: N, stalled robots, J(0), supply/demand (median) "
        "| other trials: same |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for sc in (1, 2):
        s = f2["summary"][f"scenario{sc}"]
        k, h, ll = s["known"], s["hidden"], s["lloyd"]
        lq = ll["final_cost"]

        def traits(d):
            if not d:
                return "none"
            return (
                f"{d['num_robots']:.0f}, {d['qp_robots_stalled']:.0f}, {_fmt(d['initial_cost'])}, "
                f"{d['supply_over_demand']:.2f}"
            )

        lines.append(
            f"| {sc} | [{_fmt(k['q1'])}, {_fmt(k['q3'])}] | [{_fmt(h['q1'])}, {_fmt(h['q3'])}] | "
            f"{_fmt(lq['median'])} [{_fmt(lq['q1'])}, {_fmt(lq['q3'])}] | "
            f"{ll['median_ratio_qp_over_lloyd']:.3g} | {ll['fraction_above']:.1%} of {ll['pairs']} | "
            f"{traits(ll['above'])} | {traits(ll['rest'])} |"
        )
    lines.append("")
    return lines


def _hardware_lines(hw: dict, cfg: Config) -> list[str]:
    """The hardware experiments' claim table."""
    lines = [
        f"Hardware experiments ({cfg.hardware_steps} steps of 0.1 s) -- claim: the robot "
        "with the largest supply ends at the centroid of the larger demand:",
        "",
        "| experiment | controller | sigma | robot (supply) | larger demand | final position "
        "| distance to demands (start -> end) | nearest centroid | J(0) -> J(end) | claim holds |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for c in hw["claims"]:
        dist = ", ".join(
            f"{a:.2f} -> {b:.2f}" for a, b in zip(c["initial_distance_to_demands"], c["distance_to_demands"])
        )
        lines.append(
            f"| {c['experiment']} | {c.get('label', 'QP')} | {c.get('sigma', float('nan')):g} | "
            f"{c['robot']} ({c['robot_supply']:g}) | {c['larger_demand']} | "
            f"({c['final_position'][0]:.2f}, {c['final_position'][1]:.2f}) | {dist} | "
            f"{c['nearest_centroid']} | {c['initial_cost']:.3g} -> {c['final_cost']:.3g} | "
            f"{'yes' if c['holds'] else 'no'} |"
        )
    lines.append("")
    return lines


def _safety_lines(sf: dict, cfg: Config) -> list[str]:
    """The collision-avoidance table."""
    lines = [
        f"Collision avoidance (r = {sf['min_distance']} m, {cfg.safety_trials} trials per "
        f"scenario, every pair starting >= r apart, {sf['wall_time_s']:.0f} s wall time with it on):",
        "",
        "| scenario | capacity | starts redrawn | min distance off / on | trials < r off / on "
        "| median final J off / on | median ratio on/off |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for sc in (1, 2):
        for cap in ("known", "hidden"):
            e = sf["summary"][f"scenario{sc}"][cap]
            lines.append(
                f"| {sc} | {cap} | {e['starts_redrawn']} | {e['min_distance_off']:.3g} / "
                f"{e['min_distance_on']:.3g} | {e['trials_below_r_off']} / {e['trials_below_r_on']} | "
                f"{_fmt(e['final_cost_off']['median'])} / "
                f"{_fmt(e['final_cost_on']['median'])} | {e['median_ratio_on_over_off']:.3g} |"
            )
    for sc in (1, 2):
        lines.append(
            f"\nScenario {sc} with collision avoidance: known < hidden in "
            f"{sf['summary'][f'scenario{sc}']['known_wins_on']:.0%} of paired trials."
        )
    lines.append("")
    return lines


def _tau_lines(tr: dict, cfg: Config) -> list[str]:
    """The quadrature-accuracy table and the trajectory-sensitivity table."""
    lines = [
        f"Quadrature check -- errors against tau = {tr['reference_tau']} on "
        f"{tr['accuracy'][0]['states']} states sampled along trajectories (u in units of v_max):",
        "",
        "| tau | J rel. error max / median | u error max known / hidden | u error median "
        "| CPU ms per state (J + 2 controllers) |",
        "| --- | --- | --- | --- | --- |",
    ]
    for row in tr["accuracy"]:
        lines.append(
            f"| {row['tau']} | {row['J_rel_err_max']:.2g} / {row['J_rel_err_median']:.2g} | "
            f"{row['u_known_err_max']:.2g} / {row['u_hidden_err_max']:.2g} | "
            f"{row['u_err_median']:.2g} | {row['cpu_ms_per_state']:.1f} |"
        )
    lines += (
        []
        if not tr["sensitivity"]
        else [
            "",
            f"Trajectory sensitivity (trial 0, {cfg.steps} steps): final J at the default tau, "
            f"at tau = {cfg.tau}, and its range at tau = {cfg.tau} when the start is nudged by 1e-9 m:",
            "",
            "| scenario | capacity | default tau | tau | nudged min ... max |",
            "| --- | --- | --- | --- | --- |",
        ]
    )
    for row in tr["sensitivity"]:
        lines.append(
            f"| {row['scenario']} | {row['capacity']} | {_fmt(row['final_cost_default_tau'])} | "
            f"{_fmt(row['final_cost_tau'])} | {_fmt(row['nudged_min'])} ... {_fmt(row['nudged_max'])} |"
        )
    lines.append("")
    return lines


def _git_state() -> dict:
    """The commit the results come from, and whether the work tree differed from it."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return {"git_commit": None}
    return {"git_commit": commit, "git_dirty_files": dirty.splitlines()}


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``supply-env reproduce``; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    cfg = parse_args(argv)
    cfg.out.mkdir(parents=True, exist_ok=True)
    command = "supply-env reproduce " + shlex.join(argv)
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in cfg.__dict__.items()}
    config.update(command=command, python=platform.python_version(), dt=0.1, **_git_state())
    atomic_write_text(cfg.out / "config.json", json.dumps(config, indent=2))
    previous = (cfg.out / "command.txt").read_text() if cfg.resume and (cfg.out / "command.txt").is_file() else ""
    atomic_write_text(cfg.out / "command.txt", previous + command + "\n")  # a resume adds its line
    print(
        f"{command}\n-> {cfg.out.resolve()}  (tau = {cfg.tau}: see the 'tau' part / docs/reproduction.md for the accuracy check)"
    )
    start = time.perf_counter()
    report: dict = {}
    fig2_rows = None
    if "fig2" in cfg.parts:
        fig2_rows = run_fig2(cfg, report)
    if "fig3" in cfg.parts:
        run_fig3(cfg, report, fig2_rows)
    if "hardware" in cfg.parts:
        run_hardware(cfg, report)
    if "safety" in cfg.parts:
        run_safety(cfg, report)
    if "tau" in cfg.parts:
        run_tau(cfg, report)
    if "delivery" in cfg.parts:
        delivery.run_part(cfg, report)
    report["wall_time_s"] = time.perf_counter() - start
    markdown = summary_markdown(report, cfg)
    atomic_write_text(cfg.out / "summary.md", f"`{command}`\n\n{markdown}")
    atomic_write_text(cfg.out / "summary.json", json.dumps(report, indent=2, default=float))
    print("\n" + markdown)
    print(f"Total wall time: {report['wall_time_s']:.1f} s. Results in {cfg.out}/")
    return 0


if __name__ == "__main__":  # through the console script's error handling (one line, exit 2)
    from supply_env.cli import main as cli_main

    raise SystemExit(cli_main(["reproduce", *sys.argv[1:]]))
