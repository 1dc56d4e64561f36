"""Command-line flags from dataclasses (tyro), with one-line errors: every ``supply-env`` command.

`parse` reads a command's options dataclass with `tyro.cli`: each field is a flag
(``--total-timesteps`` or ``--total_timesteps``) whose ``--help`` text is the docstring under the
field. Beyond tyro's own types: `Flag`, `JsonDict`, `optional_value`; ``none`` / ``null`` in any
case is None for every optional field. Bad input raises a one-line `ConfigError` (with tyro's
suggestion for a misspelt flag) in place of tyro's box and exit, so the console script reports
every error the same way (`supply_env.cli`).
"""

from __future__ import annotations

import contextlib
import difflib
import io
import json
import os
import re
from collections.abc import Sequence
from typing import Annotated, Any, TypeVar

import tyro
from tyro.constructors import ConstructorRegistry, PrimitiveConstructorSpec, PrimitiveTypeInfo

from supply_env.utils.files import InputLimitError, loads_json_bounded

__all__ = ["ConfigError", "Flag", "JsonDict", "optional_value", "parse", "NONE_WORDS"]

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""


NONE_WORDS = ("none", "null")
"""Words (any case) that give None to an optional field."""

_TRUE = ("true", "yes", "1")
_FALSE = ("false", "no", "0")


def _bool_from(args: list[str]) -> bool:
    if not args:  # the flag alone
        return True
    word = args[0].lower()
    if word in _TRUE + _FALSE:
        return word in _TRUE
    raise ValueError(f"expected true or false, got {args[0]!r}")


Flag = Annotated[
    bool,
    tyro.conf.FlagConversionOff,  # one flag that takes an optional value, not a --x/--no-x pair
    PrimitiveConstructorSpec(
        nargs=(0, 1),
        metavar="[BOOL]",
        instance_from_str=_bool_from,
        is_instance=lambda value: isinstance(value, bool),
        str_from_instance=lambda value: ["true" if value else "false"],
    ),
]
"""A bool flag: alone it means true; ``--flag false`` / ``--flag true`` (or yes/no, 1/0) set it either way."""


def _json_object(args: list[str]) -> dict:
    text = args[0]
    try:  # bounded like every input document (size, depth, values); the error says where it broke
        value = loads_json_bounded(text, "JSON")
    except InputLimitError as error:
        raise ValueError(f"{str(error).removeprefix('JSON: ')} in {text[:200]!r}") from None
    if not isinstance(value, dict):
        raise ValueError(f"must be a JSON object {{...}}, got {text!r}")
    return value


JsonDict = Annotated[
    dict,
    PrimitiveConstructorSpec(
        nargs=1,
        metavar="JSON",
        instance_from_str=_json_object,
        is_instance=lambda value: isinstance(value, dict),
        str_from_instance=lambda value: [json.dumps(value)],
    ),
]
"""A mapping given as one JSON object on the command line (``--env-kwargs '{"tau": 16}'``); a
broken JSON is reported with the line and column where it broke."""


def optional_value(alone: str) -> PrimitiveConstructorSpec:
    """The constructor of a ``str | None`` flag that may be given without a value, meaning
    ``alone`` (use as ``Annotated[str | None, optional_value("auto")]``)."""

    def from_args(args: list[str]) -> str | None:
        if not args:
            return alone
        return None if args[0].lower() in NONE_WORDS else args[0]

    return PrimitiveConstructorSpec(
        nargs=(0, 1),
        metavar=f"[{alone.upper()}|VALUE]",
        instance_from_str=from_args,
        is_instance=lambda value: value is None or isinstance(value, str),
        str_from_instance=lambda value: ["none" if value is None else value],
    )


_REGISTRY = ConstructorRegistry()


