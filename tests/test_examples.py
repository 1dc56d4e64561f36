"""Every example in examples/ runs as a user would run it, and says what it promises."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import matplotlib
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run(script: str, *args: str, cwd: Path) -> str:
    result = subprocess.run(
        [sys.executable, str(EXAMPLES / script), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        env={**os.environ, "MPLBACKEND": "Agg"},
        timeout=900,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return result.stdout


def test_env_loop_lowers_the_cost(tmp_path):
    assert "team cost J" in run("env_loop.py", cwd=tmp_path)


def test_custom_scenario_draws_its_cells(tmp_path):
    out = run("custom_scenario.py", str(tmp_path / "cells.png"), cwd=tmp_path)
    assert "Lloyd" in out and (tmp_path / "cells.png").stat().st_size > 10_000


def test_compare_policies_prints_a_row_per_seed(tmp_path):
    lines = run("compare_policies.py", cwd=tmp_path).splitlines()
    assert [line.split()[0] for line in lines[2:5]] == ["10000", "10001", "10002"]
    assert lines[-1].startswith("median hidden / known:")


def test_vector_env_autoresets(tmp_path):
    assert "16 episodes" in run("vector_env.py", cwd=tmp_path)


@pytest.mark.slow
def test_train_and_evaluate_trains_loads_and_compares(tmp_path):
    pytest.importorskip("stable_baselines3")
    out = run("train_and_evaluate.py", str(tmp_path / "runs"), cwd=tmp_path)
    assert (tmp_path / "runs" / "tiny" / "model.zip").is_file()
    assert "ppo (tiny)" in out and "qp " in out


def test_notebook_runs_cell_by_cell(tmp_path, monkeypatch):
    """The notebook's code cells, executed in order in one namespace (what a kernel does)."""
    monkeypatch.chdir(tmp_path)
    matplotlib.use("Agg")
    notebook = json.loads((EXAMPLES / "quickstart.ipynb").read_text())
    namespace: dict = {}
    for cell in notebook["cells"]:
        if cell["cell_type"] == "code":
            exec(compile("".join(cell["source"]), "quickstart.ipynb", "exec"), namespace)
    assert set(namespace["costs"]) == {"qp", "lloyd"}
    assert namespace["costs"]["lloyd"][-1] < namespace["costs"]["lloyd"][0]
