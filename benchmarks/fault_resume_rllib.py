"""Fault test of the RLlib backend: SIGKILL env runners and the driver of a training, resume, compare.

Not a unit test: real processes killed the way a cluster loses them. One RLlib training
(``supply-env train --backend rllib``, 2 env runners on a local Ray) runs once uninterrupted
(the reference) and once faulted: ``--runner-kills`` times one env-runner process (drawn
from a seeded generator) is SIGKILLed at a seeded delay, then the driver itself is SIGKILLed
once, the processes it leaves behind are counted (``ps``: every process that descended from
the driver and outlives it by ``--grace`` seconds), and the run is continued with
``--resume auto`` to its end. Reported, as the SB3 table of docs/reliability.md:

* runner kills delivered and survived (the run went on), the restarts and the bound on the
  lost env steps that progress.csv logs, and whether every iteration still trained on a
  whole batch;
* the driver kill: processes left behind, the checkpoint the resume continued from, and
  whether the logs hold each iteration once;
* identity with the reference: final weights, progress.csv's counts, eval.csv;
* the wall time, faulted / uninterrupted.

    .venv-rllib/bin/python benchmarks/fault_resume_rllib.py [--runner-kills 3] [--seed 0] [--out results/fault_resume_rllib]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ITERATION = 16 * 15  # timesteps of one iteration: n_steps 8 x n_envs 2 env steps, 15 robot slots


def train_command(run_dir: Path, iterations: int) -> list[str]:
    """paper1, 2 runners x 1 copy, episodes of 40 steps (an iteration's 8 steps per runner
    end mid-episode), a checkpoint and an evaluation every 4 iterations."""
    return [
        *("train", "--backend", "rllib", "--scenario", "paper1", "--bc-teacher", "none"),
        *("--normalize-obs", "false", "--normalize-reward", "false", "--env-kwargs", '{"tau": 32.0}'),
        *("--max-cycles", "40", "--n-steps", "8", "--n-envs", "2", "--batch-size", "32", "--n-epochs", "2"),
        *("--num-env-runners", "2", "--num-envs-per-env-runner", "1"),
        *("--total-timesteps", str(iterations * ITERATION), "--checkpoint-freq", str(4 * ITERATION)),
        *("--eval-freq", str(4 * ITERATION), "--eval-episodes", "1", "--progress-bar", "false"),
        *("--tensorboard", "false", "--out-dir", str(run_dir.parent), "--run-name", run_dir.name),
    ]


def start(args: list[str], log: Path) -> subprocess.Popen:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
    handle = open(log, "a")  # noqa: SIM115 (closed with the process)
    handle.write(f"\n$ supply-env {' '.join(args)}\n")
    handle.flush()
    return subprocess.Popen(
        [sys.executable, "-m", "supply_env.cli", *args],
        stdout=handle,
        stderr=subprocess.STDOUT,
        start_new_session=True,  # its own process group and session: what it leaves behind is countable
        env=env,
    )


# --------------------------------------------------------------------------------------------
# processes (Linux /proc)
# --------------------------------------------------------------------------------------------
def processes() -> dict[int, tuple[int, str, str]]:
    """pid -> (parent pid, session id, command line) of every live process."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()
        found[int(entry.name)] = (int(fields[1]), fields[3], cmdline)
    return found


def descendants(root: int) -> dict[int, str]:
    """pid -> command line of every live process below ``root`` (and of its session)."""
    table = processes()
    session = table.get(root, (0, "", ""))[1]
    below, frontier = {}, [root]
    while frontier:
        parent = frontier.pop()
        for pid, (ppid, _, cmdline) in table.items():
            if ppid == parent and pid not in below:
                below[pid] = cmdline
                frontier.append(pid)
    below.update({pid: c for pid, (_, sid, c) in table.items() if sid == session and pid != root})
    return below


def env_runners(driver: int) -> list[int]:
    return sorted(pid for pid, cmdline in descendants(driver).items() if "EnvRunner" in cmdline)


def alive(pids) -> dict[int, str]:
    table = processes()
    return {pid: table[pid][2] for pid in pids if pid in table}


# --------------------------------------------------------------------------------------------
def progress(run: Path) -> list[dict[str, str]]:
    path = run / "progress.csv"
    return list(csv.DictReader(open(path, newline=""))) if path.is_file() else []


