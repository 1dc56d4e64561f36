"""Files that survive a kill (atomic writes, append-only journals) and bounded reads of input.

A process killed while it writes a file (SIGKILL, out of memory, a full queue on a shared
machine) must leave either the previous complete file or the new complete one, never half of
one: result files are written beside the target and renamed over it (`atomic_path`), journals
are appended line by line (`complete_lines` drops a cut last line).

Input documents (scenario files, hyperparameter YAML, model metadata, ``--env-kwargs`` JSON)
may come from someone else, so `load_yaml_bounded` / `load_json_bounded` read them within
limits that hold before anything large is built (``yaml.safe_load`` is safe against code, not
against a few hundred bytes of nested aliases that expand to gigabytes). Each refusal is a
one-line `InputLimitError` (a ``ValueError``) naming the file and the limit.
"""

from __future__ import annotations

import contextlib
import functools
import gc
import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = [
    "InputLimitError",
    "MAX_INPUT_BYTES",
    "MAX_INPUT_DEPTH",
    "MAX_INPUT_NODES",
    "load_json_bounded",
    "load_yaml_bounded",
    "loads_json_bounded",
    "loads_yaml_bounded",
    "read_text_bounded",
    "yaml_module",
    "atomic_path",
    "atomic_write_text",
    "atomic_write_bytes",
    "complete_lines",
    "remove_temporaries",
    "remove_tree",
]

TEMP_MARK = ".tmp"
"""Temporary files are ``.<stem>.<random>.tmp<suffix>`` beside the target (hidden, and the
target's suffix kept last so libraries that choose a format by suffix still see it)."""


@contextlib.contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """A temporary path beside ``target`` (named as `TEMP_MARK` says), renamed onto ``target`` when
    the block succeeds; if the block raises, the temporary file is removed and ``target`` is untouched."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=TEMP_MARK + target.suffix, dir=target.parent)
    os.close(fd)
    tmp = Path(name)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it 0600; a result file is as open() makes one
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def _umask() -> int:
    """The process's umask (read by setting it and putting it back at once)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_bytes(target: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``target`` atomically; returns ``target``."""
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)
    return Path(target)


def atomic_write_text(target: str | Path, text: str) -> Path:
    """Write ``text`` to ``target`` atomically; returns ``target``."""
    return atomic_write_bytes(target, text.encode())


def complete_lines(path: str | Path) -> list[str]:
    """The lines of a journal that were written completely (newline-terminated), without the
    newline; an unfinished last line (the process was killed while writing it) is dropped.
    A missing file has no lines."""
    path = Path(path)
    return path.read_text().split("\n")[:-1] if path.is_file() else []


def remove_temporaries(folder: str | Path) -> None:
    """Delete the temporary files a killed `atomic_path` left in ``folder`` (not recursive)."""
    folder = Path(folder)
    if folder.is_dir():
        for leftover in folder.glob(f".*{TEMP_MARK}*"):
            leftover.unlink(missing_ok=True)


def remove_tree(path: str | Path) -> None:
    """Delete a file or folder if it exists."""
    path = Path(path)
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


# --------------------------------------------------------------------------------------------
# bounded reads of input documents
# --------------------------------------------------------------------------------------------
MAX_INPUT_BYTES = 1 << 20
"""Largest input document read (1 MiB): a scenario with a thousand robots and demands is
under 100 kB, the project's hyperparameter and metadata files under 10 kB."""

MAX_INPUT_DEPTH = 32
"""Deepest nesting of lists and mappings in an input document (a scenario file needs 3)."""

MAX_INPUT_NODES = 50_000
"""Most scalars, lists and mappings in one input document. A scenario file of N robots with K
resource types holds about N (K + 4) nodes, so `supply_env.problem.scenario.MAX_ROBOTS` (4096)
robots fit with up to 8 types. At the limit, PyYAML's libyaml parser (in its wheels) reads a
document in well under a second (docs/reliability.md, ``benchmarks/bench_input_files.py``);
its pure-Python parser, where libyaml is missing, takes a few seconds."""


