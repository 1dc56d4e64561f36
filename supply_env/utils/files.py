"""Files that survive a kill: atomic writes and append-only journals.

A process killed while it writes a file (SIGKILL, out of memory, a full queue on a shared
machine) must leave either the previous complete file or the new complete one, never half
of one. Every result file of the scripts is therefore written to a temporary file in the
same folder and renamed over the target (``os.replace`` is atomic on POSIX and Windows
within one file system). Journals (one JSON or CSV line per finished unit of work) are
appended and flushed line by line; a kill can only cut the last line, which
`complete_lines` drops.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = [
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
    """A temporary path beside ``target``; renamed onto ``target`` when the block succeeds.

    The temporary name ends with the target's suffix (``.boxplot.x1y2.tmp.png``), so
    matplotlib and SB3 write the right format. If the block raises, the temporary file is
    removed and ``target`` is untouched.
    """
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
    if not path.is_file():
        return []
    text = path.read_text()
    lines = text.split("\n")
    return lines[:-1]  # the piece after the last newline is empty or an unfinished line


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
