"""What the Fig. 2 trials where the QP ends far above Lloyd have in common.

    python -m supply_env.baselines.outliers results/ [--factor 10] [--controls 20] [--workers 2]

Reads ``fig2_trials.csv`` of a ``supply-env reproduce`` run (which holds, per draw, the QP
with known capacities and Lloyd from the same start), re-simulates the known-capacity QP
trials whose final cost is more than ``--factor`` times Lloyd's, and as many others (the
first ``--controls`` trials below the factor, for contrast), and describes each final state by
the robot that carries most of the cost: its share of ``J``, its cell masses and distances to
its centroids, the number of partitions it serves and its mean speed over the last 5 s (in
units of ``v_max``). Prints a Markdown table per group and writes ``outliers.json`` beside the
CSV.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

from supply_env.maths.coverage import evaluate
from supply_env.utils.files import atomic_write_text

from .experiments import TrialSpec, run_trials


def describe(row: dict) -> dict:
    """The final state of one re-simulated trial, through the robot with the largest cost."""
    traj = row["trajectory"]
    scenario, final = traj.scenario, traj.positions[-1]
    cov = evaluate(scenario, final, tau=row["tau"])
    share = cov.cost.sum(axis=0) / cov.total_cost
    robot = int(np.argmax(share))
    last = max(1, int(round(5.0 / scenario.dt)))
    speed = np.linalg.norm(traj.velocities[-last:, robot], axis=-1).mean() / scenario.v_max
    partitions = np.flatnonzero(cov.member[:, robot])
    return {
        "scenario": row["scenario"],
        "trial": row["trial"],
        "final_cost": traj.final_cost,
        "top_robot": robot,
        "top_share": float(share[robot]),
        "top_mass_max": float(cov.mass[partitions, robot].max()),
        "top_partitions": len(partitions),
        "top_distance_to_centroids": [float(np.linalg.norm(final[robot] - cov.centroid[j, robot])) for j in partitions],
        "top_speed_last_5s": float(speed),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m supply_env.baselines.outliers", description=(__doc__ or "").strip().splitlines()[0]
    )
    parser.add_argument("results", type=Path, help="output folder of supply-env reproduce (holds fig2_trials.csv)")
    parser.add_argument(
        "--factor", type=float, default=10.0, help="QP final cost over Lloyd's above which a trial counts"
    )
    parser.add_argument("--controls", type=int, default=20, help="trials below the factor to re-simulate per scenario")
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args(argv)
    path = args.results / "fig2_trials.csv"
    if not path.exists():
        print(f"outliers: no {path} (run supply-env reproduce --parts fig2 first)", file=sys.stderr)
        return 2
    rows = list(csv.DictReader(path.open()))
    specs, groups = [], []
    for scenario in ("1", "2"):
        qp = {
            int(r["trial"]): r
            for r in rows
            if r["scenario"] == scenario and r["controller"] == "qp" and r["capacity"] == "known"
        }
        lloyd = {
            int(r["trial"]): float(r["final_cost"])
            for r in rows
            if r["scenario"] == scenario and r["controller"] == "lloyd"
        }
        ratio = {t: float(r["final_cost"]) / lloyd[t] for t, r in qp.items() if t in lloyd}
        above = sorted(t for t, x in ratio.items() if x > args.factor)
        below = sorted(t for t, x in ratio.items() if x <= args.factor)[: args.controls]
        for label, trials in (("above", above), ("below", below)):
            for t in trials:
                r = qp[t]
                tau = None if r["tau"] in ("", "None") else float(r["tau"])
                specs.append(
                    TrialSpec(
                        scenario=int(scenario),
                        trial=t,
                        seed=int(r["seed"]),
                        capacity="known",
                        steps=int(r["steps"]),
                        tau=tau,
                        keep_trajectory=True,
                    )
                )
                groups.append((scenario, label, ratio[t]))
    results = run_trials(specs, args.workers, desc="re-simulating Fig. 2 trials")
    described = []
    for (_, label, ratio), row in zip(groups, results):
        described.append({**describe(row), "group": label, "qp_over_lloyd": ratio})
    atomic_write_text(args.results / "outliers.json", json.dumps(described, indent=2))
    print(
        "| scenario | group | trials | top robot's share of J (median) | top robot serves 2 partitions "
        "| its largest cell mass (median) | its mean speed, last 5 s / v_max (median) | at v_max (> 0.9) | stalled (< 0.01) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for scenario in ("1", "2"):
        for label in ("above", "below"):
            d = [x for x in described if str(x["scenario"]) == scenario and x["group"] == label]
            if not d:
                continue
            speed = np.array([x["top_speed_last_5s"] for x in d])
            print(
                f"| {scenario} | QP {'>' if label == 'above' else '<='} {args.factor:g}x Lloyd | {len(d)} | "
                f"{np.median([x['top_share'] for x in d]):.2f} | {sum(x['top_partitions'] == 2 for x in d)} | "
                f"{np.median([x['top_mass_max'] for x in d]):.3g} | {np.median(speed):.2g} | "
                f"{int(np.sum(speed > 0.9))} | {int(np.sum(speed < 0.01))} |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
