"""BenchMARL's MAPPO, IPPO and MASAC on supply_env's paper scenario 1: runs, table and curves.

``run`` trains one experiment (BenchMARL's default algorithm, model and experiment configs, but
for the budget, the evaluation schedule and CSV logging, given here as flags) on
`supply_env.benchmarl.SupplyEnvTask.PAPER1` and writes BenchMARL's own outputs (its JSON of
evaluation returns, CSV logs, checkpoints) under ``<out>/<algorithm>_s<seed>/``::

    python benchmarks/benchmarl_results.py run --algorithm mappo --seed 0 --frames 120000

``report`` evaluates every run's final checkpoint on the held-out episodes of docs/training.md
(paper1, seeds 10000-10049, 500 steps, ``tau = 16``) through the project's harness
(`supply_env.training.evaluate.run_episodes`), and writes the table (markdown and CSV, mean +- sd
over seeds of the median final J) and the return curves from BenchMARL's JSON files (PNG)::

    python benchmarks/benchmarl_results.py report --out runs/benchmarl \\
        --figure docs/figures/benchmarl_paper1.png

Needs the ``benchmarl`` extra (its own venv: docs/benchmarl.md) and matplotlib.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

ALGORITHMS = ("mappo", "ippo", "masac")
HELDOUT = {"scenario": "paper1", "max_cycles": 500, "env_kwargs": {"tau": 16.0}, "seed": 10000, "episodes": 50}
"""The held-out episodes of docs/training.md's tables (``supply-env evaluate --episodes 50
--seed 10000 --env-kwargs '{"tau": 16.0}'``, 500 steps)."""


def algorithm_config(name: str) -> Any:
    """BenchMARL's default config of algorithm ``name`` (its YAML file)."""
    from benchmarl.algorithms import IppoConfig, MappoConfig, MasacConfig

    return {"mappo": MappoConfig, "ippo": IppoConfig, "masac": MasacConfig}[name].get_from_yaml()


def run(args: argparse.Namespace) -> None:
    """Train one experiment; print its folder and wall time."""
    import torch
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig

    from supply_env.benchmarl import SupplyEnvTask

    torch.set_num_threads(1)
    folder = Path(args.out) / f"{args.algorithm}_s{args.seed}"
    folder.mkdir(parents=True, exist_ok=True)
    config = ExperimentConfig.get_from_yaml()
    config.max_n_frames = args.frames
    config.evaluation_interval = args.eval_interval
    config.evaluation_episodes = args.eval_episodes
    config.checkpoint_interval = args.eval_interval
    config.checkpoint_at_end = True
    config.loggers = ["csv"]  # BenchMARL's default adds wandb, which needs an account
    config.render = False
    config.save_folder = str(folder)
    for name in ("on_policy_collected_frames_per_batch", "off_policy_collected_frames_per_batch"):
        if args.frames_per_batch:
            setattr(config, name, args.frames_per_batch)
    if args.minibatch_iters:
        config.on_policy_n_minibatch_iters = args.minibatch_iters
    if args.optimizer_steps:
        config.off_policy_n_optimizer_steps = args.optimizer_steps
    # a replay buffer that holds every frame of the run samples as BenchMARL's 1M-frame default
    # does, without allocating (and checkpointing) 1M frames of 15 robots' data (GBs)
    config.off_policy_memory_size = min(config.off_policy_memory_size, args.frames)
    config.exclude_buffer_from_checkpoint = True
    experiment = Experiment(
        task=SupplyEnvTask.PAPER1.get_from_yaml(),
        algorithm_config=algorithm_config(args.algorithm),
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=args.seed,
        config=config,
    )
    start = time.perf_counter()
    experiment.run()
    wall = time.perf_counter() - start
    (Path(experiment.folder_name) / "wall_time.json").write_text(
        json.dumps({"wall_s": wall, "frames": experiment.total_frames, "cpu_s": time.process_time()}) + "\n"
    )
    print(f"{experiment.folder_name}: {experiment.total_frames} frames in {wall:.0f} s")


def experiment_folders(out: Path) -> dict[tuple[str, int], Path]:
    """(algorithm, seed) -> the BenchMARL experiment folder of each finished run under ``out``."""
    found = {}
    for algorithm in ALGORITHMS:
        for run_dir in sorted(p for p in out.glob(f"{algorithm}_s*") if p.is_dir()):
            seed = int(run_dir.name.rsplit("_s", 1)[1])
            finished = [p.parent for p in run_dir.glob("*/wall_time.json")]
            if finished:
                found[(algorithm, seed)] = finished[-1]
    return found


