"""Cost and accuracy of `supply_env.coverage.evaluate` on paper scenario 1 (Table I).

For N = 10 (the issue's reference point) and N = 5, 15, 50, 100 robots (scenario 1's demand
data, supplies uniform in [0, 20], positions uniform in Q, M = 2), prints milliseconds per
`evaluate` without and with derivatives, area quadrature points per cell, and the achieved
error against a high-accuracy run (tau = 4): max relative error of the masses and max
centroid error over the region's diameter. Also the time of one numpy exp over as many values
as the N = 10 call evaluates (same run), so the figures can be read against this machine's
speed at the moment. Times are medians over repeats of the process's CPU time
(``time.process_time``), which a shared machine's load disturbs far less than wall time.

    python benchmarks/bench_coverage.py [--tau TAU] [--repeats R]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from supply_env import scenarios
from supply_env.coverage import evaluate
from supply_env.quadrature import DEFAULT_TAU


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tau", type=float, default=DEFAULT_TAU, help="quadrature accuracy (default: evaluate's)")
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--seeds", type=int, default=3, help="scenarios per N (times and errors are over these)")
    args = parser.parse_args()

    print(f"evaluate() on paper scenario 1, M = 2, tau = {args.tau}; reference tau = 4")
    header = f"{'N':>4} {'ms':>8} {'ms deriv':>9} {'pts/cell':>9} {'rel err m':>10} {'err c/diam':>11}"
    print(header)
    exp_ref = None
    for n in (10, 5, 15, 50, 100):
        t_plain, t_deriv, pts, err_m, err_c = [], [], [], 0.0, 0.0
        for seed in range(args.seeds):
            sc = scenario1_with(n, seed)
            p = sc.positions
            t_plain.append(median_ms(lambda: evaluate(sc, p, tau=args.tau), args.repeats))
            t_deriv.append(
                median_ms(lambda: evaluate(sc, p, derivatives=True, tau=args.tau), max(3, args.repeats // 3))
            )
            cov = evaluate(sc, p, tau=args.tau)
            ref = evaluate(sc, p, tau=4.0)
            m = sc.membership
            pts.append(cov.num_points[m].mean())
            err_m = max(err_m, float(np.max(np.abs(cov.mass - ref.mass)[m] / ref.mass[m])))
            err_c = max(
                err_c, float(np.max(np.hypot(*(cov.centroid - ref.centroid).transpose(2, 0, 1))[m])) / sc.diameter
            )
            if n == 10 and exp_ref is None:
                values = np.random.default_rng(0).random(int(cov.num_points.sum()) * n)
                exp_ref = median_ms(lambda: np.exp(values), args.repeats)
        print(
            f"{n:>4} {np.median(t_plain):>8.2f} {np.median(t_deriv):>9.2f} {np.mean(pts):>9.0f} "
            f"{err_m:>10.1e} {err_c:>11.1e}"
        )
    print(f"reference: one np.exp over the N = 10 call's (points x robots) values: {exp_ref:.2f} ms CPU")


if __name__ == "__main__":
    main()
