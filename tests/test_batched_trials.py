"""Fig. 2's trials simulated together (run_trials batch > 1) give the one-at-a-time rows."""

from __future__ import annotations

import json
from dataclasses import asdict

import numpy as np
from supply_env.baselines.experiments import TrialSpec, batch_key, run_trials


def _fig2_specs(trials: int, steps: int) -> list[TrialSpec]:
    """The specs `reproduce.run_fig2` builds: known / hidden QP and Lloyd, both scenarios,
    trial 0 with its trajectory and J every step, the others every 3rd step."""
    specs = [
        TrialSpec(
            scenario=sc,
            trial=t,
            seed=t,
            capacity=cap,
            steps=steps,
            tau=16.0,
            cost_every=1 if t == 0 else 3,
            keep_trajectory=t == 0,
        )
        for sc in (1, 2)
        for cap in ("known", "hidden")
        for t in range(trials)
    ]
    lloyd = [
        TrialSpec(
            scenario=sc, trial=t, seed=t, capacity="known", steps=steps, tau=16.0, cost_every=3, controller="lloyd"
        )
        for sc in (1, 2)
        for t in range(trials)
    ]
    return specs + lloyd


def _same(row, ref):
    assert set(row) == set(ref)
    for key in ref:
        if key == "wall_time_s":
            continue
        if key == "trajectory":
            for name in ("positions", "velocities", "commands"):
                assert np.array_equal(getattr(row[key], name), getattr(ref[key], name))
            assert np.array_equal(row[key].total_cost, ref[key].total_cost, equal_nan=True)
        else:
            assert row[key] == ref[key], key


def test_batched_trials_equal_one_at_a_time():
    specs = _fig2_specs(trials=3, steps=5)
    one = run_trials(specs, progress=False)
    together = run_trials(specs, progress=False, batch=2)  # groups of 2, then 1
    for row, ref in zip(together, one):
        _same(row, ref)
    assert {batch_key(s) for s in specs} == {
        ("qp", "known", 5, 16.0, "cbrt", None),
        ("qp", "hidden", 5, 16.0, "cbrt", None),
        ("lloyd", "known", 5, 16.0, "cbrt", None),
    }
    assert batch_key(TrialSpec(**{**specs[0].__dict__, "safety_distance": 0.1})) is None


def test_batched_trials_resume_from_the_checkpoint(tmp_path):
    specs = [s for s in _fig2_specs(trials=3, steps=4) if not s.keep_trajectory]
    journal = tmp_path / "checkpoint_fig2.jsonl"
    full = run_trials(specs, progress=False, checkpoint=journal, batch=4)
    lines = journal.read_text().splitlines()
    assert len(lines) == len(specs)
    journal.write_text("\n".join(lines[:5]) + "\n")  # an interrupted run: 5 trials recorded
    again = run_trials(specs, progress=False, checkpoint=journal, batch=4)
    kept = [json.loads(line) for line in lines[:5]]  # (in the order the groups finished)
    by_spec = {json.dumps(asdict(s), sort_keys=True): row for s, row in zip(specs, again)}
    assert all(by_spec[entry["spec"]] == entry["row"] for entry in kept)  # reused as recorded
    for row, ref in zip(again, full):
        _same(row, ref)
    assert len(journal.read_text().splitlines()) == len(specs)
