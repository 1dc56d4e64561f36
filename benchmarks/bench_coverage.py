"""Cost and accuracy of `supply_env.maths.coverage.evaluate` on paper scenario 1 (Table I).

For N = 10 (the issue's reference point) and N = 5, 15, 50, 100 robots (scenario 1's demand
data, supplies uniform in [0, 20], positions uniform in Q, M = 2), prints milliseconds per
`evaluate` without and with derivatives, area quadrature points per cell, and the achieved
error against a high-accuracy run (tau = 4): max relative error of the masses and max
centroid error over the region's diameter. Also the time of one numpy exp over as many values
as the N = 10 call evaluates (same run), so the figures can be read against this machine's
speed at the moment. Times are medians over repeats of the process's CPU time
(``time.process_time``), which a shared machine's load disturbs far less than wall time.

With ``--against DIR`` (a source tree of another version, e.g. ``git worktree add /tmp/old
50378a2``) both versions are measured in one run, each in its own child process (numba
compiles each tree's kernels into its own cache), alternating over ``--rounds`` rounds, and the
table of ratios (this version over the other) is printed after the two tables. ``--tau`` and
``--tau-against`` default to each version's own `quadrature.EVALUATE_TAU`.

    python benchmarks/bench_coverage.py [--tau TAU] [--repeats R] [--seeds S]
        [--against DIR [--tau-against TAU] [--rounds 3]]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

from supply_env.maths.coverage import evaluate
from supply_env.maths.quadrature import EVALUATE_TAU
from supply_env.problem import scenarios

SIZES = (10, 5, 15, 50, 100)


def scenario1_with(n: int, seed: int):
    """Paper scenario 1 with exactly n robots (Table I's distributions otherwise)."""
    base = scenarios.paper(1, seed=seed)
    rng = np.random.default_rng(seed)
    return base.replace(supplies=rng.uniform(0, 20, (n, 2)), positions=rng.uniform(-1, 1, (n, 2)))


def median_ms(fn, repeats: int) -> float:
    fn()  # warm the rule caches
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return 1e3 * float(np.median(times))


def measure(tau: float | None, repeats: int, seeds: int) -> dict:
    """The table's figures for this process's supply_env: {N: [ms, ms deriv, pts/cell, err m, err c]},
    plus the numpy exp reference under "exp"."""
    rows: dict = {}
    exp_ref = None
    for n in SIZES:
        t_plain, t_deriv, pts, err_m, err_c = [], [], [], 0.0, 0.0
        for seed in range(seeds):
            sc = scenario1_with(n, seed)
            p = sc.positions
            t_plain.append(median_ms(lambda: evaluate(sc, p, tau=tau), repeats))
            t_deriv.append(median_ms(lambda: evaluate(sc, p, derivatives=True, tau=tau), max(3, repeats // 3)))
            cov = evaluate(sc, p, tau=tau)
            ref = evaluate(sc, p, tau=4.0)
            m = sc.membership
            pts.append(cov.num_points[m].mean())
            err_m = max(err_m, float(np.max(np.abs(cov.mass - ref.mass)[m] / ref.mass[m])))
            err_c = max(
                err_c, float(np.max(np.hypot(*(cov.centroid - ref.centroid).transpose(2, 0, 1))[m])) / sc.diameter
            )
            if n == 10 and exp_ref is None:
                values = np.random.default_rng(0).random(int(cov.num_points.sum()) * n)
                exp_ref = median_ms(lambda: np.exp(values), repeats)
        rows[str(n)] = [float(np.median(t_plain)), float(np.median(t_deriv)), float(np.mean(pts)), err_m, err_c]
    rows["exp"] = exp_ref
    return rows


def print_table(title: str, rows: dict) -> None:
    print(title)
    print(f"{'N':>4} {'ms':>8} {'ms deriv':>9} {'pts/cell':>9} {'rel err m':>10} {'err c/diam':>11}")
    for n in SIZES:
        ms, ms_d, pts, err_m, err_c = rows[str(n)]
        print(f"{n:>4} {ms:>8.2f} {ms_d:>9.2f} {pts:>9.0f} {err_m:>10.1e} {err_c:>11.1e}")
    print(f"reference: one np.exp over the N = 10 call's (points x robots) values: {rows['exp']:.2f} ms CPU")


def _child(tree: str | None, tau: float | None, repeats: int, seeds: int) -> dict:
    env = dict(os.environ)
    if tree is not None:  # ahead of the installed (editable) supply_env
        env["PYTHONPATH"] = os.pathsep.join([tree, env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    cmd = [sys.executable, __file__, "--child", "--repeats", str(repeats), "--seeds", str(seeds)]
    if tau is not None:
        cmd += ["--tau", str(tau)]
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--tau", type=float, default=None, help="quadrature accuracy (default: evaluate's)")
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--seeds", type=int, default=3, help="scenarios per N (times and errors are over these)")
    parser.add_argument("--against", default=None, help="source tree of another version to compare with")
    parser.add_argument("--tau-against", type=float, default=None, help="tau for --against (default: its own)")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds with --against")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.repeats < 1 or args.seeds < 1 or args.rounds < 1:
        print("bench_coverage.py: --repeats, --seeds and --rounds must be >= 1", file=sys.stderr)
        raise SystemExit(2)
    if args.against is not None and not os.path.isdir(os.path.join(args.against, "supply_env")):
        print(f"bench_coverage.py: --against {args.against!r} holds no supply_env/ package", file=sys.stderr)
        raise SystemExit(2)

    if args.child:
        import supply_env

        rows = measure(args.tau, args.repeats, args.seeds)
        rows["source"] = os.path.dirname(supply_env.__file__)
        print(json.dumps(rows))
        return
    if args.against is None:
        tau = EVALUATE_TAU if args.tau is None else args.tau
        print_table(
            f"evaluate() on paper scenario 1, M = 2, tau = {tau}; reference tau = 4",
            measure(tau, args.repeats, args.seeds),
        )
        return

    runs: dict[str, list[dict]] = {"this": [], "against": []}
    for _ in range(args.rounds):  # alternate, so both versions share the machine's state
        runs["this"].append(_child(None, args.tau, args.repeats, args.seeds))
        runs["against"].append(_child(args.against, args.tau_against, args.repeats, args.seeds))
    merged = {}
    for key, rounds in runs.items():
        merged[key] = {n: list(np.median([r[n] for r in rounds], axis=0)) for n in map(str, SIZES)}
        merged[key]["exp"] = float(np.median([r["exp"] for r in rounds]))
    tau_this = "its default" if args.tau is None else args.tau
    tau_other = "its default" if args.tau_against is None else args.tau_against
    print_table(f"this version ({runs['this'][0]['source']}), tau = {tau_this}; reference tau = 4", merged["this"])
    print_table(f"against ({runs['against'][0]['source']}), tau = {tau_other}; reference tau = 4", merged["against"])
    print(f"ratios this / against (medians of {args.rounds} alternating rounds)")
    print(f"{'N':>4} {'ms':>8} {'ms deriv':>9} {'pts/cell':>9}")
    for n in map(str, SIZES):
        a, b = merged["this"][n], merged["against"][n]
        print(f"{n:>4} {a[0] / b[0]:>8.3f} {a[1] / b[1]:>9.3f} {a[2] / b[2]:>9.3f}")


if __name__ == "__main__":
    main()
