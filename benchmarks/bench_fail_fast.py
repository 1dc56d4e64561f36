"""How fast `evaluate` rejects a density too sharp to integrate (it used to hang).

A density such as ``Sigma = 1e-10 I`` would need ~1e20 quadrature pieces; `evaluate` refuses
it with a ValueError ("too sharp") after estimating the count. This measures, for the same
four scenarios as ``tests/test_reliability.py::test_absurdly_sharp_density_fails_fast_with_a_clear_error``,
the wall time until the error, against a 5 s budget (exit status 1 beyond it).

    python benchmarks/bench_fail_fast.py [--budget-s 5]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from supply_env import Scenario
from supply_env.maths.coverage import evaluate

# tests/cases.py's smallest valid scenario, which the reliability test changes
GOOD = dict(
    region=[[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]],
    demand_locations=[[0.0, 0.0]],
    demands=[[1.0, 2.0]],
    supplies=[[1.0, 0.0], [0.0, 3.0]],
    positions=[[0.5, 0.5], [-0.5, 0.2]],
)
CASES = {
    "Sigma-1e-10": dict(Sigma=1e-10 * np.eye(2)),
    "sigma-1e-6": dict(sigma=1e-6),
    "Sigma-ill-conditioned": dict(Sigma=np.diag([1e-8, 1.0])),
    "Sigma-1e-300": dict(Sigma=1e-300 * np.eye(2)),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget-s", type=float, default=5.0)
    args = parser.parse_args(argv)
    evaluate(Scenario(**GOOD), GOOD["positions"])  # compile the kernels outside the timing
    slow = []
    for label, changes in CASES.items():
        sc = Scenario(**{**GOOD, **changes})
        start = time.perf_counter()
        try:
            evaluate(sc, sc.positions)
        except ValueError as error:
            assert "too sharp" in str(error), error
        else:
            raise AssertionError(f"{label}: no error")
        seconds = time.perf_counter() - start
        print(f"{label:22s} rejected in {seconds * 1e3:8.1f} ms (budget {args.budget_s:.0f} s)")
        if seconds > args.budget_s:
            slow.append(label)
    if slow:
        print(f"over budget: {slow}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
