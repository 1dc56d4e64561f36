"""Argument checks shared by every entry point (environments, controllers, simulation, evaluate).

One rule throughout: a value of the wrong *type* raises ``TypeError``, a value of the right type
but outside what is allowed raises ``ValueError``; both name the argument and the value, in one
line.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

__all__ = [
    "is_number",
    "positive_int",
    "optional_positive_number",
    "optional_nonnegative_number",
    "one_of",
    "check_kwargs",
]


def is_number(value: Any) -> bool:
    """A real scalar, bool excluded (``np.isfinite`` on a string raises an anonymous TypeError)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def positive_int(name: str, value: Any, *, allow_none: bool = False, minimum: int = 1) -> int | None:
    """``value`` as an int >= ``minimum`` (or None when ``allow_none``)."""
    if value is None and allow_none:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an int, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value!r}")
    return int(value)


def optional_positive_number(name: str, value: Any) -> float | None:
    """``value`` as a finite float > 0, or None."""
    if value is None:
        return None
    if not is_number(value):
        raise TypeError(f"{name} must be a positive number or None, got {value!r}")
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0 or None, got {value!r}")
    return float(value)


def optional_nonnegative_number(name: str, value: Any) -> float | None:
    """``value`` as a finite float >= 0, or None."""
    if value is None:
        return None
    if not is_number(value):
        raise TypeError(f"{name} must be a number or None, got {value!r}")
    if not (np.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be a finite number >= 0 or None, got {value!r}")
    return float(value)


def one_of(name: str, value: Any, choices: Iterable[str]) -> str:
    """``value`` if it is one of the string ``choices``."""
    choices = tuple(choices)
    if not isinstance(value, str):
        raise TypeError(f"{name} must be one of {choices}, got {value!r}")
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")
    return value


def check_kwargs(kwargs: Mapping[str, Any], allowed: Iterable[str], where: str) -> None:
    """Unknown keyword arguments are an error listing the accepted ones.

    The message starts the way Python's own does ("got an unexpected keyword argument 'x'"):
    libraries match that phrase to retry without an optional keyword (TorchRL's ``GymEnv``
    passes ``frameskip`` and drops it on that error)."""
    allowed = list(allowed)
    unknown = sorted(set(kwargs) - set(allowed))
    if unknown:
        more = f" (and {unknown[1:]})" if len(unknown) > 1 else ""
        raise TypeError(f"{where} got an unexpected keyword argument {unknown[0]!r}{more}; accepted: {allowed}")
