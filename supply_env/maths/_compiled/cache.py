"""Where numba keeps the compiled kernels, and a one-line notice when it must compile them.

The loops of `supply_env.maths._compiled.kernels` and the engine's driver (`supply_env.maths._compiled.driver`) are
compiled on first use (1-2 min of CPU in all) and cached on disk, by default in ``supply_env/__pycache__``
beside the sources (``_kernels.*.nbi`` / ``*.nbc``);
``NUMBA_CACHE_DIR`` moves the cache, and numba falls back to a per-user directory when the
package folder is read-only. `cache_location` asks numba itself where that is for this
install. `notice_if_cold` prints one line on stderr before the first evaluation of a process
whose cache is missing or older than the sources, so a first run does not look hung;
``supply-env warmup`` compiles ahead of time.
"""

from __future__ import annotations

import sys
from functools import cache
from pathlib import Path

from supply_env.maths._compiled import driver as _batch_kernels
from supply_env.maths._compiled import kernels as _kernels

__all__ = ["cache_location", "drop_if_older_than", "is_cold", "notice_if_cold"]


def _entry_point(parallel: bool):
    """The driver the engine runs: `evaluate_batch`'s parallel one or `evaluate`'s serial one
    (the rest compiles into it)."""
    return _batch_kernels.evaluate_items if parallel else _batch_kernels.evaluate_items_serially


def _sources() -> list[Path]:
    """The files whose change makes numba compile the drivers again."""
    return [Path(_kernels.__file__), Path(_batch_kernels.__file__)]


def _index_path(dispatcher) -> Path:
    """numba's cache index file of one dispatcher (its FunctionCache's own idea of where its cache
    lives; private attributes, absent from numba's type hints). AttributeError on another layout."""
    return Path(dispatcher._cache._cache_file._index_path)


def _index_files(parallel: bool = False) -> list[Path] | None:
    """numba's index file of the driver, or None if numba's layout is not the expected one."""
    try:
        return [_index_path(_entry_point(parallel))]
    except AttributeError:  # another numba version's internals: no notice rather than a wrong one
        return None


def cache_location() -> Path | None:
    """The folder holding the compiled kernels (None if numba's layout is unknown)."""
    files = _index_files()
    return None if files is None else files[0].parent


def is_cold(parallel: bool = False) -> bool:
    """True if the next evaluation will compile: the index file of its driver (``parallel``:
    `evaluate_batch`'s, else `evaluate`'s) is missing or older than ``_kernels.py`` or
    ``_batch_kernels.py`` (numba then recompiles). False when it cannot tell."""
    files = _index_files(parallel)
    if files is None:
        return False
    source = max(f.stat().st_mtime for f in _sources())
    return any(not f.exists() or f.stat().st_mtime < source for f in files)


@cache
def notice_if_cold(parallel: bool = False) -> None:
    """Once per process: say on stderr that the kernels are being compiled, if this driver's are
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

    numba keys a cached function by its own file only. `_batch_kernels`' drivers compile
    `_kernels`' functions into themselves, so after a change to ``_kernels.py`` alone (an edit, a
    ``git pull`` or ``checkout``) its cached copy would still hold the old kernels, and a process
    that then also compiled the new ones crashed ("NRT_adapt_ndarray_to_python: descr is NULL").
    Without its index, numba compiles it afresh and writes a new one. Does nothing when numba's
    layout is not the expected one or the file cannot be removed (a read-only install is never
    edited in place).
    """
    try:
        index = _index_path(dispatcher)
    except AttributeError:
        return False
    try:
        if index.stat().st_mtime >= Path(source).stat().st_mtime:
            return False
        index.unlink()
    except OSError:  # no index yet, or not ours to remove
        return False
    return True


# numba does not see that the drivers hold compiled copies of _kernels' functions: drop their
# cached copies when _kernels.py is newer, before their first call loads them.
for _dispatcher in (
    _batch_kernels.evaluate_items,
    _batch_kernels.evaluate_items_serially,
    _batch_kernels.partition_triangles,
):
    drop_if_older_than(_dispatcher, _kernels.__file__)
