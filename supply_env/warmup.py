"""``supply-env warmup``: compile the numba kernels now, so the first real run starts at once.

Evaluates one paper scenario with every derivative (the code paths the environment, the
controllers and the reproduction use), prints how long it took and where numba cached the
result (`supply_env.kernel_cache`). Run it once after installing, or after an upgrade.
"""

from __future__ import annotations

import argparse
import time

from supply_env import kernel_cache, scenarios
from supply_env.coverage import evaluate

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Command line entry point; returns the exit status."""
    parser = argparse.ArgumentParser(prog="supply-env warmup", description=(__doc__ or "").splitlines()[0])
    parser.parse_args(argv)
    cold = kernel_cache.is_cold()
    start = time.perf_counter()
    sc = scenarios.paper(1, seed=0)
    evaluate(sc, sc.positions, sc.positions * 0.0, derivatives=True, pairwise=True, time_mode="full")
    evaluate(sc, sc.positions)
    seconds = time.perf_counter() - start
    state = "compiled" if cold else "already compiled; loaded"
    print(f"numba kernels {state} in {seconds:.1f} s; cache: {kernel_cache.cache_location()}")
    return 0
