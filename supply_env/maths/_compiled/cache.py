"""Where numba keeps the compiled loops, and a one-line notice when it must compile them.

The loops of `supply_env.maths._compiled.loops` and the engine's driver (`supply_env.maths._compiled.driver`)
are compiled on first use (1-2 min of CPU in all) and cached on disk, by default in ``__pycache__``
beside the sources;
``NUMBA_CACHE_DIR`` moves the cache, and numba falls back to a per-user directory when the
package folder is read-only. `notice_if_cold` prints one line on stderr before the first
evaluation of a process whose cache is missing or older than the sources, so a first run does
not look hung; ``supply-env warmup`` compiles ahead of time.
"""

from __future__ import annotations

import sys
from functools import cache
from pathlib import Path

from supply_env.maths._compiled import driver, loops

__all__ = ["cache_location", "drop_if_older_than", "is_cold", "notice_if_cold"]


def _index_path(dispatcher) -> Path:
    """numba's cache index file of one dispatcher (private attributes of its FunctionCache, absent
    from numba's type hints). AttributeError on another numba's layout."""
    return Path(dispatcher._cache._cache_file._index_path)


def _index_files(parallel: bool = False) -> list[Path] | None:
    """The index file of the driver the engine runs (``parallel``: `evaluate_batch`'s, else
    `evaluate`'s; the rest compiles into it), or None on another numba's layout."""
    try:
        return [_index_path(driver.integrate_items if parallel else driver.integrate_items_serially)]
    except AttributeError:  # no notice rather than a wrong one
        return None


def cache_location() -> Path | None:
    """The folder holding the compiled loops (None if numba's layout is unknown)."""
    files = _index_files()
    return None if files is None else files[0].parent


def is_cold(parallel: bool = False) -> bool:
    """True if the next evaluation will compile: the index file of its driver (as `_index_files`)
    is missing or older than ``loops.py`` or ``driver.py``. False when it cannot tell."""
    files = _index_files(parallel)
    if files is None:
        return False
    source = max(Path(path).stat().st_mtime for path in (loops.__file__, driver.__file__))
    return any(not f.exists() or f.stat().st_mtime < source for f in files)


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


# before the drivers' first call loads their cached copies
for _dispatcher in (driver.integrate_items, driver.integrate_items_serially, driver.partition_triangles):
    drop_if_older_than(_dispatcher, loops.__file__)
