"""Env and vector-env throughput of this tree against another source tree, paired.

For a change that must not cost speed (issue 22: each rate at least 0.97x of before), this
measures the same cells on both trees:

- the ParallelEnv (`supply_env.parallel_env`) with random actions, steps per second;
- the vector env (`supply_env.vector_env`) at E copies, env-steps (copy-steps) per second;

on paper scenario 1 and 2 (the first seeded draws), at the env's default accuracy, with
``NUMBA_NUM_THREADS`` set (``--threads``, default 1) and ``supply_env`` imported from each tree
(``PYTHONPATH``). Two methods:

- ``--method time`` (default): one long-lived child per tree holds every cell's env. In each
  round the parent asks both children, back to back (the order alternating between rounds),
  to take the same next K steps of a cell, and records old time / new time: a paired ratio,
  so a change of load between rounds cancels. It reports the median ratio over the rounds with
  its quartiles, for process CPU time and wall time. Both trees step the same seeded episode
  with the same actions, so they time the same states.
- ``--method instructions``: each cell in one child per tree under
  ``valgrind --tool=callgrind``, counting the instructions of ``--steps`` steps (after five
  warm-up steps; all cells of a tree in one valgrind run, instrumented only while counting, by
  client requests from a small C helper compiled here). A deterministic proxy, blind to cache misses and vector width, and
  independent of the machine's load. With ``--cache-sim`` callgrind also simulates the caches
  and branch predictors and the table adds D1 and LL misses and branch mispredicts per
  env-step (simulated: deterministic, but only a proxy of the real core's). numba's compiled code is reused from each tree's cache
  (the children pin ``NUMBA_CPU_NAME``/``NUMBA_CPU_FEATURES`` to the host's, so running under
  valgrind does not change numba's cache key).

    git worktree add --detach /tmp/old 9d4be70
    python benchmarks/bench_against.py --against /tmp/old [--rounds 21] [--seconds 0.3]
    python benchmarks/bench_against.py --against /tmp/old --method instructions [--steps 200] [--cache-sim]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]

# One cell's env, its 64 seeded actions and its first 5 (warm-up) steps: the start of both
# child scripts below, so the timed and the counted steps are the same states.
MAKE_CELL = r"""
import ctypes, json, sys, time
import numpy as np
import supply_env
def make(kind, scenario, copies):
    rng = np.random.default_rng(0)
    if kind == "parallel":
        env = supply_env.parallel_env(scenario=scenario, max_cycles=None)
        env.reset(seed=0)
        actions = [{a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents} for _ in range(64)]
    else:
        env = supply_env.vector_env(scenario=scenario, num_envs=copies, max_cycles=None)
        env.reset(seed=0)
        actions = rng.uniform(-1, 1, (64, *env.action_space.shape)).astype(np.float32)
    state = [0]
    def run(steps):
        for _ in range(steps):
            env.step(actions[state[0] % 64])
            state[0] += 1
    run(5)
    return run
"""

# Builds every cell's env, then answers "cell steps" lines with the CPU and wall seconds of
# the next `steps` steps of that cell.
SERVER = (
    MAKE_CELL
    + r"""
cells = [make(kind, scenario, copies) for kind, scenario, copies in json.loads(sys.argv[1])]
print("ready", flush=True)
for line in sys.stdin:
    cell, steps = map(int, line.split())
    wall, cpu = time.perf_counter(), time.process_time()
    cells[cell](steps)
    print(json.dumps({"wall": time.perf_counter() - wall, "cpu": time.process_time() - cpu}), flush=True)
"""
)

# Every cell under one callgrind: per cell, warm up, then count the instructions of its steps only
# (instrumented and dumped under the cell's index by the C helper).
COUNTED = (
    MAKE_CELL
    + r"""
lib = ctypes.CDLL(sys.argv[2])
for index, (kind, scenario, copies, steps) in enumerate(json.loads(sys.argv[1])):
    run = make(kind, scenario, copies)
    lib.counted_start()
    run(steps)
    lib.counted_stop(f"cell {index}".encode())
"""
)

HELPER_C = r"""
#include <valgrind/callgrind.h>
void counted_start(void) { CALLGRIND_START_INSTRUMENTATION; CALLGRIND_ZERO_STATS; }
void counted_stop(const char *name) { CALLGRIND_DUMP_STATS_AT(name); CALLGRIND_STOP_INSTRUMENTATION; }
"""


def child_env(tree: Path, threads: int) -> dict[str, str]:
    """The environment of a child importing ``supply_env`` from ``tree``."""
    return {**os.environ, "PYTHONPATH": str(tree), "NUMBA_NUM_THREADS": str(threads), "OMP_NUM_THREADS": "1"}


class Server:
    """A child process holding every cell's env of one tree."""

    def __init__(self, tree: Path, cells: list[tuple[str, str, int]], threads: int) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-c", SERVER, json.dumps(cells)],
            env=child_env(tree, threads),
            cwd=tree,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self.process.stdout is not None and self.process.stdin is not None
        self.stdin, self.stdout = self.process.stdin, self.process.stdout
        if self.stdout.readline().strip() != "ready":
            raise RuntimeError(f"the child of {tree} did not start")

    def run(self, cell: int, steps: int) -> dict[str, float]:
        self.stdin.write(f"{cell} {steps}\n")
        self.stdin.flush()
        return json.loads(self.stdout.readline())

    def close(self) -> None:
        self.stdin.close()
        self.process.wait()


