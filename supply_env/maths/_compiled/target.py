"""Let numba use 512-bit vectors on CPUs that have them (docs/performance.md, "Vector width").

LLVM's tuning for Intel's AVX-512 server cores (``skylake-avx512`` and later) prefers 256-bit
vectors even though the 512-bit instructions are there, so numba vectorises the quadrature's
loops (`_kernels._kernel_block`: an exp per robot per point) four doubles at a time. Turning
that preference off (the LLVM feature ``-prefer-256-bit``) gives them eight: on this project's
2-core Xeon a batched evaluation of 64 paper-2 states took about 0.9x the time
(``benchmarks/bench_kernels.py``, best of 5 rounds; the rounds spread widely).

numba has no per-function switch for this, only the process-wide target features, so
`prefer_wide_vectors` sets ``numba.core.config.CPU_FEATURES`` once, before the first compilation,
and only when all of these hold:

- the CPU has AVX-512 (``avx512f``);
- the user has chosen no target (``NUMBA_CPU_NAME`` and ``NUMBA_CPU_FEATURES`` unset);
- ``SUPPLY_ENV_WIDE_VECTORS`` is not ``0`` (the opt-out);
- numba has not compiled anything in this process yet (the target is fixed by then).

The features are the host's own, plus ``-prefer-256-bit``; numba's on-disk cache keys its
entries by them, so a process with and one without the setting never share compiled code.
Results are float64 either way; with ``fastmath`` reductions the last bits depend on the
vector width, as they already differ between an AVX2 and an AVX-512 machine.
"""

from __future__ import annotations

import os

import llvmlite.binding as llvm
from numba.core import config, registry

__all__ = ["prefer_wide_vectors", "wide_vectors_enabled"]

OPT_OUT = "SUPPLY_ENV_WIDE_VECTORS"
FEATURE = "-prefer-256-bit"


def _setting(name: str) -> str | None:
    """numba's config value ``name`` (its settings are module globals made from the environment)."""
    return getattr(config, name, None)


def _numba_started() -> bool:
    """True once numba's CPU target (and so its target machine) exists in this process."""
    # a cached property: reading it would create it, so look in the instance's dict instead
    return "_toplevel_target_context" in vars(registry.cpu_target)


def prefer_wide_vectors() -> bool:
    """Set numba's target features to the host's plus ``-prefer-256-bit`` where that is safe
    (module docstring). Returns whether the setting is now in force."""
    if wide_vectors_enabled():
        return True
    if os.environ.get(OPT_OUT, "1") == "0":
        return False
    if "NUMBA_CPU_NAME" in os.environ or "NUMBA_CPU_FEATURES" in os.environ:
        return False
    if _setting("CPU_FEATURES") is not None or _setting("CPU_NAME") is not None or _numba_started():
        return False
    features = llvm.get_host_cpu_features()
    if not features.get("avx512f", False):
        return False
    config.CPU_FEATURES = f"{features.flatten()},{FEATURE}"  # pyright: ignore[reportAttributeAccessIssue]  (read by numba at start-up)
    return True


def wide_vectors_enabled() -> bool:
    """Whether numba's target features in this process end with ``-prefer-256-bit``."""
    chosen = _setting("CPU_FEATURES")
    return chosen is not None and chosen.split(",")[-1] == FEATURE
