"""`evaluate` on large square arenas: time as a ratio to the 9 m arena's, in one run.

For squares of side 9, 20, 50 and 100 m (`supply_env.problem.arenas.square_arena`: the paper's
scenario 1 scaled up, sigma = 0.12, Sigma = I, 8 robots) and each team layout (bunched at the
centre, spread uniformly, clustered in one corner), prints the median CPU time of one
`evaluate` with derivatives (the call the QP controller makes every step), the area quadrature
points, the largest log mass (log phi's reach: masses beyond exp(709.8) are not float64s) and
the time as a ratio to the 9 m arena with the same layout and to the slowest 9 m layout. The
acceptance of docs/large_arenas.md is a ratio of at most 10 at 20 m, whatever the layout.

Times are medians over repeats of ``time.process_time`` (a shared machine's load disturbs
CPU time far less than wall time), with the sides interleaved within each repeat so that a
slow spell hits every side alike; read the ratios, not the absolute times.

    python benchmarks/bench_large_arenas.py [--repeats R] [--tau TAU] [--seed S]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from supply_env.maths.coverage import evaluate
from supply_env.maths.quadrature import EVALUATE_TAU
from supply_env.problem.arenas import LAYOUTS, square_arena

SIDES = (9.0, 20.0, 50.0, 100.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--tau", type=float, default=EVALUATE_TAU, help="quadrature accuracy (default: evaluate's)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the supplies and positions")
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")

    cases = {(side, layout): square_arena(side, layout, seed=args.seed) for side in SIDES for layout in LAYOUTS}
    velocities = {key: np.full_like(sc.positions, 0.03) for key, sc in cases.items()}
    info = {}
    for key, sc in cases.items():  # warm up (compilation, rule caches) and record the sizes
        cov = evaluate(sc, sc.positions, velocities[key], derivatives=True, tau=args.tau)
        assert cov.log_mass is not None
        info[key] = (int(cov.num_points.sum()), float(np.max(cov.log_mass)))
    times = {key: [] for key in cases}
    for _ in range(args.repeats):
        for key, sc in cases.items():
            t0 = time.process_time()
            evaluate(sc, sc.positions, velocities[key], derivatives=True, tau=args.tau)
            times[key].append(time.process_time() - t0)
    median = {key: float(np.median(t)) for key, t in times.items()}
    slowest_9 = max(median[(SIDES[0], layout)] for layout in LAYOUTS)

    print(
        f"evaluate(derivatives=True) on square arenas, sigma = 0.12, 8 robots, tau = {args.tau}, "
        f"{args.repeats} repeats (CPU time, shared machine: read the ratios)"
    )
    print(
        f"{'side':>5} {'layout':>8} {'ms':>9} {'points':>10} {'max log m':>10} {'/ 9 m same':>11} {'/ 9 m worst':>12}"
    )
    for (side, layout), t in median.items():
        points, top = info[(side, layout)]
        ratio = t / median[(SIDES[0], layout)]
        print(
            f"{side:>5.0f} {layout:>8} {1e3 * t:>9.1f} {points:>10d} {top:>10.1f} {ratio:>11.2f} {t / slowest_9:>12.2f}"
        )


if __name__ == "__main__":
    main()
