"""Argument checks shared by every entry point (environments, controllers, simulation, evaluate).

One rule throughout: a value of the wrong *type* raises ``TypeError``, a value of the right type
but outside what is allowed raises ``ValueError``; both name the argument and the value, in one
line.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any, Literal, TypeGuard, overload

import numpy as np

__all__ = [
    "is_number",
    "boolean",
    "instance",
    "positive_int",
    "int_choice",
    "seeded_generator",
    "positive_number",
    "optional_positive_number",
    "one_of",
    "planar_points",
    "check_kwargs",
]


def is_number(value: Any) -> bool:
    """A real scalar, bool excluded (``np.isfinite`` on a string raises an anonymous TypeError)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def boolean(name: str, value: Any) -> bool:
    """``value`` as a bool (a Python or numpy bool; 0, 1 and strings are wrong types)."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be a bool, got {value!r}")
    return bool(value)


def instance(
    name: str,
    value: Any,
    kind: type | tuple[type, ...],
    description: str,
    *,
    allow_none: bool = False,
    show_type: bool = False,
) -> Any:
    """``value`` if it is an instance of ``kind`` (or None when ``allow_none``).

    ``description`` says what was expected, e.g. ``"a supply_env.Scenario"``. The message shows
    the value's repr, or its type name with ``show_type`` (for values whose repr is large).
    """
    if value is None and allow_none:
        return None
    if not isinstance(value, kind):
        shown = type(value).__name__ if show_type else repr(value)
        raise TypeError(f"{name} must be {description}, got {shown}")
    return value


def _is_int(value: Any) -> TypeGuard[int | np.integer]:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


@overload
def positive_int(
    name: str, value: Any, *, allow_none: Literal[False] = False, minimum: int = 1, expected: str = "an int"
) -> int: ...
@overload
def positive_int(
    name: str, value: Any, *, allow_none: bool, minimum: int = 1, expected: str = "an int"
) -> int | None: ...
def positive_int(
    name: str, value: Any, *, allow_none: bool = False, minimum: int = 1, expected: str = "an int"
) -> int | None:
    """``value`` as an int >= ``minimum`` (or None when ``allow_none``); ``expected`` names the
    accepted types in the TypeError message."""
    if value is None and allow_none:
        return None
    if not _is_int(value):
        raise TypeError(f"{name} must be {expected}, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value!r}")
    return int(value)


def int_choice(name: str, value: Any, choices: tuple[int, ...], what: str) -> int:
    """``value`` if it is one of the int ``choices`` (``True == 1`` and ``1.0 == 1`` would pass
    ``in choices``); ``what`` says where the choices come from, e.g. ``"Table I"``."""
    listed = " or ".join(str(c) for c in choices)
    if not _is_int(value):
        raise TypeError(f"{name} must be the int {listed} ({what}), got {value!r}")
    if value not in choices:
        raise ValueError(f"{name} must be {listed} ({what}), got {value!r}")
    return int(value)


def seeded_generator(name: str, seed: Any) -> np.random.Generator:
    """``np.random.default_rng(seed)`` for an int >= 0, a SeedSequence, a Generator (returned
    as is) or anything else numpy accepts; a wrong type is a TypeError, a negative int a
    ValueError (numpy's own messages name neither the argument nor the value)."""
    if isinstance(seed, (bool, np.bool_, float, str, bytes)) or seed is None:
        raise TypeError(f"{name} must be an int, SeedSequence or Generator, got {seed!r}")
    if _is_int(seed) and seed < 0:
        raise ValueError(f"{name} must be >= 0, got {seed!r}")
    try:
        return np.random.default_rng(seed)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be an int, SeedSequence or Generator, got {seed!r}") from exc


def positive_number(name: str, value: Any) -> float:
    """``value`` as a finite float > 0 (anything ``float()`` accepts except bools and strings)."""
    if isinstance(value, (bool, np.bool_, str, bytes)):  # float(True) == 1.0, float("1") == 1.0
        raise TypeError(f"{name} must be a positive number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a positive number, got {value!r}") from exc
    if not np.isfinite(x) or x <= 0.0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return x


def optional_positive_number(name: str, value: Any, *, or_zero: bool = False) -> float | None:
    """``value`` as a finite float > 0 (>= 0 with ``or_zero``), or None."""
    if value is None:
        return None
    if not is_number(value):
        raise TypeError(f"{name} must be a {'' if or_zero else 'positive '}number or None, got {value!r}")
    if not (np.isfinite(value) and (value >= 0 if or_zero else value > 0)):
        raise ValueError(f"{name} must be a finite number {'>=' if or_zero else '>'} 0 or None, got {value!r}")
    return float(value)


def one_of(name: str, value: Any, choices: Iterable[str]) -> str:
    """``value`` if it is one of the string ``choices``."""
    choices = tuple(choices)
    if not isinstance(value, str):
        raise TypeError(f"{name} must be one of {choices}, got {value!r}")
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")
    return value


def planar_points(name: str, value: Any, n: int) -> np.ndarray:
    """``value`` as a finite float64 array of shape (n, 2) (robot positions or velocities)."""
    if np.iscomplexobj(value):  # float64 conversion would drop the imaginary part
        raise TypeError(f"{name} must be a real array of shape ({n}, 2), got {value!r}")
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:  # numpy's message names neither argument nor value
        raise TypeError(f"{name} must be a numeric array of shape ({n}, 2), got {value!r}") from exc
    if array.shape != (n, 2):
        raise ValueError(f"{name} must have shape ({n}, 2), got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        k = int(np.argwhere(~np.isfinite(array))[0, 0])
        raise ValueError(f"{name}[{k}] must be finite, got {array[k].tolist()}")
    return array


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
