"""The held-out table's selection rule and paired win rate (training/held_out.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from supply_env.utils.flags import ConfigError  # noqa: E402
from training.evaluate import paired_win_rate  # noqa: E402
from training.held_out import _scenario_specs, best_checkpoint, main  # noqa: E402


def _run(tmp_path: Path, rows: list[tuple[int, float]], checkpoints: list[int], final: bool = True) -> Path:
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    lines = ["timesteps,final_J_median,mean_J_median"] + [f"{t},{j},{j}" for t, j in rows]
    (run / "eval.csv").write_text("\n".join(lines) + "\n")
    for t in checkpoints:
        (run / "checkpoints" / f"ppo_{t}.zip").write_bytes(b"")
    if final:
        (run / "model.zip").write_bytes(b"")
    return run


def test_the_lowest_validation_cost_after_training_started_is_selected(tmp_path):
    # timesteps 0 (before training) has the lowest cost but is never a candidate
    run = _run(tmp_path, [(0, 1e-9), (100, 3.0), (200, 1.0), (300, 2.0)], [100, 200, 300])
    assert best_checkpoint(run) == (200, run / "checkpoints" / "ppo_200.zip")


def test_a_tie_goes_to_the_later_checkpoint_and_the_end_to_model_zip(tmp_path):
    run = _run(tmp_path, [(0, 5.0), (100, 1.0), (200, 2.0), (250, 1.0)], [100, 200])
    assert best_checkpoint(run) == (250, run / "model.zip")  # the final evaluation has no checkpoint


def test_a_run_without_the_selected_model_or_evaluations_is_refused(tmp_path):
    run = _run(tmp_path, [(0, 5.0), (100, 1.0), (200, 2.0)], [200])
    with pytest.raises(ConfigError, match=r"no model for its best evaluation, at 100 timesteps"):
        best_checkpoint(run)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ConfigError, match=r"has no readable eval.csv"):
        best_checkpoint(empty)


def test_paired_win_rate_counts_ties_half():
    model, other = np.array([1.0, 2.0, 3.0, 4.0]), np.array([2.0, 2.0, 1.0, 5.0])
    assert paired_win_rate(model, other) == pytest.approx((1 + 0.5 + 0 + 1) / 4)


def test_scenario_specs_and_the_command_line_errors(tmp_path, capsys):
    assert _scenario_specs(["paper1:50", "mixed-n64:20"]) == [("paper1", 50), ("mixed-n64", 20)]
    with pytest.raises(ConfigError, match=r"expected name:episodes .*got 'paper1'"):
        _scenario_specs(["paper1"])
    assert main(["--out-dir", str(tmp_path)]) == 2
    assert "give at least one training run folder" in capsys.readouterr().err


def test_the_ratio_interval_is_paired_and_covers_the_ratio():
    from training.held_out import ratio_interval

    rng = np.random.default_rng(3)
    lloyd = np.exp(rng.normal(0.0, 1.0, 50))  # final costs spread over e^+-2, as held-out episodes
    # A model at exactly 0.9x Lloyd on every episode: every resample's ratio is 0.9, up to the
    # rounding of one product and one division.
    low, high = ratio_interval({"lloyd": lloyd, "a": 0.9 * lloyd}, ["a"])
    assert 0.9 - 1e-15 <= low <= high <= 0.9 + 1e-15
    # Unpaired noise of 20 % per episode: the interval widens, and holds the point estimate.
    noisy = 0.9 * lloyd * np.exp(rng.normal(0.0, 0.2, 50))
    low, high = ratio_interval({"lloyd": lloyd, "a": noisy, "b": 0.9 * lloyd}, ["a", "b"])
    point = (np.median(noisy) + np.median(0.9 * lloyd)) / 2.0 / np.median(lloyd)
    assert low < point < high and high - low > 0.02


def test_the_table_and_figure_carry_the_interval(tmp_path):
    pytest.importorskip("matplotlib")
    from training.held_out import plot, summarise, write_table

    rng = np.random.default_rng(4)
    lloyd = np.exp(rng.normal(0.0, 1.0, 20))
    costs = {"lloyd": lloyd, "qp": 3.0 * lloyd, "qp-hidden": 4.0 * lloyd, "m": 0.8 * lloyd}
    rows = {"paper1": summarise(costs, ["m"])}
    low, high = rows["paper1"]["model_over_lloyd_interval"]
    assert abs(low - 0.8) < 1e-15 and abs(high - 0.8) < 1e-15  # 0.8x on every episode
    table = write_table(tmp_path, rows, [("run_s0", 100, tmp_path / "m.zip")]).read_text()
    assert "| 90 % interval, episodes |" in table and "| 0.8-0.8 |" in table
    assert plot(tmp_path, rows, ["run_s0"]).stat().st_size > 10_000