def final_checkpoint(folder: Path) -> Path:
    """The experiment's last checkpoint (the most frames)."""
    checkpoints = sorted((folder / "checkpoints").glob("checkpoint_*.pt"), key=lambda p: int(p.stem.split("_")[-1]))
    if not checkpoints:
        raise SystemExit(f"no checkpoint in {folder / 'checkpoints'}")
    return checkpoints[-1]


def curve(folder: Path) -> tuple[list[int], list[float]]:
    """(frames, mean evaluation return) from BenchMARL's JSON of the experiment."""
    (path,) = [p for p in folder.glob("*.json") if p.name != "wall_time.json"]
    data = json.loads(path.read_text())
    runs = next(iter(next(iter(next(iter(data.values())).values())).values()))
    (run_data,) = runs.values()
    steps = sorted((k for k in run_data if k.startswith("step_")), key=lambda k: int(k.split("_")[1]))
    frames = [int(run_data[k]["step_count"]) for k in steps]
    returns = [float(statistics.fmean(run_data[k]["return"])) for k in steps]
    return frames, returns


def heldout_rows(checkpoint: Path) -> list[dict[str, Any]]:
    """The held-out episodes' rows of a checkpoint's policy, from the project's harness: its
    batched path (`run_batched_episodes`, 50 copies at once), whose rows are those of
    `run_episodes`' one-env-at-a-time path (tests/test_benchmarl.py checks both agree)."""
    from supply_env.training.envs import make_vector_env
    from supply_env.training.evaluate import run_batched_episodes

    from supply_env.benchmarl import BenchMARLPolicy

    policy = BenchMARLPolicy(checkpoint)
    seeds = list(range(HELDOUT["seed"], HELDOUT["seed"] + HELDOUT["episodes"]))
    return run_batched_episodes(
        lambda count: make_vector_env(HELDOUT["scenario"], count, HELDOUT["max_cycles"], HELDOUT["env_kwargs"], "none"),
        lambda venv: policy.per_copy,
        seeds,
        num_envs=len(seeds),
    )