def wait_for_rows(process: subprocess.Popen, run: Path, rows: int, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while process.poll() is None and len(progress(run)) < rows and time.monotonic() < deadline:
        time.sleep(0.2)


def weights(run: Path) -> dict[str, np.ndarray]:
    from supply_env.training.rllib_policy import load_rllib_policy

    return {k: v.numpy().copy() for k, v in load_rllib_policy(run.resolve()).module.state_dict().items()}


def faulted(args: list[str], run: Path, kills: int, iterations: int, rng, grace: float, log: Path) -> dict:
    """Kill runners, then the driver, then resume to the end; what happened."""
    t0 = time.perf_counter()
    process = start(args, log)
    delivered, killed_at = 0, []
    for k in range(kills):  # a runner kill in each of the first iterations' stretches, seeded
        wait_for_rows(process, run, 1 + k * iterations // (2 * kills) + int(rng.integers(0, 2)), 900)
        runners = env_runners(process.pid)
        if process.poll() is not None or not runners:
            break
        victim = int(rng.choice(runners))
        time.sleep(float(rng.uniform(0.0, 1.0)))  # somewhere inside an iteration
        try:
            os.kill(victim, signal.SIGKILL)
        except ProcessLookupError:
            continue
        delivered += 1
        killed_at.append(len(progress(run)))
        with open(log, "a") as handle:
            handle.write(f"[fault_resume_rllib] SIGKILL env runner {victim} after row {killed_at[-1]}\n")
    wait_for_rows(process, run, 3 * iterations // 4, 1800)
    before = descendants(process.pid)
    rows_before = len(progress(run))
    process.send_signal(signal.SIGKILL) if process.poll() is None else None
    process.wait()
    time.sleep(grace)
    left = alive(before)
    with open(log, "a") as handle:
        handle.write(f"[fault_resume_rllib] SIGKILL driver after row {rows_before}; left: {left}\n")
    for pid in left:  # clean up what it left, so that the resume starts clean
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    offset = log.stat().st_size
    resumed = start([*args, "--resume", "auto"], log)
    if resumed.wait() != 0:
        raise RuntimeError(f"the resume failed (exit {resumed.returncode}); see {log}")
    note = [line for line in log.read_text()[offset:].splitlines() if "resuming" in line]
    return {
        "runner_kills": delivered,
        "killed_after_rows": killed_at,
        "driver_killed_after_rows": rows_before,
        "left_after_driver_kill": sorted(set(left.values())),
        "resumed_from": note[0].split(" from ")[-1] if note else "restart",
        "wall_s": time.perf_counter() - t0,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runner-kills", type=int, default=3, help="env-runner SIGKILLs (default 3)")
    parser.add_argument("--iterations", type=int, default=24, help="iterations of the training (default 24)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the victims and delays")
    parser.add_argument("--grace", type=float, default=15.0, help="seconds a killed driver's processes get to exit")
    parser.add_argument("--out", type=Path, default=Path("results/fault_resume_rllib"))
    args = parser.parse_args(argv)
    if args.out.exists():
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    log = args.out / "log.txt"
    rng = np.random.default_rng(args.seed)
    ref, got = args.out / "reference", args.out / "faulted"

    t0 = time.perf_counter()
    if start(train_command(ref, args.iterations), log).wait() != 0:
        raise RuntimeError(f"the reference run failed; see {log}")
    reference_wall = time.perf_counter() - t0
    result = faulted(train_command(got, args.iterations), got, args.runner_kills, args.iterations, rng, args.grace, log)

    rows, ref_rows = progress(got), progress(ref)
    steps = [int(r["time/env_steps"]) for r in rows]
    timesteps = [int(r["time/total_timesteps"]) for r in rows]
    last = rows[-1]
    same_weights = all(np.array_equal(a, b) for a, b in zip(weights(ref).values(), weights(got).values(), strict=True))
    counts = ("time/total_timesteps", "time/env_steps")
    result |= {
        "survived": sum(at < result["driver_killed_after_rows"] for at in result["killed_after_rows"]),
        "losses_logged": int(last["faults/env_runner_losses"]),
        "restarts_logged": int(last["faults/env_runner_restarts"]),
        "env_steps_lost_at_most": int(last["faults/env_steps_lost_at_most"]),
        "every_iteration_a_whole_batch": all(b - a >= 16 for a, b in zip([0, *steps], steps, strict=False)),
        "rows_once": timesteps == [ITERATION * (i + 1) for i in range(len(timesteps))],
        "empty_iterations": int(last["time/iterations"]) - len(rows),  # no runner up: no update, no row
        "iterations": len(rows),
        "final_weights_identical": same_weights,
        "counts_identical": [{k: r[k] for k in counts} for r in rows] == [{k: r[k] for k in counts} for r in ref_rows],
        "eval_identical": (ref / "eval.csv").read_bytes() == (got / "eval.csv").read_bytes(),
        "reference_wall_s": round(reference_wall, 1),
        "faulted_wall_s": round(result["wall_s"], 1),
    }
    del result["wall_s"]
    (args.out / "fault_resume_rllib.json").write_text(json.dumps(result, indent=2) + "\n")
    yes = {True: "yes", False: "no"}
    table = "\n".join(
        [
            "| runner kills (SIGKILL) | survived | losses / restarts logged | env steps lost (at most) "
            "| iterations without a runner | every iteration a whole batch "
            "| driver kills | left behind | resumed from | each row once | final weights / counts / eval.csv identical "
            "| wall faulted / uninterrupted |",
            "| ---: | ---: | ---: | ---: | ---: | --- | ---: | --- | --- | --- | --- | ---: |",
            f"| {result['runner_kills']} | {result['survived']} | {result['losses_logged']} / {result['restarts_logged']} "
            f"| {result['env_steps_lost_at_most']} | {result['empty_iterations']} "
            f"| {yes[result['every_iteration_a_whole_batch']]} | 1 "
            f"| {', '.join(result['left_after_driver_kill']) or 'nothing'} | {result['resumed_from']} "
            f"| {yes[result['rows_once']]} | {yes[same_weights]} / {yes[result['counts_identical']]} / "
            f"{yes[result['eval_identical']]} | {result['faulted_wall_s'] / result['reference_wall_s']:.2f} |",
        ]
    )
    (args.out / "fault_resume_rllib.md").write_text(table + "\n")
    print(json.dumps(result, indent=2))
    print("\n" + table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
