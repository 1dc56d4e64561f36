"""Time of one ``rgb_array`` frame on every named scenario, against the 100 ms budget.

For each scenario of `supply_env.envs.parallel.SCENARIO_NAMES`: reset, draw the first frame (it draws
the static background), then ``--frames`` steps of seeded random actions, timing each
``env.render()`` in this process's CPU time (the steadier figure on a shared machine). Prints
the median per scenario and exits with status 1 if one exceeds the budget. Moved here from
the unit tests: a timing is a measurement, not a property of the code.

    python benchmarks/bench_render.py [--frames 8] [--budget-ms 100]
"""

from __future__ import annotations

import argparse
import sys
import time

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402

from supply_env.envs.parallel import SCENARIO_NAMES, parallel_env  # noqa: E402


def frame_times(scenario: str, frames: int) -> list[float]:
    """CPU seconds of ``frames`` successive frames after a random step each."""
    env = parallel_env(scenario=scenario, render_mode="rgb_array")
    env.reset(seed=0)
    env.render()
    rng = np.random.default_rng(0)
    times = []
    for _ in range(frames):
        env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
        start = time.process_time()
        env.render()
        times.append(time.process_time() - start)
    env.close()
    return times


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--budget-ms", type=float, default=100.0)
    args = parser.parse_args(argv)
    over = []
    for scenario in SCENARIO_NAMES:
        median_ms = 1e3 * float(np.median(frame_times(scenario, args.frames)))
        print(f"{scenario:10s} median frame {median_ms:6.1f} ms CPU (budget {args.budget_ms:.0f} ms)")
        if median_ms > args.budget_ms:
            over.append(scenario)
    if over:
        print(f"over budget: {over}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