def quartiles(values: list[float]) -> tuple[float, float, float]:
    q1, median, q3 = statistics.quantiles(values, n=4, method="inclusive")
    return q1, median, q3


def paired_times(args, trees: dict[str, Path], cells: list[tuple[str, str, int]]) -> list[dict]:
    servers = {name: Server(tree, cells, args.threads) for name, tree in trees.items()}
    try:
        results = []
        for index, (kind, scenario, copies) in enumerate(cells):
            # K steps per round: about --seconds on the new tree (same K for both trees).
            probe = servers["new"].run(index, 2)
            servers["old"].run(index, 2)
            steps = max(2, round(args.seconds / max(probe["wall"] / 2, 1e-6)))
            rounds: dict[str, list[dict[str, float]]] = {"old": [], "new": []}
            for r in range(args.rounds):
                for name in ("old", "new") if r % 2 == 0 else ("new", "old"):
                    rounds[name].append(servers[name].run(index, steps))
            row: dict = dict(env=kind, scenario=scenario, copies=copies, steps=steps, raw=rounds)
            per = steps * (1 if kind == "parallel" else copies)
            for clock in ("cpu", "wall"):
                ratios = [o[clock] / n[clock] for o, n in zip(rounds["old"], rounds["new"])]
                row[f"ratio_{clock}"] = quartiles(ratios)
                for name in trees:
                    row[f"{name}_{clock}"] = statistics.median(per / t[clock] for t in rounds[name])
            results.append(row)
            print(f"{kind} {scenario} E={copies} done", file=sys.stderr, flush=True)
    finally:
        for server in servers.values():
            server.close()
    print(
        f"threads: {args.threads} (NUMBA_NUM_THREADS); {args.rounds} paired rounds of ~{args.seconds} s per cell"
        f" (old and new back to back, order alternating); load before: {os.getloadavg()[0]:.2f}"
    )
    print("new / old: median of the per-round ratios old time / new time [quartiles]; rates are medians")
    print("| env | scenario | E | steps/round | old (CPU) | new (CPU) | new / old (CPU) | new / old (wall) |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for row in results:
        e = row["copies"] if row["env"] == "vector" else "-"
        cpu, wall = row["ratio_cpu"], row["ratio_wall"]
        print(
            f"| {row['env']} | {row['scenario']} | {e} | {row['steps']} | {row['old_cpu']:.0f} | {row['new_cpu']:.0f}"
            f" | {cpu[1]:.3f} [{cpu[0]:.3f}, {cpu[2]:.3f}] | {wall[1]:.3f} [{wall[0]:.3f}, {wall[2]:.3f}] |"
        )
    return results


def host_target() -> dict[str, str]:
    """numba's target for this host, as the variables that pin it (numba's cache key)."""
    import llvmlite.binding as llvm

    return {"NUMBA_CPU_NAME": llvm.get_host_cpu_name(), "NUMBA_CPU_FEATURES": llvm.get_host_cpu_features().flatten()}


def counted(tree: Path, cells: list[tuple[str, str, int, int]], threads: int, helper: Path, out: Path, sim: bool):
    """Start ``tree``'s callgrind run of every cell's ``steps`` steps, dumping into ``out``
    (``sim``: with the cache and branch simulation)."""
    simulate = ["--cache-sim=yes", "--branch-sim=yes"] if sim else []
    return subprocess.Popen(
        ["valgrind", "--tool=callgrind", "--instr-atstart=no", *simulate, f"--callgrind-out-file={out / 'cg.out'}"]
        + [sys.executable, "-c", COUNTED, json.dumps(cells), str(helper)],
        env={**child_env(tree, threads), **host_target(), "PYTHONHASHSEED": "0"},
        cwd=tree,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


# The table's counts: callgrind's events summed (Ir alone without the simulation).
COUNTS = {
    "instr.": ("Ir",),
    "D1 misses": ("D1mr", "D1mw"),
    "LL misses": ("DLmr", "DLmw"),
    "mispredicts": ("Bcm", "Bim"),
}


def dumped_totals(out: Path, count: int) -> list[dict[str, int]]:
    """Each cell's event totals (`COUNTS` that were recorded) from the callgrind dumps in ``out``."""
    totals: dict[int, dict[str, int]] = {}
    for path in out.glob("cg.out*"):
        text = path.read_text(errors="replace")
        cell = re.search(r"^desc: Trigger: Client Request: cell (\d+)$", text, re.MULTILINE)
        events = re.search(r"^events: (.+)$", text, re.MULTILINE)
        total = re.search(r"^(?:summary|totals): ([\d ]+)$", text, re.MULTILINE)
        if cell and events and total:
            recorded = dict(zip(events.group(1).split(), map(int, total.group(1).split())))
            totals[int(cell.group(1))] = {
                name: sum(recorded[e] for e in parts)
                for name, parts in COUNTS.items()
                if all(e in recorded for e in parts)
            }
    if sorted(totals) != list(range(count)):
        raise RuntimeError(f"callgrind dumps of cells {sorted(totals)} in {out}, expected {count}")
    return [totals[i] for i in range(count)]


def instructions(args, trees: dict[str, Path], cells: list[tuple[str, str, int]]) -> list[dict]:
    counts = [
        (kind, scenario, copies, args.steps if kind == "parallel" else max(2, args.steps // copies))
        for kind, scenario, copies in cells
    ]
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder)
        helper = out / "counted.so"
        (out / "counted.c").write_text(HELPER_C)
        subprocess.run(["cc", "-shared", "-fPIC", "-O1", "-o", str(helper), str(out / "counted.c")], check=True)
        # Both trees at once: the counts do not depend on the load.
        runs = {}
        for name, tree in trees.items():
            (out / name).mkdir()
            runs[name] = counted(tree, counts, args.threads, helper, out / name, args.cache_sim)
        totals = {}
        for name, run in runs.items():
            _, errors = run.communicate()
            if run.returncode:
                raise RuntimeError(f"the callgrind run of {trees[name]} failed:\n{errors[-2000:]}")
            totals[name] = dumped_totals(out / name, len(counts))
    results = []
    names = [name for name in COUNTS if all(name in t for t in totals["old"] + totals["new"])]
    for i, (kind, scenario, copies, steps) in enumerate(counts):
        per = steps * (1 if kind == "parallel" else copies)
        row: dict = dict(env=kind, scenario=scenario, copies=copies, steps=steps)
        for name in names:
            old, new = totals["old"][i][name] / per, totals["new"][i][name] / per
            row[name] = {"old": old, "new": new, "ratio": old / new if new else float("nan")}
        results.append(row)
    print(f"threads: {args.threads} (NUMBA_NUM_THREADS); callgrind counts per env-step")
    print("new / old: old count / new count (above 1: the new tree does less)")
    header = "".join(f" {name} old | {name} new | new / old |" for name in names)
    print(f"| env | scenario | E | steps |{header}")
    print("| --- | --- | ---: | ---: |" + " ---: | ---: | ---: |" * len(names))
    for row in results:
        e = row["copies"] if row["env"] == "vector" else "-"
        cells_text = "".join(
            f" {_count(row[name]['old'])} | {_count(row[name]['new'])} | {row[name]['ratio']:.3f} |" for name in names
        )
        print(f"| {row['env']} | {row['scenario']} | {e} | {row['steps']} |{cells_text}")
    return results


def _count(value: float) -> str:
    return f"{value / 1e6:.2f} M" if value >= 1e5 else f"{value:.0f}"


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--against", required=True, type=Path, help="the other source tree (e.g. a git worktree)")
    parser.add_argument("--method", choices=("time", "instructions"), default="time")
    parser.add_argument("--rounds", type=int, default=21, help="paired rounds per cell (time)")
    parser.add_argument("--seconds", type=float, default=0.3, help="length of one round on one tree (time)")
    parser.add_argument("--steps", type=int, default=200, help="counted env-steps per cell (instructions)")
    parser.add_argument("--cache-sim", action="store_true", help="also simulate caches and branches (instructions)")
    parser.add_argument("--threads", type=int, default=1, help="NUMBA_NUM_THREADS of the children")
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 16, 64], help="vector env copies E")
    parser.add_argument("--scenarios", nargs="+", default=["paper1", "paper2"])
    parser.add_argument("--parallel", action=argparse.BooleanOptionalAction, default=True, help="ParallelEnv cells")
    parser.add_argument("--json", type=Path, help="also write the results here")
    args = parser.parse_args()
    trees = {"old": args.against.resolve(), "new": HERE}
    cells = [("parallel", s, 1) for s in args.scenarios if args.parallel] + [
        ("vector", s, e) for s in args.scenarios for e in args.batch
    ]
    started = time.perf_counter()
    results = (paired_times if args.method == "time" else instructions)(args, trees, cells)
    print(f"({time.perf_counter() - started:.0f} s)", file=sys.stderr)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
