"""The reproduction script: a smoke run on tiny settings, its numbers, and its helpers."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from supply_env.baselines import reproduce
from supply_env.baselines.experiments import (
    TrialSpec,
    bootstrap_intervals,
    build_scenario,
    compare_to_lloyd,
    hardware_claim,
    paired_summary,
    run_trial,
)

from supply_env import cli
from supply_env.control.controllers import LloydController, QPController
from supply_env.control.simulation import Trajectory, pairwise_min_distance, simulate
from supply_env.problem import scenarios

TINY = [
    "--trials",
    "2",
    "--steps",
    "4",
    "--hardware-steps",
    "3",
    "--safety-trials",
    "1",
    "--tau",
    "16",
    "--workers",
    "1",
    "--no-progress",
]


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    status = cli.main(["reproduce", *TINY, "--out", str(out)])
    return out, status


def test_smoke_run_writes_every_output(smoke):
    out, status = smoke
    assert status == 0
    for name in (
        "fig2_trials.csv",
        "fig2_boxplot.png",
        "fig3_scenario1.png",
        "fig3_scenario2.png",
        "hardware_experiment1.png",
        "hardware_experiment2.png",
        "hardware_claim.json",
        "safety_trials.csv",
        "summary.md",
        "summary.json",
        "config.json",
        "command.txt",
    ):
        assert (out / name).stat().st_size > 0, name
    assert "supply-env reproduce --trials 2" in (out / "command.txt").read_text()


def test_csv_holds_the_simulated_numbers(smoke):
    out, _ = smoke
    with (out / "fig2_trials.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 2 * 3 * 2  # scenarios x (QP known, QP hidden, Lloyd known) x trials
    assert {(int(r["scenario"]), r["controller"], r["capacity"], int(r["trial"])) for r in rows} == {
        (s, ctrl, c, t)
        for s in (1, 2)
        for ctrl, c in (("qp", "known"), ("qp", "hidden"), ("lloyd", "known"))
        for t in (0, 1)
    }
    lloyd = next(r for r in rows if r["scenario"] == "1" and r["controller"] == "lloyd" and r["trial"] == "1")
    direct_lloyd = simulate(scenarios.paper(1, seed=1), LloydController(tau=16.0), 4, tau=16.0)
    assert float(lloyd["final_cost"]) == pytest.approx(direct_lloyd.final_cost, rel=1e-12)
    rows = [r for r in rows if r["controller"] == "qp"]
    row = next(r for r in rows if r["scenario"] == "2" and r["capacity"] == "hidden" and r["trial"] == "1")
    # the script computes what it says: the same trial simulated directly
    sc = scenarios.paper(2, seed=1)
    direct = simulate(sc, QPController(hidden_capacity=True, tau=16.0), 4, tau=16.0)
    assert float(row["final_cost"]) == pytest.approx(direct.final_cost, rel=1e-12)
    assert float(row["initial_cost"]) == pytest.approx(direct.total_cost[0], rel=1e-12)


def test_summary_matches_csv(smoke):
    out, _ = smoke
    with (out / "fig2_trials.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    summary = json.loads((out / "summary.json").read_text())
    rows = [r for r in rows if r["controller"] == "qp"]
    for sc in (1, 2):
        final = {(r["capacity"], r["trial"]): float(r["final_cost"]) for r in rows if r["scenario"] == str(sc)}
        known = np.array([final["known", t] for t in ("0", "1")])
        hidden = np.array([final["hidden", t] for t in ("0", "1")])
        entry = summary["fig2"]["summary"][f"scenario{sc}"]
        assert entry["known_wins"] == pytest.approx(np.mean(known < hidden))
        assert entry["known"]["median"] == pytest.approx(np.median(known))
        assert entry["hidden"]["median"] == pytest.approx(np.median(hidden))
        low, high = entry["ci"]["known_median"]
        assert low <= entry["known"]["median"] <= high
    assert summary["fig2"]["simulations"] == 12
    # QP cbrt, QP linear alpha, Lloyd in each of the two experiments
    assert [c["controller"] for c in summary["hardware"]["claims"]] == ["qp_cbrt", "qp_linear", "lloyd"] * 2
    safety = summary["safety"]["summary"]["scenario1"]["known"]
    assert safety["trials"] == 1 and safety["min_distance_on"] > 0


def test_tau_part_reports_accuracy_and_sensitivity(tmp_path):
    status = reproduce.main(
        [
            "--parts",
            "tau",
            "--steps",
            "2",
            "--tau-trials",
            "1",
            "--tau-candidates",
            "24",
            "--workers",
            "1",
            "--no-progress",
            "--out",
            str(tmp_path),
        ]
    )
    assert status == 0
    report = json.loads((tmp_path / "summary.json").read_text())["tau"]
    default, coarse = report["accuracy"]
    assert default["tau"] == "default" and coarse["tau"] == 24.0
    # a coarser rule is less accurate, and the errors are real numbers, not placeholders
    assert 0 < default["J_rel_err_max"] < coarse["J_rel_err_max"] < 1e-2
    assert len(report["sensitivity"]) == 4
    assert "Quadrature check" in (tmp_path / "summary.md").read_text()


def test_resume_reuses_checkpointed_trials(tmp_path, monkeypatch):
    args = [
        "--parts",
        "fig2",
        "--trials",
        "2",
        "--steps",
        "2",
        "--tau",
        "16",
        "--workers",
        "1",
        "--no-progress",
        "--out",
        str(tmp_path),
    ]
    assert reproduce.main(args) == 0
    first = (tmp_path / "fig2_trials.csv").read_text()  # noqa: F841 (compared below)
    lines = (tmp_path / "checkpoint_fig2.jsonl").read_text().splitlines()
    # QP: trial 0 keeps its trajectory and is never checkpointed (2 scenarios x 2 capacities x
    # trial 1); Lloyd keeps no trajectory (2 scenarios x 2 trials)
    assert len(lines) == 4 + 4
    # a resumed run must not simulate the checkpointed trials again
    from supply_env.baselines import experiments

    calls = []
    real, real_batch = experiments.run_trial, experiments.run_trial_batch
    monkeypatch.setattr(experiments, "run_trial", lambda spec: calls.append(spec) or real(spec))
    # trials of one setting are simulated together (--batch, default 16)
    monkeypatch.setattr(experiments, "run_trial_batch", lambda specs: calls.extend(specs) or real_batch(specs))
    assert reproduce.main(args + ["--resume"]) == 0
    assert all(spec.trial == 0 for spec in calls) and len(calls) == 4

    def without_wall_time(text):
        return [{k: v for k, v in row.items() if k != "wall_time_s"} for row in csv.DictReader(text.splitlines())]

    assert without_wall_time((tmp_path / "fig2_trials.csv").read_text()) == without_wall_time(first)


def test_bootstrap_intervals_are_seeded_and_cover_the_statistics():
    rng = np.random.default_rng(0)
    known = rng.lognormal(0.0, 1.0, 200)
    hidden = known * rng.lognormal(0.3, 0.5, 200)
    a = bootstrap_intervals(known, hidden, np.random.default_rng(7), resamples=2000)
    b = bootstrap_intervals(known, hidden, np.random.default_rng(7), resamples=2000)
    assert a == b  # all randomness from the generator
    low, high = a["median_ratio_hidden_over_known"]
    # true median ratio exp(0.3) = 1.35; the interval's width ~ 4 x 0.5 x 1.25 / sqrt(200) in log
    assert low < np.exp(0.3) < high and np.log(high / low) < 0.3
    assert a["known_wins"][0] > 0.5  # hidden is larger in ~73 % of pairs
    with pytest.raises(TypeError, match="rng"):
        bootstrap_intervals(known, hidden, 7)


def test_compare_to_lloyd_finds_the_trials_above_the_factor():
    qp = [
        dict(
            trial=t,
            final_cost=c,
            num_robots=5 + t,
            robots_stalled=t % 2,
            initial_cost=1.0,
            total_supply=2.0,
            total_demand=4.0,
        )
        for t, c in enumerate([1.0, 50.0, 2.0, 30.0])
    ]
    lloyd = [dict(trial=t, final_cost=c) for t, c in enumerate([1.0, 2.0, 1.0, 2.0])]
    out = compare_to_lloyd(qp, lloyd)
    assert out["fraction_above"] == 0.5 and out["trials_above"] == [1, 3]
    assert out["above"]["trials"] == 2 and out["above"]["num_robots"] == 7.0 and out["rest"]["num_robots"] == 6.0


def test_paired_summary_counts_ties_half():
    s = paired_summary([1.0, 2.0, 3.0, 4.0], [2.0, 2.0, 1.0, 8.0])
    assert s["known_wins"] == pytest.approx((1 + 0.5 + 0 + 1) / 4)
    assert s["known"]["median"] == 2.5
    assert s["median_ratio_hidden_over_known"] == pytest.approx(np.exp(np.median(np.log([2, 1, 1 / 3, 2]))))
    with pytest.raises(ValueError, match="pair"):
        paired_summary([1.0], [1.0, 2.0])


def _fake_trajectory(scenario, final_positions):
    positions = np.stack([scenario.positions, final_positions])
    return Trajectory(
        scenario=scenario,
        positions=positions,
        velocities=np.zeros((1, 5, 2)),
        commands=np.zeros((1, 5, 2)),
        total_cost=np.array([1.0, 1.0]),
    )


def test_hardware_claim_check():
    sc = scenarios.hardware(1)  # the larger demand is 0, at (2, 1); robot 2 carries 20
    at_larger = sc.positions.copy()
    at_larger[2] = [2.0, 1.0]
    at_larger[[0, 1, 3, 4]] = [[1.0, 2.5], [3.0, 2.5], [8.0, 0.5], [6.5, 2.5]]
    claim = hardware_claim(_fake_trajectory(sc, at_larger), tau=16.0)
    assert claim["robot"] == 2 and claim["larger_demand"] == 0
    assert claim["nearest_demand"] == 0 and claim["holds"]
    stayed = hardware_claim(_fake_trajectory(sc, sc.positions), tau=16.0)
    assert not stayed["holds"]  # still in the middle: not "at the larger demand"


def test_trial_spec_validation_and_safety_column():
    with pytest.raises(ValueError, match="capacity"):
        TrialSpec(scenario=1, trial=0, seed=0, capacity="unknown", steps=1, tau=16.0)
    with pytest.raises(ValueError, match="scenario"):
        TrialSpec(scenario=3, trial=0, seed=0, capacity="known", steps=1, tau=16.0)
    row = run_trial(TrialSpec(scenario=1, trial=0, seed=0, capacity="known", steps=2, tau=16.0, safety_distance=0.1))
    assert row["safety_distance"] == 0.1 and row["min_distance"] <= row["initial_min_distance"] + 1e-12


def test_cli_dispatch(monkeypatch, capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["--help"])
    assert info.value.code == 0
    assert "reproduce" in capsys.readouterr().out
    assert cli.main(["nonsense"]) == 2
    assert "unknown command nonsense" in capsys.readouterr().err
    # train / evaluate are imported lazily and receive the remaining arguments
    import types

    seen = {}
    fake = types.ModuleType("fake_train")
    fake.main = lambda argv: seen.setdefault("argv", argv) and 0
    monkeypatch.setitem(__import__("sys").modules, "fake_train", fake)
    monkeypatch.setitem(cli.COMMANDS, "train", ("fake_train", "test"))
    assert cli.main(["train", "--seed", "3"]) == 0
    assert seen["argv"] == ["--seed", "3"]


def test_reproduce_rejects_bad_options(capsys):
    with pytest.raises(ValueError, match="--trials must be >= 1, got 0"):
        reproduce.main(["--trials", "0"])
    assert cli.main(["reproduce", "--trials", "0"]) == 2
    assert capsys.readouterr().err == "supply-env reproduce: error: --trials must be >= 1, got 0\n"


def test_min_start_distance_redraws_only_unsafe_starts():
    """Scenario-1 draws whose robots start closer than r get spread-out positions (inside the
    region, every pair >= r); the rest of the draw, and already-safe draws, are unchanged."""
    r = 0.1
    closest = {s: pairwise_min_distance(scenarios.paper(1, seed=s).positions[None])[0] for s in range(20)}
    unsafe = next(s for s, d in closest.items() if d < r)
    safe = next(s for s, d in closest.items() if d >= r)
    for seed in (unsafe, safe):
        spec = TrialSpec(scenario=1, trial=0, seed=seed, capacity="known", steps=1, tau=16.0, min_start_distance=r)
        sc, drawn = build_scenario(spec), scenarios.paper(1, seed=seed)
        assert pairwise_min_distance(sc.positions[None])[0] >= r and np.all(sc.contains(sc.positions))
        np.testing.assert_array_equal(sc.supplies, drawn.supplies)
        np.testing.assert_array_equal(sc.demands, drawn.demands)
        assert np.array_equal(sc.positions, drawn.positions) == (seed == safe)
        assert build_scenario(spec).positions.tolist() == sc.positions.tolist()  # deterministic
    row = run_trial(
        TrialSpec(
            scenario=1,
            trial=0,
            seed=unsafe,
            capacity="known",
            steps=2,
            tau=16.0,
            safety_distance=r,
            min_start_distance=r,
        )
    )
    assert row["start_redrawn"] and row["initial_min_distance"] >= r and row["min_distance"] >= r
