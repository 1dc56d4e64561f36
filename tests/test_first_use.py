"""First use: the kernels' cache is where numba keeps it, and a cold cache is announced once."""

from __future__ import annotations

import os
from pathlib import Path

from supply_env.maths._compiled import cache as compiled_cache
from supply_env.maths.coverage import evaluate
from supply_env.maths.warmup import main as warmup
from supply_env.problem import scenarios


def test_cache_location_holds_the_compiled_kernels_after_an_evaluation():
    sc = scenarios.paper(1, seed=0)
    evaluate(sc, sc.positions)
    location = compiled_cache.cache_location()
    assert location is not None and any(location.glob("driver.integrate_items_serially-*.nbi"))
    assert not compiled_cache.is_cold()


def test_the_index_paths_are_numbas_own_without_importing_numba(tmp_path):
    """`cache` computes numba's index file names itself (so the console script can ask before
    numba is imported): they must be the ones numba's dispatchers use, in the source tree and
    under a NUMBA_CACHE_DIR, and the module must not import numba."""
    import subprocess
    import sys

    probe = (
        "import sys\n"
        "from supply_env.maths._compiled import cache\n"
        "light = [cache._index_file(), cache._index_file(parallel=True)]\n"
        "assert 'numba' not in sys.modules, 'cache imported numba'\n"
        "from supply_env.maths._compiled import driver\n"
        "own = [cache.index_path(driver.integrate_items_serially), cache.index_path(driver.integrate_items)]\n"
        "assert light == own, (light, own)\n"
    )
    for cache_dir in (None, str(tmp_path)):
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
        if cache_dir is not None:
            env["NUMBA_CACHE_DIR"] = cache_dir
        done = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr[-2000:]


def test_a_read_only_package_folder_asks_numba_for_the_index(monkeypatch):
    """Where numba would not cache beside the sources, `cache` asks the dispatcher (numba's
    per-user folder) instead of guessing: the same path as the dispatcher's own."""
    from supply_env.maths._compiled import driver

    monkeypatch.setattr(compiled_cache, "_cache_folder", lambda: None)
    assert compiled_cache._index_file() == compiled_cache.index_path(driver.integrate_items_serially)
    assert compiled_cache._index_file(parallel=True) == compiled_cache.index_path(driver.integrate_items)


def test_a_cold_cache_prints_one_line_once(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(compiled_cache, "_index_file", lambda parallel=False: Path(tmp_path) / "missing.nbi")
    compiled_cache.notice_if_cold.cache_clear()
    compiled_cache._announce.cache_clear()
    try:
        assert compiled_cache.is_cold()
        compiled_cache.notice_if_cold()
        compiled_cache.notice_if_cold()
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "compiling the numba kernels" in err and str(tmp_path) in err
    finally:
        compiled_cache.notice_if_cold.cache_clear()
        compiled_cache._announce.cache_clear()


def test_warmup_command_reports_the_cache(capsys):
    assert warmup([]) == 0
    out = capsys.readouterr().out
    assert "numba kernels" in out and str(compiled_cache.cache_location()) in out
    assert not compiled_cache.is_cold() and not compiled_cache.is_cold(parallel=True)  # both drivers compiled


def _fake_dispatcher(index: Path):
    """An object with the attribute path numba's dispatchers keep their cache index under."""
    from types import SimpleNamespace

    return SimpleNamespace(_cache=SimpleNamespace(_cache_file=SimpleNamespace(_index_path=str(index))))


def test_a_cached_caller_older_than_the_kernels_is_dropped(tmp_path):
    """numba keys a cached function by its own file, so the index of a driver dispatcher is
    removed when loops.py is newer (it holds compiled copies of the kernels), kept otherwise."""

    index, source = tmp_path / "caller.nbi", tmp_path / "loops.py"
    index.write_text("index")
    source.write_text("source")
    os.utime(index, (1_000_000, 1_000_000))
    os.utime(source, (2_000_000, 2_000_000))
    assert compiled_cache.drop_if_older_than(_fake_dispatcher(index), source)
    assert not index.exists()
    assert not compiled_cache.drop_if_older_than(_fake_dispatcher(index), source)  # nothing left to drop
    index.write_text("index")  # written after the source: current
    os.utime(index, (3_000_000, 3_000_000))
    assert not compiled_cache.drop_if_older_than(_fake_dispatcher(index), source)
    assert index.exists()
    assert not compiled_cache.drop_if_older_than(object(), source)  # another numba's layout: no-op


def test_warmup_parses_its_flags_as_every_command_does():
    """tyro, as the other commands (`supply_env.utils.flags`): a misspelt flag is one-line
    ConfigError naming it, which the console script reports with exit status 2."""
    import pytest

    from supply_env.cli import main as cli_main
    from supply_env.utils.flags import ConfigError

    with pytest.raises(ConfigError, match=r"unknown flag --bogus .*supply-env warmup --help"):
        warmup(["--bogus"])
    assert cli_main(["warmup", "--bogus"]) == 2
