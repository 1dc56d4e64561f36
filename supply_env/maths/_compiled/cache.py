"""Where numba keeps the compiled loops, and a one-line notice when it must compile them.

The loops and the engine's driver are compiled on first use (1-2 min of CPU) and cached on
disk, in ``__pycache__`` beside the sources, under ``NUMBA_CACHE_DIR`` if set, or in numba's
per-user folder when the package is read-only. ``supply-env warmup`` compiles ahead of time.
"""

from __future__ import annotations

import ast
import hashlib
import os
import sys
from functools import cache
from pathlib import Path

__all__ = ["cache_location", "drop_if_older_than", "index_path", "is_cold", "notice_if_cold"]

# numba-free at import: the console script asks `is_cold` before a command imports anything
# heavy, so the cache paths are computed as numba/core/caching.py does (a test checks them).
_HERE = Path(__file__).parent
_DRIVER = _HERE / "driver.py"
_SOURCES = (_HERE / "loops.py", _DRIVER)


def index_path(dispatcher) -> Path:
    """numba's cache index file of one dispatcher (private attributes of its FunctionCache, absent
    from numba's type hints). AttributeError on another numba's layout."""
    return Path(dispatcher._cache._cache_file._index_path)


def _first_line(function: str) -> int:
    """``co_firstlineno`` of ``driver.<function>`` (its first decorator's line), numba's key for it."""
    for node in ast.parse(_DRIVER.read_text()).body:
        if isinstance(node, ast.FunctionDef) and node.name == function:
            return min([decorator.lineno for decorator in node.decorator_list] + [node.lineno])
    raise LookupError(function)


def _cache_folder() -> Path | None:
    """Where numba caches driver.py's functions: under ``NUMBA_CACHE_DIR`` if set (numba's
    `_UserProvidedCacheLocator`), else ``__pycache__`` beside the sources if writable (its
    `_InTreeCacheLocator`); None where numba would fall back to a per-user folder."""
    source_folder = os.path.dirname(os.path.abspath(_DRIVER))
    custom = os.environ.get("NUMBA_CACHE_DIR")
    if custom:
        digest = hashlib.sha1(source_folder.encode()).hexdigest()
        return Path(custom) / f"{os.path.basename(source_folder)}_{digest}"
    in_tree = Path(source_folder) / "__pycache__"
    writable = os.access(in_tree, os.W_OK) if in_tree.exists() else os.access(source_folder, os.W_OK)
    return in_tree if writable else None


def _index_file(parallel: bool = False) -> Path | None:
    """The index file of the driver the engine runs (``parallel``: `evaluate_batch`'s, else
    `evaluate`'s; the rest compiles into it), or None on another numba's layout."""
    function = "integrate_items" if parallel else "integrate_items_serially"
    folder = _cache_folder()
    if folder is None:  # numba's per-user folder: ask the dispatcher (this imports numba)
        from supply_env.maths._compiled import driver

        try:
            return index_path(getattr(driver, function))
        except AttributeError:
            return None
    version = f"py{sys.version_info[0]}{sys.version_info[1]}{getattr(sys, 'abiflags', '')}"
    return folder / f"driver.{function}-{_first_line(function)}.{version}.nbi"


def cache_location() -> Path | None:
    """The folder holding the compiled loops (None if it cannot be told)."""
    index = _index_file()
    return None if index is None else index.parent


def is_cold(parallel: bool = False) -> bool:
    """True if the next evaluation will compile: the index file of its driver (as `_index_file`)
    is missing or older than ``loops.py`` or ``driver.py``. False when it cannot tell."""
    index = _index_file(parallel)
    if index is None:
        return False
    source = max(path.stat().st_mtime for path in _SOURCES)
    return not index.exists() or index.stat().st_mtime < source


@cache
def notice_if_cold(parallel: bool = False) -> None:
    """Once per process: say on stderr that the loops are being compiled, if this driver's are
    not compiled yet (one line, whichever driver is the first to need it)."""
    if is_cold(parallel):
        _announce()


@cache
def _announce() -> None:
    print(
        f"supply_env: compiling the numba kernels for first use (1-2 min of CPU, once; cache: {cache_location()})",
        file=sys.stderr,
        flush=True,
    )


def drop_if_older_than(dispatcher, source: str | Path) -> bool:
    """Remove ``dispatcher``'s numba cache index if it is older than ``source``; True if removed.

    numba keys a cached function by its own file only, but the drivers compile ``loops.py``'s
    functions into themselves: after a change to ``loops.py`` alone their cached copies would
    still hold the old loops, and a process that then also compiled the new ones crashed
    ("NRT_adapt_ndarray_to_python: descr is NULL"). Without its index, numba compiles afresh.
    Does nothing on another numba's layout or when the file cannot be removed.
    """
    try:
        index = index_path(dispatcher)
    except AttributeError:
        return False
    try:
        if index.stat().st_mtime >= Path(source).stat().st_mtime:
            return False
        index.unlink()
    except OSError:  # no index yet, or not ours to remove
        return False
    return True
