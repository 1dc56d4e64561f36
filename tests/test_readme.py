"""README.md as a new user runs it: every command of its fenced blocks in order, then the Quick
start again; its Python snippets; the compile notice of a first run; and `warmup` leaving
nothing to compile.

The commands run verbatim in a copy of the repository (so ``runs/`` and the relative paths are
the copy's), through bash with the venv on the PATH. Two parts of the Quick start are not run
by default: its install steps (``python3 -m venv .venv``, ``.venv/bin/pip install ...``), for
which the copy's ``.venv`` is the venv running this test (``SUPPLY_ENV_README_FRESH=1`` runs
them too, which needs a package index), and ``python -m pytest``, the suite this test is in.

Compiling is observed through numba's own event (``numba:compile``, fired when a function is
compiled, not when it is loaded from the cache), with an empty ``NUMBA_CACHE_DIR``.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
VENV = Path(sys.prefix)
NOTICE = "supply_env: compiling the numba kernels for first use"
FRESH = os.environ.get("SUPPLY_ENV_README_FRESH") == "1"

INSTALL = re.compile(r"^(python3 -m venv \.venv|\.venv/bin/pip install .*)$")
"""The Quick start's install steps (each part of a ``&&`` chain)."""
SELF = ".venv/bin/python -m pytest"
"""The Quick start's test command: the suite this test belongs to."""


def blocks(language: str) -> list[str]:
    """The fenced blocks of README.md in ``language``, in order."""
    return re.findall(rf"^```{language}\n(.*?)^```", README.read_text(), flags=re.S | re.M)


def commands(block: str) -> list[str]:
    """The shell commands of one block: continuation lines joined, comments and blank lines
    left out (no README command has a ``#`` inside quotes)."""
    found = []
    for line in block.replace("\\\n", " ").splitlines():
        command = line.split("#")[0].strip()
        if command:
            found.append(" ".join(command.split()))
    return found


def runnable(command: str) -> str | None:
    """``command`` as the test runs it: without the install steps (unless `FRESH`) and the
    suite's own command; None if nothing is left."""
    parts = [part.strip() for part in command.split("&&")]
    kept = [p for p in parts if p != SELF and (FRESH or not INSTALL.match(p))]
    return " && ".join(kept) or None


def test_the_readme_shows_the_quick_start_first():
    quick = commands(blocks("bash")[0])
    assert quick[0].endswith("&& .venv/bin/supply-env evaluate --episodes 10"), quick[0]
    assert any(p.strip() == SELF for c in quick for p in c.split("&&"))  # what `runnable` leaves out
    for command in quick:  # every other part is an install step or is run
        for part in command.split("&&"):
            part = part.strip()
            assert part == SELF or INSTALL.match(part) or runnable(part) == part


def _copy_of_the_repository(into: Path) -> Path:
    """The tracked tree (what a fresh clone holds), without venvs, caches and outputs."""
    copy = into / "supply_env_clone"
    ignore = shutil.ignore_patterns(
        ".git", ".venv*", "runs", "results", "site", "build", "dist*", "__pycache__", "*.egg-info", ".*cache*"
    )
    shutil.copytree(REPO, copy, ignore=ignore)
    if not FRESH:
        (copy / ".venv").symlink_to(VENV)
    return copy


def _shell_env() -> dict[str, str]:
    env = dict(os.environ, NUMBA_NUM_THREADS=os.environ.get("NUMBA_NUM_THREADS", "1"))
    env["PATH"] = f"{VENV / 'bin'}{os.pathsep}{env['PATH']}"
    env.pop("VIRTUAL_ENV", None)
    return env


@pytest.mark.slow
def test_every_readme_command_runs_in_order_then_the_quick_start_again(tmp_path):
    every = [c for block in blocks("bash") for c in commands(block)]
    quick = commands(blocks("bash")[0])
    assert len(every) >= 8, every
    script = ["set -euo pipefail"]
    for command in [*every, *quick]:
        run = runnable(command)
        if run is not None:
            script += [f"echo {shlex.quote('$ ' + run)} >&2", run]
    copy = _copy_of_the_repository(tmp_path)
    log = tmp_path / "readme_commands.log"  # what a user would read, kept while it runs
    with log.open("w") as out:
        done = subprocess.run(
            ["bash", "-c", "\n".join(script)], cwd=copy, env=_shell_env(), stdout=out, stderr=out, timeout=3600
        )
    output = log.read_text()
    assert done.returncode == 0, output[-4000:]
    ran = [line[2:] for line in output.splitlines() if line.startswith("$ ")]
    assert len(ran) == len(script[1:]) // 2
    assert (copy / "runs" / "eval" / "paper1" / "results.md").is_file()
    assert (copy / "runs" / "eval" / "paper1-2" / "results.md").is_file()  # the second Quick start
    assert "Lower J is better" in (copy / "runs" / "eval" / "paper1-2" / "results.md").read_text()


