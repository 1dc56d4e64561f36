"""Env and vector-env throughput of this tree against another source tree, interleaved.

For a change that must not cost speed (issue 22: each rate at least 0.97x of before), this runs
the same measurements on both trees in alternating child processes (old, new, old, new, ...),
so both see the machine in the same state, and reports the median rate of each and their ratio:

- the ParallelEnv (`supply_env.parallel_env`) with random actions, steps per second;
- the vector env (`supply_env.vector_env`) at E copies, env-steps (copy-steps) per second;

on paper scenario 1 and 2 (the first seeded draws), at the env's default accuracy. Children run
with ``NUMBA_NUM_THREADS`` set (``--threads``, default 1: core for core) and import
``supply_env`` from their tree (``PYTHONPATH``); each tree keeps its own numba cache, warmed
before the first round.

    git worktree add --detach /tmp/old 9d4be70
    python benchmarks/bench_against.py --against /tmp/old [--rounds 5] [--seconds 2]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, time
import numpy as np
import supply_env
kind, scenario, copies, seconds = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
rng = np.random.default_rng(0)
if kind == "parallel":
    env = supply_env.parallel_env(scenario=scenario, max_cycles=None)
    env.reset(seed=0)
    actions = [{a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents} for _ in range(64)]
    step = lambda k: env.step(actions[k % 64])
else:
    env = supply_env.vector_env(scenario=scenario, num_envs=copies, max_cycles=None)
    env.reset(seed=0)
    actions = rng.uniform(-1, 1, (64, *env.action_space.shape)).astype(np.float32)
    step = lambda k: env.step(actions[k % 64])
for k in range(5):
    step(k)
count, start, cpu = 0, time.perf_counter(), time.process_time()
while time.perf_counter() - start < seconds:
    step(count)
    count += 1
elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
steps = count * (1 if kind == "parallel" else copies)
print(json.dumps({"wall": steps / elapsed, "cpu": steps / cpu}))
"""


def measure(tree: Path, kind: str, scenario: str, copies: int, seconds: float, threads: int) -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": str(tree), "NUMBA_NUM_THREADS": str(threads), "OMP_NUM_THREADS": "1"}
    out = subprocess.run(
        [sys.executable, "-c", CHILD, kind, scenario, str(copies), str(seconds)],
        env=env,
        cwd=tree,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--against", required=True, type=Path, help="the other source tree (e.g. a git worktree)")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds (median)")
    parser.add_argument("--seconds", type=float, default=2.0, help="length of one measurement")
    parser.add_argument("--threads", type=int, default=1, help="NUMBA_NUM_THREADS of the children")
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 16, 64], help="vector env copies E")
    parser.add_argument("--scenarios", nargs="+", default=["paper1", "paper2"])
    parser.add_argument("--json", type=Path, help="also write the results here")
    args = parser.parse_args()
    trees = {"old": args.against.resolve(), "new": HERE}
    cells = [("parallel", s, 1) for s in args.scenarios] + [
        ("vector", s, e) for s in args.scenarios for e in args.batch
    ]
    for name, tree in trees.items():  # compile each tree's kernels once, outside the timing
        measure(tree, "vector", "paper1", 2, 0.1, args.threads)
        print(f"{name}: {tree} warmed", file=sys.stderr, flush=True)
    rates = {cell: {name: [] for name in trees} for cell in cells}
    for r in range(args.rounds):
        for cell in cells:
            for name in ("old", "new") if r % 2 == 0 else ("new", "old"):
                rates[cell][name].append(measure(trees[name], *cell, args.seconds, args.threads))
        print(f"round {r + 1}/{args.rounds} done", file=sys.stderr, flush=True)
    print(
        f"threads: {args.threads} (NUMBA_NUM_THREADS); median of {args.rounds} interleaved rounds of {args.seconds} s"
    )
    print("steps per second of process CPU time (the steadier figure on a shared machine), and wall time")
    print("| env | scenario | E | old (CPU) | new (CPU) | new / old (CPU) | new / old (wall) |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: |")
    results = []
    for (kind, scenario, copies), by_tree in rates.items():
        row: dict = dict(env=kind, scenario=scenario, copies=copies, raw=by_tree)
        for clock in ("cpu", "wall"):
            old = statistics.median(r[clock] for r in by_tree["old"])
            new = statistics.median(r[clock] for r in by_tree["new"])
            row.update({f"old_{clock}": old, f"new_{clock}": new, f"ratio_{clock}": new / old})
        results.append(row)
        e = copies if kind == "vector" else "-"
        print(
            f"| {kind} | {scenario} | {e} | {row['old_cpu']:.0f} | {row['new_cpu']:.0f} | "
            f"{row['ratio_cpu']:.3f} | {row['ratio_wall']:.3f} |"
        )
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
