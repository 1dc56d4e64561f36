"""numba's parallel loops beside torch: the threading layer and the pool size."""

from __future__ import annotations

import os

import numba

__all__ = ["MAX_THREADS", "use_torch_friendly_threading"]

#: Most threads numba's parallel loops may use: its pool size (``NUMBA_NUM_THREADS``).
MAX_THREADS: int = numba.config.NUMBA_NUM_THREADS  # pyright: ignore


def use_torch_friendly_threading() -> str:
    """Run numba's parallel loops on its ``workqueue`` threading layer; returns the layer used.

    With numba's OpenMP layer (its default where available) torch in the same process runs
    many times slower (docs/vector_env.md has the measurement). Call this
    before the first `supply_env.maths.coverage.evaluate_batch` in any process that also uses torch
    (training, TorchRL). It changes nothing when ``NUMBA_THREADING_LAYER`` is set (the user's
    choice wins) or when numba has already started its threads (the layer is then fixed; it is
    returned as is).
    """
    try:
        return str(numba.threading_layer())  # pyright: ignore  (already started: nothing can change it)
    except ValueError:
        pass
    if "NUMBA_THREADING_LAYER" not in os.environ:
        # both: numba's compiler re-reads the environment (config.reload_config) and would
        # otherwise put its default back
        os.environ["NUMBA_THREADING_LAYER"] = "workqueue"
        numba.config.THREADING_LAYER = "workqueue"  # pyright: ignore
    return str(numba.config.THREADING_LAYER)  # pyright: ignore