@pytest.mark.slow
def test_the_readme_python_snippets_run_in_order(tmp_path):
    copy = _copy_of_the_repository(tmp_path)
    snippets = blocks("python")
    assert len(snippets) >= 3
    script = "\n\n".join(snippets)
    # PYTHONSAFEPATH: `python -c` would put the copy's folder first on sys.path and import the
    # copy's sources, whose numba cache is empty (minutes of compiling); a user's snippet runs
    # the installed package, as the README's commands do
    env = _shell_env() | {"PYTHONSAFEPATH": "1"}
    done = subprocess.run(
        [sys.executable, "-c", script], cwd=copy, env=env, capture_output=True, text=True, timeout=900
    )
    assert done.returncode == 0, done.stderr[-4000:]


# --- first run: the notice, and warmup ------------------------------------------------------
PROBE = """
import os, sys
from numba.core import event

class Compiles(event.Listener):
    count = 0
    def on_start(self, ev):
        Compiles.count += 1
        print(f"PROBE compiling {ev.data['dispatcher'].py_func.__qualname__}", file=sys.stderr, flush=True)
        if os.environ.get("PROBE_STOP_AT_FIRST") == "1":
            os._exit(99)  # what was printed before the first compile is all this test looks at
    def on_end(self, ev):
        pass

event.register("numba:compile", Compiles())
from supply_env.cli import main
status = main(sys.argv[1:])
print(f"PROBE compiles {Compiles.count}", file=sys.stderr)
sys.exit(status)
"""


def _probe(tmp_path: Path, cache: Path, argv: list[str], stop_at_first: bool) -> subprocess.CompletedProcess:
    """``supply-env *argv`` in ``tmp_path`` with numba's cache in ``cache``, reporting every compile."""
    probe = tmp_path / "probe.py"
    probe.write_text(PROBE)
    env = _shell_env() | {"NUMBA_CACHE_DIR": str(cache), "PROBE_STOP_AT_FIRST": "1" if stop_at_first else "0"}
    return subprocess.run(
        [sys.executable, str(probe), *argv], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=1800
    )


def test_a_cold_first_run_says_so_first_before_compiling_anything(tmp_path):
    """The Quick start's command with an empty cache: the notice is the first line on stderr, and
    numba's first compile comes after it (the probe stops there, so nothing is compiled)."""
    cold = tmp_path / "numba_cache"
    cold.mkdir()
    done = _probe(tmp_path, cold, ["evaluate", "--episodes", "10"], stop_at_first=True)
    assert done.returncode == 99, done.stderr[-2000:]  # it did reach a compile
    lines = done.stderr.splitlines()
    assert lines[0].startswith(NOTICE) and str(cold) in lines[0], done.stderr[:2000]
    assert done.stderr.count(NOTICE) == 1
    assert done.stderr.index(NOTICE) < done.stderr.index("PROBE compiling")


@pytest.mark.slow
def test_after_warmup_evaluate_compiles_nothing(tmp_path):
    """`supply-env warmup` with an empty cache compiles (and says so); the next `evaluate` with
    its default policies then prints no notice and numba compiles nothing."""
    cache = tmp_path / "numba_cache"
    cache.mkdir()
    warm = _probe(tmp_path, cache, ["warmup"], stop_at_first=False)
    assert warm.returncode == 0, warm.stderr[-2000:]
    assert warm.stderr.splitlines()[0].startswith(NOTICE) and "PROBE compiles 0" not in warm.stderr
    argv = ["evaluate", "--episodes", "1", "--max-cycles", "2", "--progress-bar", "false", "--out-dir", "ev"]
    done = _probe(tmp_path, cache, argv, stop_at_first=False)
    assert done.returncode == 0, done.stderr[-2000:]
    assert NOTICE not in done.stderr and "PROBE compiling" not in done.stderr
    assert "PROBE compiles 0" in done.stderr


def test_the_layout_table_matches_the_folders():
    """docs/development.md's Layout table names every subpackage of supply_env/ and the
    top-level folders, and nothing that is not there."""
    text = (REPO / "docs" / "development.md").read_text()
    table = text[text.index("| path (`supply_env/…`)") : text.index("Old module paths")]
    named = set(re.findall(r"^\| (.*?) \|", table, flags=re.M)[2:])
    folders = {m for cell in named for m in re.findall(r"`([\w.]+/?)`", cell)}
    packages = {p.name + "/" for p in (REPO / "supply_env").iterdir() if (p / "__init__.py").is_file()}
    assert packages <= folders, packages - folders
    for name in folders:
        top = (
            (REPO / name)
            if name.rstrip("/") in ("baselines", "training", "benchmarks", "tests", "examples", "docs")
            else None
        )
        path = top if top is not None else REPO / "supply_env" / name
        assert path.exists(), name
