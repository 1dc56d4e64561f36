"""Scripted policies that act on the environments (the QP controller, Lloyd, baselines).

`supply_env.policies.QPPolicy` and the others: the names of `supply_env.policies.scripted`."""

from __future__ import annotations

from supply_env.policies import scripted
from supply_env.policies.scripted import *  # noqa: F403

__all__ = [*scripted.__all__]  # pyright: ignore[reportUnsupportedDunderAll]