def report(args: argparse.Namespace) -> None:
    """Evaluate the runs' final policies, write the table and draw the curves."""
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(args.out)
    runs = experiment_folders(out)
    if not runs:
        raise SystemExit(f"no finished run under {out}")
    cache = out / "heldout.json"
    done = json.loads(cache.read_text()) if cache.exists() else {}
    rows = []
    for (algorithm, seed), folder in sorted(runs.items()):
        checkpoint = final_checkpoint(folder)
        key = f"{algorithm}_s{seed}:{checkpoint.name}"
        if key not in done:
            start = time.perf_counter()
            episodes = heldout_rows(checkpoint)
            done[key] = {"J_final": [r["J_final"] for r in episodes], "J_mean": [r["J_mean"] for r in episodes]}
            cache.write_text(json.dumps(done, indent=1) + "\n")
            print(f"{key}: held-out evaluation in {time.perf_counter() - start:.0f} s", file=sys.stderr)
        wall = json.loads((folder / "wall_time.json").read_text())
        finals = done[key]["J_final"]
        rows.append(
            {
                "algorithm": algorithm,
                "seed": seed,
                "frames": wall["frames"],
                "wall_s": round(wall["wall_s"]),
                "checkpoint": checkpoint.name,
                # percentiles as supply-env evaluate's summary takes them (numpy's linear rule)
                "J_final_median": float(np.percentile(finals, 50)),
                "J_final_q1": float(np.percentile(finals, 25)),
                "J_final_q3": float(np.percentile(finals, 75)),
                "J_mean_median": statistics.median(done[key]["J_mean"]),
                "eval_return_last": curve(folder)[1][-1],
            }
        )
    with open(out / "table.csv", "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    lines = [
        "| algorithm | seeds | frames per run | final J median, mean ± sd over seeds | per seed | "
        "BenchMARL eval return (last), mean ± sd |",
        "| --- | ---: | ---: | ---: | --- | ---: |",
    ]
    for algorithm in ALGORITHMS:
        mine = [r for r in rows if r["algorithm"] == algorithm]
        if not mine:
            continue
        medians = [r["J_final_median"] for r in mine]
        returns = [r["eval_return_last"] for r in mine]
        sd = statistics.stdev(medians) if len(medians) > 1 else float("nan")
        rsd = statistics.stdev(returns) if len(returns) > 1 else float("nan")
        per_seed = ", ".join(f"{m:.4g}" for m in medians)
        lines.append(
            f"| {algorithm.upper()} | {len(mine)} | {mine[0]['frames']} | {statistics.fmean(medians):.4g} ± {sd:.2g} "
            f"| {per_seed} | {statistics.fmean(returns):.4g} ± {rsd:.2g} |"
        )
    baselines: list[tuple[str, float]] = []
    if args.baselines:  # a `supply-env evaluate` of the same held-out episodes: its summary.csv
        with open(Path(args.baselines) / "summary.csv", newline="", encoding="utf-8") as handle:
            for row in csv.DictReader(handle):
                baselines.append((row["policy"], float(row["final_J_median"])))
                lines.append(f"| {row['policy']} (supply-env evaluate) | | | {baselines[-1][1]:.4g} | | |")
    table = "\n".join(lines) + "\n"
    (out / "table.md").write_text(table)
    print(table)

    fig, (ax, ax_j) = plt.subplots(1, 2, figsize=(12, 4.2), gridspec_kw={"width_ratios": [3, 2]})
    colours = {"mappo": "tab:blue", "ippo": "tab:orange", "masac": "tab:green"}
    for (algorithm, seed), folder in sorted(runs.items()):
        frames, returns = curve(folder)
        ax.plot(
            frames,
            returns,
            color=colours[algorithm],
            marker="o",
            ms=3,
            alpha=0.8,
            label=algorithm.upper() if seed == min(s for a, s in runs if a == algorithm) else None,
        )
    ax.set_xlabel("frames (env steps of one copy)")
    ax.set_ylabel("evaluation return (mean over robot slots)")
    seeds = len({seed for _, seed in runs})
    ax.set_title(f"BenchMARL's evaluation return, {seeds} seeds per algorithm", fontsize=10)
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.14), ncol=3, fontsize=8, frameon=False)
    ax.grid(alpha=0.3)
    # right: the project's metric, one dot per run, beside the baselines' medians
    names = [a for a in ALGORITHMS if any(r["algorithm"] == a for r in rows)]
    for x, algorithm in enumerate(names):
        medians = [r["J_final_median"] for r in rows if r["algorithm"] == algorithm]
        ax_j.scatter([x] * len(medians), medians, color=colours[algorithm], zorder=3)
    for k, (policy, median) in enumerate(baselines):
        ax_j.axhline(median, color=f"C{k + 3}", lw=1, ls="--", label=policy)
    ax_j.set_xticks(range(len(names)), [a.upper() for a in names])
    ax_j.set_xlim(-0.5, len(names) - 0.5)
    ax_j.set_yscale("log")
    ax_j.set_ylabel("held-out median final J (lower is better)")
    ax_j.set_title("final J, 50 held-out episodes: a dot per run", fontsize=10)
    if baselines:
        ax_j.legend(loc="upper left", bbox_to_anchor=(0.0, -0.08), ncol=3, fontsize=8, frameon=False)
    ax_j.grid(alpha=0.3, which="both", axis="y")
    fig.tight_layout()
    Path(args.figure).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.figure, dpi=120)
    print(f"wrote {out / 'table.md'}, {out / 'table.csv'}, {args.figure}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p_run = sub.add_parser("run", help="train one experiment")
    p_run.add_argument("--algorithm", choices=ALGORITHMS, required=True)
    p_run.add_argument("--seed", type=int, default=0)
    p_run.add_argument("--frames", type=int, default=120_000, help="BenchMARL's max_n_frames")
    p_run.add_argument("--frames-per-batch", type=int, default=0, help="0: BenchMARL's default (6000)")
    p_run.add_argument("--minibatch-iters", type=int, default=0, help="on-policy epochs per batch; 0: BenchMARL's (45)")
    p_run.add_argument(
        "--optimizer-steps", type=int, default=0, help="off-policy steps per batch; 0: BenchMARL's (1000)"
    )
    p_run.add_argument("--eval-interval", type=int, default=12_000, help="frames between evaluations")
    p_run.add_argument("--eval-episodes", type=int, default=10)
    p_run.add_argument("--out", default="runs/benchmarl")
    p_rep = sub.add_parser("report", help="held-out table and curves of the runs")
    p_rep.add_argument("--out", default="runs/benchmarl")
    p_rep.add_argument("--baselines", default="", help="a supply-env evaluate --out-dir of the held-out episodes")
    p_rep.add_argument("--figure", default="docs/figures/benchmarl_paper1.png")
    args = parser.parse_args(argv)
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    run(args) if args.command == "run" else report(args)


if __name__ == "__main__":
    main()
