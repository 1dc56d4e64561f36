"""Fault test: SIGKILL training, evaluation and reproduction at random moments, resume, compare.

Not a unit test: real processes killed the way a shared machine kills them. For each task
(``train``, ``evaluate``, ``reproduce``) the command runs once uninterrupted (the reference)
and once faulted: started, killed with SIGKILL (its whole process group, workers included)
after a delay drawn from a seeded generator, started again with ``--resume``, killed again,
... ``--kills`` times, then left to finish. The faulted outputs are compared with the
reference's:

* train -- final weights and Adam state (byte for byte), normaliser statistics, every
  checkpoint's weights, progress.csv (every row and column but the wall-clock ``time/fps``,
  ``time/time_elapsed``), eval.csv, TensorBoard scalars (but ``time/fps``), and no row lost or
  duplicated (one row per timestep count);
* evaluate -- episodes.csv, summary.csv and results.md byte for byte;
* reproduce -- the trial CSVs and summary.json without their wall-time fields, and every
  trial checkpointed exactly once.

    python benchmarks/fault_resume.py [--kills 5] [--seed 0] [--out results/fault_resume]

The first delay is uniform in [``--earliest``, ``--latest``] times the reference's wall
time; each later one in the same fraction of the resumed process's expected lifetime (what
was left, plus a quarter of the reference's wall time for start-up and redone work), so
kills fall in start-up, in the middle of the work and while files are written (a process
that finishes before its kill simply finishes, and the table counts the kills delivered). The sizes are small so that the whole test takes about
15 minutes on a shared 2-core machine; the printed table is the result.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import pickle
import re
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np

WALL_CLOCK = ("time/fps", "time/time_elapsed")


def train_command(run_dir: Path) -> list[str]:
    """paper1 with a DAgger warm start (its checkpoint ppo_0_bc is resumable too), 2 env copies
    of episodes 50 steps long (rollouts of 64 steps: checkpoints fall mid-episode)."""
    return [
        "train",
        "--scenario",
        "paper1",
        "--bc-teacher",
        "lloyd",
        "--bc-rounds",
        "2",
        "--bc-episodes",
        "1",
        "--bc-epochs",
        "3",
        "--n-envs",
        "2",
        "--max-cycles",
        "50",
        "--n-steps",
        "64",
        "--batch-size",
        "480",
        "--n-epochs",
        "2",
        "--total-timesteps",
        str(1920 * 36),
        "--checkpoint-freq",
        str(1920 * 4),
        "--eval-freq",
        str(1920 * 6),
        "--eval-episodes",
        "1",
        "--progress-bar",
        "false",
        "--out-dir",
        str(run_dir.parent),
        "--run-name",
        run_dir.name,
    ]


def evaluate_command(out_dir: Path, model: Path) -> list[str]:
    return [
        "evaluate",
        "--policies",
        str(model),
        "qp",
        "qp-hidden",
        "lloyd",
        "random",
        "--episodes",
        "10",
        "--max-cycles",
        "60",
        "--progress-bar",
        "false",
        "--out-dir",
        str(out_dir),
    ]


def reproduce_command(out_dir: Path) -> list[str]:
    return [
        "reproduce",
        "--trials",
        "6",
        "--steps",
        "80",
        "--hardware-steps",
        "40",
        "--safety-trials",
        "3",
        "--workers",
        "2",
        "--no-progress",
        "--out",
        str(out_dir),
    ]


RESTART_ALLOWANCE = 0.25
"""Start-up and redone work of a resumed process, as a fraction of the uninterrupted wall time
(only used to place the next kill inside the resumed process's expected lifetime)."""

RESUME_FLAG = {"train": ["--resume", "auto"], "evaluate": ["--resume"], "reproduce": ["--resume"]}


# --------------------------------------------------------------------------------------------
# running and killing
# --------------------------------------------------------------------------------------------
def start(args: list[str], log: Path) -> subprocess.Popen:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    handle = open(log, "a")  # noqa: SIM115 (closed with the process)
    handle.write(f"\n$ supply-env {' '.join(args)}\n")
    handle.flush()
    return subprocess.Popen(
        [sys.executable, "-m", "supply_env.cli", *args],
        stdout=handle,
        stderr=subprocess.STDOUT,
        start_new_session=True,  # its own process group: the kill reaches reproduce's workers
        env=env,
    )


def run_to_end(args: list[str], log: Path) -> float:
    t0 = time.perf_counter()
    process = start(args, log)
    if process.wait() != 0:
        raise RuntimeError(f"supply-env {' '.join(args)} failed (exit {process.returncode}); see {log}")
    return time.perf_counter() - t0


def faulted(task: str, args: list[str], reference_wall: float, kills: int, rng, lo: float, hi: float, log: Path):
    """Run ``args`` with ``kills`` SIGKILLs at random delays, resuming after each; returns
    (kills delivered, resumes, delays in s, wall time)."""
    t0 = time.perf_counter()
    delivered, resumes, delays, kept = 0, 0, [], []
    command = list(args)
    expected = reference_wall  # rough duration of the next process: what is left, plus a restart
    while True:
        offset = log.stat().st_size if log.exists() else 0
        process = start(command, log)
        if delivered < kills:
            delay = float(rng.uniform(lo, hi) * expected)
            expected = max(expected - delay, 0.0) + RESTART_ALLOWANCE * reference_wall
            try:
                process.wait(timeout=delay)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait()
                if resumes:
                    kept.append(work_kept(task, log.read_text()[offset:]))
                delivered += 1
                delays.append(round(delay, 1))
                with open(log, "a") as handle:
                    handle.write(f"[fault_resume] SIGKILL after {delay:.1f} s\n")
                command = [*args, *RESUME_FLAG[task]]
                resumes += 1
                continue
        else:
            process.wait()
        if process.returncode != 0:
            raise RuntimeError(f"supply-env {' '.join(command)} failed (exit {process.returncode}); see {log}")
        if resumes:
            kept.append(work_kept(task, log.read_text()[offset:]))
        return delivered, resumes, delays, kept, time.perf_counter() - t0


def work_kept(task: str, output: str) -> str:
    """What a resumed process took over from the killed one, from its notes."""
    if task == "train":
        match = re.search(r"from (ppo_\S+) \((\d+) timesteps\)", output)
        return f"{match.group(2)} timesteps" if match else "restart"
    if task == "evaluate":
        episodes = sum(int(n) for n in re.findall(r"reusing (\d+) of the", output))
        return f"{episodes} episodes"
    trials = sum(int(n) for n in re.findall(r"(\d+) of \d+ trials already done", output))
    return f"{trials} trials"


# --------------------------------------------------------------------------------------------
# comparisons: each returns a list of differences (empty: identical)
# --------------------------------------------------------------------------------------------
def _csv(path: Path, drop: tuple[str, ...] = ()) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        return [{k: v for k, v in row.items() if k not in drop} for row in csv.DictReader(handle)]


def _weights(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as archive:
        return {n: archive.read(n) for n in archive.namelist() if n.endswith(".pth")}


def _tensorboard(folder: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(folder), size_guidance={"scalars": 0})
    acc.Reload()
    return {t: [(e.step, e.value) for e in acc.Scalars(t)] for t in acc.Tags()["scalars"] if t != "time/fps"}


def compare_train(ref: Path, got: Path) -> list[str]:
    diffs = []
    if _weights(ref / "model.zip") != _weights(got / "model.zip"):
        diffs.append("final weights / optimiser differ")
    a, b = (pickle.loads((d / "model.vecnormalize.pkl").read_bytes()) for d in (ref, got))
    for name in ("obs_rms", "ret_rms"):
        x, y = getattr(a, name), getattr(b, name)
        if not (np.array_equal(x.mean, y.mean) and np.array_equal(x.var, y.var) and x.count == y.count):
            diffs.append(f"normaliser {name} differs")
    ref_ckpt = sorted(p.name for p in (ref / "checkpoints").glob("*.zip"))
    got_ckpt = sorted(p.name for p in (got / "checkpoints").glob("*.zip"))
    if ref_ckpt != got_ckpt:
        diffs.append(f"checkpoints {got_ckpt} != {ref_ckpt}")
    for name in set(ref_ckpt) & set(got_ckpt):
        if _weights(ref / "checkpoints" / name) != _weights(got / "checkpoints" / name):
            diffs.append(f"checkpoint {name} differs")
    rows_ref, rows_got = _csv(ref / "progress.csv", WALL_CLOCK), _csv(got / "progress.csv", WALL_CLOCK)
    if rows_ref != rows_got:
        diffs.append(f"progress.csv differs ({len(rows_got)} rows vs {len(rows_ref)})")
    steps = [r["time/total_timesteps"] for r in rows_got if r["time/total_timesteps"]]
    if len(steps) != len(set(steps)):
        diffs.append("progress.csv has a duplicated row")
    for name in ("eval.csv", "bc.csv"):
        if (ref / name).read_bytes() != (got / name).read_bytes():
            diffs.append(f"{name} differs")
    if _tensorboard(ref / "tb") != _tensorboard(got / "tb"):
        diffs.append("TensorBoard scalars differ")
    return diffs


def compare_evaluate(ref: Path, got: Path) -> list[str]:
    return [
        f"{n} differs"
        for n in ("episodes.csv", "summary.csv", "results.md")
        if (ref / n).read_bytes() != (got / n).read_bytes()
    ]


def _without_wall_time(value):
    if isinstance(value, dict):
        return {k: _without_wall_time(v) for k, v in value.items() if k != "wall_time_s"}
    if isinstance(value, list):
        return [_without_wall_time(v) for v in value]
    return value


def compare_reproduce(ref: Path, got: Path) -> list[str]:
    diffs = []
    for name in ("fig2_trials.csv", "safety_trials.csv"):
        if _csv(ref / name, ("wall_time_s",)) != _csv(got / name, ("wall_time_s",)):
            diffs.append(f"{name} differs")
    summaries = [_without_wall_time(json.loads((d / "summary.json").read_text())) for d in (ref, got)]
    if summaries[0] != summaries[1]:
        diffs.append("summary.json differs")
    for checkpoint in sorted(got.glob("checkpoint_*.jsonl")):
        specs = [json.loads(line)["spec"] for line in checkpoint.read_text().splitlines()]
        expected = len((ref / checkpoint.name).read_text().splitlines())
        if len(specs) != len(set(specs)) or len(specs) != expected:
            diffs.append(f"{checkpoint.name}: {len(specs)} lines, {len(set(specs))} trials, expected {expected}")
    return diffs


# --------------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kills", type=int, default=5, help="SIGKILLs per task (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill delays")
    parser.add_argument(
        "--earliest", type=float, default=0.2, help="earliest kill, fraction of the reference wall time"
    )
    parser.add_argument("--latest", type=float, default=0.7, help="latest kill, fraction of the reference wall time")
    parser.add_argument("--tasks", nargs="+", default=["train", "evaluate", "reproduce"])
    parser.add_argument("--out", type=Path, default=Path("results/fault_resume"))
    args = parser.parse_args(argv)
    if args.out.exists():
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    rng = np.random.default_rng(args.seed)
    table = []
    model = None
    for task in args.tasks:
        ref, got, log = args.out / task / "reference", args.out / task / "faulted", args.out / task / "log.txt"
        log.parent.mkdir(parents=True, exist_ok=True)
        if task == "train":
            make = train_command
        elif task == "evaluate":
            if model is None:  # a model of its own when train was not run
                run_to_end(train_command(args.out / "model_run"), log)
                model = args.out / "model_run" / "model.zip"
            make = lambda out: evaluate_command(out, model)  # noqa: E731
        else:
            make = reproduce_command
        wall = run_to_end(make(ref), log)
        if task == "train":
            model = ref / "model.zip"
        killed, resumed, delays, kept, faulted_wall = faulted(
            task, make(got), wall, args.kills, rng, args.earliest, args.latest, log
        )
        diffs = {"train": compare_train, "evaluate": compare_evaluate, "reproduce": compare_reproduce}[task](ref, got)
        table.append(
            {
                "task": task,
                "killed": killed,
                "resumed": resumed,
                "identical": not diffs,
                "differences": diffs,
                "kill_delays_s": delays,
                "kept_at_each_resume": kept,
                "reference_wall_s": round(wall, 1),
                "faulted_wall_s": round(faulted_wall, 1),
            }
        )
        print(f"{task}: killed {killed}, resumed {resumed}, identical {not diffs} {diffs or ''}", flush=True)
    (args.out / "fault_resume.json").write_text(json.dumps(table, indent=2) + "\n")
    lines = [
        "| task | runs killed (SIGKILL) | resumed | identical to the uninterrupted run | kill delays (s) "
        "| work kept at each resume | wall time faulted / uninterrupted |",
        "| --- | ---: | ---: | --- | --- | --- | ---: |",
    ]
    for row in table:
        same = "yes" if row["identical"] else "NO: " + "; ".join(row["differences"])
        lines.append(
            f"| {row['task']} | {row['killed']} | {row['resumed']} | {same} "
            f"| {', '.join(map(str, row['kill_delays_s']))} | {', '.join(row['kept_at_each_resume'])} "
            f"| {row['faulted_wall_s'] / row['reference_wall_s']:.2f} |"
        )
    text = "\n".join(lines) + "\n"
    (args.out / "fault_resume.md").write_text(text)
    print("\n" + text)
    return 0 if all(row["identical"] for row in table) else 1


if __name__ == "__main__":
    raise SystemExit(main())