@_REGISTRY.primitive_rule
def _none_in_any_case(type_info: PrimitiveTypeInfo) -> PrimitiveConstructorSpec | None:
    """None of an optional field from ``none``, ``None`` or ``null`` (tyro takes only ``None``)."""
    if type_info.type is not type(None):
        return None

    def from_args(args: list[str]) -> None:
        if args[0].lower() not in NONE_WORDS:
            raise ValueError(f"expected none, got {args[0]!r}")

    return PrimitiveConstructorSpec(
        nargs=1,
        metavar="none",
        instance_from_str=from_args,
        is_instance=lambda value: value is None,
        str_from_instance=lambda value: ["none"],
    )


def parse(
    cls: type[T],
    argv: Sequence[str],
    *,
    prog: str,
    description: str | None = None,
    default: T | None = None,
    source: str | None = None,
) -> T:
    """``cls`` from the flags in ``argv`` over ``default`` (the dataclass defaults if None).

    ``-h`` / ``--help`` prints the help (with the defaults of ``default``) and exits 0. Bad
    input raises `ConfigError` with one line: ``--seed: invalid literal for int() ...`` and
    the command's ``--help`` hint, or, when ``source`` names where the values came from (a
    YAML file), ``source: seed: ...``.
    """
    argv = list(argv)
    kwargs: dict[str, Any] = {"prog": prog, "description": description, "args": argv, "registry": _REGISTRY}
    if default is not None:
        kwargs["default"] = default
    if source is None and any(arg in ("-h", "--help") for arg in argv):
        return tyro.cli(cls, **kwargs)
    captured = io.StringIO()
    columns = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100000"  # tyro wraps its messages at the terminal's width: keep each row whole
    try:
        with contextlib.redirect_stdout(captured), contextlib.redirect_stderr(captured):
            return tyro.cli(cls, **kwargs)
    except SystemExit as exit_:
        if exit_.code in (0, None):
            print(captured.getvalue(), end="")
            raise
        message = _one_line(captured.getvalue())
        if source is not None:
            message = re.sub(r"--([\w-]+)", lambda m: m.group(1).replace("-", "_"), message)
            raise ConfigError(f"{source}: {message}") from None
        raise ConfigError(f"{message} (see '{prog} --help')") from None
    finally:
        if columns is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = columns


def _likeness(option: str, unknown: list[str]) -> float:
    return max((difflib.SequenceMatcher(a=word, b=option).ratio() for word in unknown), default=0.0)


_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_RULE = re.compile(r"^[-─━]{3,}$")


def _one_line(text: str) -> str:
    """tyro's error box as one line: its message, and the flags it suggests for a misspelt one.

    The box is a title, then sections between rules: the message, optionally "Perhaps you meant:"
    with the closest flags, the argument's help, and a pointer to ``--help``."""
    rows = [_ANSI.sub("", row).strip(" |│╭╮╰╯") for row in text.splitlines()]
    sections: list[list[str]] = [[]]
    for row in rows:
        if _RULE.match(row):
            sections.append([])
        elif row:
            sections[-1].append(row)
    if len(sections) < 2 or not sections[1]:  # not the box we know: everything it said
        return " ".join(" ".join(rows).split()) or "invalid command line"
    message = " ".join(sections[1])
    message = re.sub(r"^Error parsing (--[\w-]+):", r"\1:", message)
    unknown: list[str] = []
    unrecognized = re.match(r"^Unrecognized options: (.*)$", message)
    if unrecognized:
        words = unrecognized.group(1).split(", ")
        unknown = [word for word in words if word.startswith("-")]
        message = f"unknown flag {', '.join(unknown)}" if unknown else f"unexpected argument {', '.join(words)}"
    suggestions: list[str] = []
    for section in sections[2:]:
        if section and section[0].startswith(("Perhaps you meant", "Arguments similar to")):
            for row in section[1:]:  # "--total-timesteps INT", or a pair "--progress, --no-progress"
                options = re.findall(r"(?<![\w-])--[\w.-]+", row) if row.startswith("--") else []
                if options:
                    suggestions.append(max(options, key=lambda option: _likeness(option, unknown)))
    if suggestions:
        message += f"; did you mean {' or '.join(dict.fromkeys(suggestions))}?"
    return message
