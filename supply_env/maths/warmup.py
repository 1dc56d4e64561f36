"""``supply-env warmup``: compile the numba kernels now, so the first real run starts at once.

Evaluates one paper scenario with every derivative through both drivers of the engine (the
one-copy `evaluate` of the ParallelEnv and the controllers, and the parallel `evaluate_batch` of
the vector env, training and ``supply-env evaluate``), and the hardware arena, whose items take
the large-arena pre-split; prints how long it took and where numba cached the result
(`supply_env.maths._compiled.cache`). Run it once after installing, or after an upgrade.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

# numba-free: the console script imports this module for `notice_if_cold` before anything heavy
# (main imports the engine, the scenarios and tyro when it runs)
from supply_env.maths._compiled import cache as compiled_cache

__all__ = ["WarmupConfig", "main", "notice_if_cold"]


@dataclass(frozen=True)
class WarmupConfig:
    """``supply-env warmup`` takes no options (``--help`` only)."""


def notice_if_cold() -> None:
    """One line on stderr if either driver of the engine is not compiled yet (once per process):
    the console script says it before a command imports its modules, so the notice comes first,
    before any compiling, and a first run does not look hung."""
    compiled_cache.notice_if_cold(parallel=False)
    compiled_cache.notice_if_cold(parallel=True)


def main(argv: list[str] | None = None) -> int:
    """Command line entry point; returns the exit status."""
    from supply_env.maths.coverage import ScenarioBatch, evaluate, evaluate_batch
    from supply_env.problem import scenarios
    from supply_env.utils.flags import parse as parse_flags

    description = (__doc__ or "").split("\n\n")[0]
    parse_flags(WarmupConfig, [] if argv is None else argv, prog="supply-env warmup", description=description)
    cold = compiled_cache.is_cold() or compiled_cache.is_cold(parallel=True)
    start = time.perf_counter()
    sc = scenarios.paper(1, seed=0)
    evaluate(sc, sc.positions, sc.positions * 0.0, derivatives=True, pairwise=True, time_mode="full")
    evaluate(sc, sc.positions)
    evaluate_batch(ScenarioBatch([sc]), sc.positions[None], derivatives=True)
    arena = scenarios.hardware(1)
    evaluate(arena, arena.positions)
    seconds = time.perf_counter() - start
    state = "compiled" if cold else "already compiled; loaded"
    print(f"numba kernels {state} in {seconds:.1f} s; cache: {compiled_cache.cache_location()}")
    return 0
