"""Let numba use 512-bit vectors on CPUs that have them (docs/performance.md, "Vector width").

LLVM's tuning for AVX-512 server cores prefers 256-bit vectors, so numba would vectorise the
quadrature's loops (`loops._kernel_block`: an exp per robot per point) four doubles at a time;
the LLVM feature ``-prefer-256-bit`` turned off gives them eight. numba has only process-wide
target features, so `prefer_512_bit_vectors` sets them once, before the first compilation,
unless the user chose them (``NUMBA_CPU_NAME``, ``NUMBA_CPU_FEATURES``, or the opt-out
``SUPPLY_ENV_WIDE_VECTORS=0``). numba's disk cache keys its entries by the features.
"""

from __future__ import annotations

import os

import llvmlite.binding as llvm
from numba.core import config, registry

__all__ = ["prefer_512_bit_vectors", "prefers_512_bit_vectors"]

OPT_OUT = "SUPPLY_ENV_WIDE_VECTORS"
FEATURE = "-prefer-256-bit"


def _setting(name: str) -> str | None:
    """numba's config value ``name`` (its settings are module globals made from the environment)."""
    return getattr(config, name, None)


def _numba_started() -> bool:
    """True once numba's CPU target (and so its target machine) exists in this process."""
    # a cached property: reading it would create it, so look in the instance's dict instead
    return "_toplevel_target_context" in vars(registry.cpu_target)


def prefer_512_bit_vectors() -> bool:
    """Set numba's target features to the host's plus ``-prefer-256-bit`` where that is safe
    (module docstring). Returns whether the setting is now in force."""
    if prefers_512_bit_vectors():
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


def prefers_512_bit_vectors() -> bool:
    """Whether numba's target features in this process end with ``-prefer-256-bit``."""
    chosen = _setting("CPU_FEATURES")
    return chosen is not None and chosen.split(",")[-1] == FEATURE