class InputLimitError(ValueError):
    """An input document broke a limit of `load_yaml_bounded` / `load_json_bounded`, or is not
    valid YAML or JSON. The message is one line naming the source and the limit."""


def read_text_bounded(path: str | os.PathLike, *, max_bytes: int = MAX_INPUT_BYTES, what: str = "file") -> str:
    """The text of ``path``, refused before reading when it is larger than ``max_bytes``.

    Reads at most ``max_bytes + 1`` bytes, so a file that grows (or a FIFO) cannot get past the
    limit either. Raises `FileNotFoundError` naming ``what`` and the path if it does not exist.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} {str(path)!r} does not exist")
    size = path.stat().st_size
    if size > max_bytes:
        raise InputLimitError(f"{path}: {what} is {size} bytes, more than the limit of {max_bytes} bytes")
    with path.open("rb") as handle:
        data = handle.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise InputLimitError(f"{path}: {what} is more than the limit of {max_bytes} bytes")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise InputLimitError(f"{path}: {what} is not UTF-8 text ({error.reason} at byte {error.start})") from error


def yaml_module():
    """PyYAML, or an ImportError that says how to install it."""
    try:
        import yaml  # optional: the dev and train extras install it
    except ImportError as error:  # pragma: no cover - depends on the installation
        raise ImportError("YAML files need PyYAML: pip install pyyaml (or use a .json file)") from error
    return yaml


# YAML 1.2's float (core schema): digits with an optional point and an optional exponent, so
# `3e-1` and `1e6` are numbers; YAML 1.1 wants a point in the mantissa and a sign in the exponent
_YAML12_FLOAT = re.compile(
    r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""",
    re.X,
)


@functools.cache
def _bounded_loader():
    """PyYAML's safe loader (libyaml's where PyYAML has it) with YAML 1.2's float resolver."""
    yaml = yaml_module()

    base: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

    class BoundedLoader(base):
        pass

    # the float resolver of YAML 1.2 in place of 1.1's (resolvers are per class: a copy)
    BoundedLoader.yaml_implicit_resolvers = {
        key: [(tag, regexp) for tag, regexp in resolvers if tag != "tag:yaml.org,2002:float"]
        for key, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
    }
    BoundedLoader.add_implicit_resolver("tag:yaml.org,2002:float", _YAML12_FLOAT, list("-+0123456789."))
    return BoundedLoader


def _check_events(loader) -> None:
    """Refuse a document's aliases, depth and node count from its parser's events, before any
    node is composed: an alias bomb is a few hundred bytes of events, however far it expands."""
    from yaml.events import AliasEvent, CollectionEndEvent, CollectionStartEvent, ScalarEvent

    depth = nodes = 0
    while loader.check_event():
        event = loader.get_event()
        if isinstance(event, AliasEvent):
            raise InputLimitError(f"YAML aliases (*name) are not accepted (line {event.start_mark.line + 1})")
        if isinstance(event, (ScalarEvent, CollectionStartEvent)):
            nodes += 1
            if nodes > MAX_INPUT_NODES:
                raise InputLimitError(f"more than the limit of {MAX_INPUT_NODES} YAML nodes")
        if isinstance(event, CollectionStartEvent):
            depth += 1
            if depth > MAX_INPUT_DEPTH:
                line = event.start_mark.line + 1
                raise InputLimitError(f"nested deeper than the limit of {MAX_INPUT_DEPTH} (line {line})")
        elif isinstance(event, CollectionEndEvent):
            depth -= 1


