"""Scripted policies for the batched env: every copy's actions from one compiled evaluation.

`BatchedQPPolicy`, `BatchedLloydPolicy`, `BatchedStationaryPolicy` and `BatchedRandomPolicy`
live in `supply_env.policies` beside the single policies they share their controllers with;
this module keeps their import path.
"""

from __future__ import annotations

from supply_env.policies import (
    BatchedLloydPolicy,
    BatchedQPPolicy,
    BatchedRandomPolicy,
    BatchedScriptedPolicy,
    BatchedStationaryPolicy,
)

__all__ = [
    "BatchedScriptedPolicy",
    "BatchedQPPolicy",
    "BatchedLloydPolicy",
    "BatchedStationaryPolicy",
    "BatchedRandomPolicy",
]
