"""The batched names' old home: the one engine is `supply_env.coverage` (`evaluate_batch`).

Kept so that ``from supply_env.batch_coverage import ScenarioBatch, BatchCoverage,
evaluate_batch`` and ``use_torch_friendly_threading`` (now in `supply_env.numba_threading`)
keep working.
"""

from __future__ import annotations

from supply_env.coverage import BatchCoverage, ScenarioBatch, evaluate_batch
from supply_env.numba_threading import use_torch_friendly_threading

__all__ = ["ScenarioBatch", "BatchCoverage", "evaluate_batch", "use_torch_friendly_threading"]
