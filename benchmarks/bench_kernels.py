"""Where the batched evaluation's speed comes from: vector width, the wide rule, the code itself.

Times `supply_env.maths.coverage.evaluate_batch` (no derivatives, what a vector-env step runs)
on the same 64 paper-2 states (10 snapshots of a random-action batch, E = 64, one thread) in
child processes, one per variant, ``--rounds`` interleaved rounds, the best of each:

- 512-bit or 256-bit vectors: ``NUMBA_CPU_FEATURES`` set to the host's features with or
  without ``-prefer-256-bit`` (what `supply_env.maths._compiled.target` sets on AVX-512 CPUs, and
  LLVM's default for them);
- ``wide rule`` on or off: `quadrature.WIDE_SPAN_FACTOR` as shipped, or 1 (the plan without
  the degree-29 rule: a wide triangle is then never fewer points);
- with ``--against DIR``, another source tree (e.g. ``git worktree add /tmp/old 882c868``) with
  its own code and defaults, at both vector widths (its kernels compile into its own cache).

Copy-evaluations per second and area points per copy; ratios against the first row.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_kernels.py [--against DIR] [--rounds 3] [--tau 24]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

import llvmlite.binding as llvm

CHILD = r"""
import json, sys, time
import numpy as np
import supply_env
from supply_env.maths import quadrature
from supply_env.maths.coverage import evaluate_batch
tau, wide_rule = float(sys.argv[1]), sys.argv[2] == "1"
if not wide_rule and hasattr(quadrature, "WIDE_SPAN_FACTOR"):
    quadrature.WIDE_SPAN_FACTOR = 1.0
venv = supply_env.vector_env(scenario="paper2", num_envs=64, num_threads=1, tau=tau)
venv.reset(seed=0)
rng = np.random.default_rng(0)
states = []
for k in range(100):
    venv.step(rng.uniform(-1, 1, size=(64, venv.num_agents, 2)))
    if k % 10 == 9:
        states.append(venv.positions.copy())
batch = venv.scenario_batch
points = sum(int(evaluate_batch(batch, s, tau=tau, num_threads=1).num_points.sum()) for s in states)
best = float("inf")
for _ in range(3):
    t = time.perf_counter()
    for s in states:
        evaluate_batch(batch, s, tau=tau, num_threads=1)
    best = min(best, time.perf_counter() - t)
print(json.dumps({"rate": len(states) * 64 / best, "points": points / len(states) / 64, "source": supply_env.__file__}))
"""


def _child(source: str, tau: float, wide_vectors: bool, wide_rule: bool) -> dict:
    env = dict(os.environ, PYTHONPATH=source, NUMBA_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    # the target set explicitly, the same way for both trees (the older one has no _numba_target)
    host = llvm.get_host_cpu_features().flatten()
    env["NUMBA_CPU_FEATURES"] = f"{host},-prefer-256-bit" if wide_vectors else host
    with tempfile.TemporaryDirectory() as scratch:  # run outside any tree, so PYTHONPATH decides
        out = subprocess.run(
            [sys.executable, "-c", CHILD, str(tau), "1" if wide_rule else "0"],
            env=env,
            cwd=scratch,
            capture_output=True,
            text=True,
        )
    if out.returncode != 0:
        raise SystemExit(f"bench_kernels.py: the child for {source} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--against", default=None, help="source tree of another version to compare with")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (best of each variant)")
    parser.add_argument("--tau", type=float, default=24.0, help="quadrature tau (the env's default: 24)")
    args = parser.parse_args()
    if args.rounds < 1 or args.tau <= 0:
        parser.error(f"--rounds must be >= 1 and --tau > 0, got {args.rounds} and {args.tau}")
    if args.against is not None and not os.path.isdir(os.path.join(args.against, "supply_env")):
        parser.error(f"--against {args.against!r} holds no supply_env/ package")
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    variants = []
    if args.against is not None:
        variants += [(f"{args.against}, 256-bit", args.against, False, True)]
        variants += [(f"{args.against}, 512-bit", args.against, True, True)]
    variants += [
        ("this tree, 256-bit, no wide rule", here, False, False),
        ("this tree, 512-bit, no wide rule", here, True, False),
        ("this tree, 256-bit, wide rule", here, False, True),
        ("this tree, 512-bit, wide rule (shipped)", here, True, True),
    ]
    best: dict[str, dict] = {}
    for r in range(args.rounds):
        for name, source, vectors, rule in variants:
            got = _child(source, args.tau, vectors, rule)
            if not got["source"].startswith(os.path.abspath(source)):
                raise SystemExit(f"bench_kernels.py: the child imported {got['source']}, not {source}")
            print(f"round {r + 1}: {name}: {got['rate']:.0f} copy-evaluations/s", file=sys.stderr, flush=True)
            if name not in best or got["rate"] > best[name]["rate"]:
                best[name] = got
    first = best[variants[0][0]]["rate"]
    print(f"evaluate_batch, 64 paper-2 states, tau = {args.tau:g}, one thread; best of {args.rounds} rounds")
    print(f"{'variant':<48} {'copy-evals/s':>13} {'pts/copy':>9} {'vs first':>9}")
    for name, *_ in variants:
        b = best[name]
        print(f"{name:<48} {b['rate']:>13.0f} {b['points']:>9.0f} {b['rate'] / first:>8.2f}x")


if __name__ == "__main__":
    main()