@contextlib.contextmanager
def _gc_paused() -> Iterator[None]:
    """Python's cyclic garbage collector off inside the block (and back on if it was on)."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def loads_yaml_bounded(text: str, source: str = "<string>", *, max_bytes: int = MAX_INPUT_BYTES) -> Any:
    """``yaml.safe_load(text)`` within the module's limits (size, no aliases, depth, node count),
    numbers resolved as YAML 1.2 does (``3e-1`` is 0.3; PyYAML's YAML 1.1 reads it as a string).
    Errors are one-line `InputLimitError`s prefixed by ``source``."""
    if len(text) > max_bytes:
        raise InputLimitError(f"{source}: {len(text)} characters, more than the limit of {max_bytes}")
    yaml = yaml_module()
    loader_class = _bounded_loader()
    try:
        checker = loader_class(text)  # (its reader already refuses control characters)
        try:
            _check_events(checker)  # the limits first, on the events: no node exists yet
        finally:
            checker.dispose()
        loader = loader_class(text)
        try:
            # without the pause, the collector's rescans of the growing document about
            # double the time of a document at the value limit (docs/reliability.md)
            with _gc_paused():
                return loader.get_single_data()
        finally:
            loader.dispose()
    except InputLimitError as error:
        raise InputLimitError(f"{source}: {error}") from None
    except yaml.YAMLError as error:
        raise InputLimitError(f"{source}: not valid YAML: {' '.join(str(error).split())}") from None
    except RecursionError:  # pragma: no cover - the depth limit comes first
        raise InputLimitError(f"{source}: nested too deeply") from None


def _json_depth_ok(text: str, max_depth: int) -> bool:
    """Whether the brackets of a JSON text (outside strings) nest at most ``max_depth`` deep."""
    depth = 0
    for match in re.finditer(r'"(?:[^"\\]|\\.)*"|[\[\]{}]', text):
        token = match.group()
        if token in "[{":
            depth += 1
            if depth > max_depth:
                return False
        elif token in "]}":
            depth -= 1
    return True


def loads_json_bounded(text: str, source: str = "<string>", *, max_bytes: int = MAX_INPUT_BYTES) -> Any:
    """``json.loads(text)`` within the module's limits (size, depth, node count); errors are
    one-line `InputLimitError`s prefixed by ``source`` that say where the JSON broke."""
    if len(text) > max_bytes:
        raise InputLimitError(f"{source}: {len(text)} characters, more than the limit of {max_bytes}")
    if not _json_depth_ok(text, MAX_INPUT_DEPTH):
        raise InputLimitError(f"{source}: nested deeper than the limit of {MAX_INPUT_DEPTH}")
    nodes = 0

    def count(value):
        nonlocal nodes
        nodes += 1
        if nodes > MAX_INPUT_NODES:
            raise InputLimitError(f"{source}: more than the limit of {MAX_INPUT_NODES} JSON values")
        return value

    def count_container(pairs):
        count(None)
        return dict(pairs)

    try:
        return json.loads(
            text,
            object_pairs_hook=count_container,
            parse_float=lambda x: count(float(x)),
            parse_int=lambda x: count(int(x)),
            parse_constant=lambda x: count(float(x)),
        )
    except json.JSONDecodeError as error:
        raise InputLimitError(f"{source}: not valid JSON: {error}") from None
    except RecursionError:  # pragma: no cover - the depth check comes first
        raise InputLimitError(f"{source}: nested too deeply") from None
    except ValueError as error:  # e.g. an integer literal longer than Python's digit limit
        if isinstance(error, InputLimitError):
            raise
        raise InputLimitError(f"{source}: not valid JSON: {error}") from None


def load_yaml_bounded(path: str | os.PathLike, *, max_bytes: int = MAX_INPUT_BYTES, what: str = "YAML file") -> Any:
    """The data of a YAML file, read with `read_text_bounded` and `loads_yaml_bounded`."""
    return loads_yaml_bounded(read_text_bounded(path, max_bytes=max_bytes, what=what), str(path), max_bytes=max_bytes)


def load_json_bounded(path: str | os.PathLike, *, max_bytes: int = MAX_INPUT_BYTES, what: str = "JSON file") -> Any:
    """The data of a JSON file, read with `read_text_bounded` and `loads_json_bounded`."""
    return loads_json_bounded(read_text_bounded(path, max_bytes=max_bytes, what=what), str(path), max_bytes=max_bytes)
