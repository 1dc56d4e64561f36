"""A new user's `supply-env evaluate`: defaults that fit the scenario, one accuracy per
controller, no colliding output folders, a table that explains itself, honest progress."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import numpy as np
import pytest

import supply_env
from supply_env.policies.scripted import LloydPolicy, QPPolicy
from supply_env.utils.files import atomic_write_text
from training import evaluate as ev
from training.config import ConfigError, EvalConfig
from training.rllib_policy import checkpoint_folder, is_rllib_spec, rllib_label

REPO = Path(__file__).resolve().parents[1]
TWO_SITES = str(REPO / "examples" / "scenarios" / "two_sites.yaml")


def quick(tmp_path: Path, **kw) -> EvalConfig:
    """A short evaluation writing under ``tmp_path`` (few episodes, few steps)."""
    values = {"episodes": 2, "max_cycles": 3, "progress_bar": False, "out_dir": str(tmp_path / "out")} | kw
    return EvalConfig(**values)


# --- 1. defaults fit the scenario ------------------------------------------------------------
def test_default_stands_for_the_scenarios_committed_model(capsys):
    policies = ["default", "qp", "lloyd"]
    assert ev.scenario_policies(EvalConfig(policies=policies, scenario="paper1")).policies == policies
    assert ev.scenario_policies(EvalConfig(policies=policies, scenario="paper2")).policies == [
        "scratch-paper2",
        "qp",
        "lloyd",
    ]
    assert capsys.readouterr().err == ""
    for scenario in (TWO_SITES, "hardware1"):
        assert ev.scenario_policies(EvalConfig(policies=policies, scenario=scenario)).policies == ["qp", "lloyd"]
        note = capsys.readouterr().err
        assert note.count("\n") == 1 and "'default' left out" in note and scenario in note
    with pytest.raises(ConfigError, match="no committed model was trained on"):
        ev.scenario_policies(EvalConfig(policies=["default"], scenario="hardware1"))


def test_the_committed_models_record_their_scenarios():
    assert ev.model_meta("default")["scenario"] == "paper1"
    assert ev.model_meta("scratch-paper2")["scenario"] == "paper2"
    assert ev.scenario_model("paper2") == "scratch-paper2"
    assert ev.scenario_model("hardware2") is None


def test_default_policies_run_on_paper2(tmp_path):
    """The crash of the issue: the default list on paper2 (the paper-1 model broadcast 61 vs 83)."""
    summary, table = ev.evaluate(quick(tmp_path, scenario="paper2", policies=["default", "qp"], episodes=1))
    assert [s["policy"] for s in summary] == ["ppo:paper2_ppo_scratch", "qp"]
    assert "ppo:paper2_ppo_scratch" in table


def test_a_model_of_another_layout_is_a_one_line_error_and_leaves_nothing(tmp_path):
    cfg = quick(tmp_path, scenario="paper2", policies=["qp", "scratch"])
    with pytest.raises(ConfigError) as error:
        ev.evaluate(cfg)
    message = str(error.value)
    assert "\n" not in message and "paper1_ppo_scratch.zip" in message
    assert "61" in message and "83" in message and "'paper2'" in message
    assert not ev.staging_folder(tmp_path / "out").exists() and not (tmp_path / "out").exists()


def test_a_failed_run_leaves_no_partial_folder_to_resume(tmp_path):
    def broken(observations):
        raise RuntimeError("policy bug")

    cfg = quick(tmp_path, policies=["stationary"])
    with pytest.raises(RuntimeError, match="policy bug"):
        ev.evaluate(cfg, policies={"broken": broken})
    # the stationary episodes were journalled: that folder is an interrupted run worth resuming
    assert ev.staging_folder(tmp_path / "out").is_dir()
    cfg2 = quick(tmp_path, policies=[], out_dir=str(tmp_path / "b"))
    with pytest.raises(RuntimeError):
        ev.evaluate(cfg2, policies={"broken": broken})
    # nothing finished: no folder that would make the retry say "add --resume"
    assert not ev.staging_folder(tmp_path / "b").exists()
    ev.evaluate(quick(tmp_path, policies=["stationary"], out_dir=str(tmp_path / "b")))
    assert (tmp_path / "b" / "results.md").is_file()


def test_policies_run_on_one_torch_thread_and_the_count_comes_back(tmp_path):
    """Evaluations side by side must not compete with torch's per-core threads; the caller's
    own setting is put back afterwards (even when a policy fails)."""
    import torch

    before = torch.get_num_threads()
    seen = []

    def record(observations):
        seen.append(torch.get_num_threads())
        return {agent: np.zeros(2, dtype=np.float32) for agent in observations}

    def broken(observations):
        raise RuntimeError("policy bug")

    torch.set_num_threads(2)
    try:
        ev.evaluate(quick(tmp_path, policies=[], episodes=1), policies={"record": record})
        assert seen and set(seen) == {1}
        assert torch.get_num_threads() == 2
        with pytest.raises(RuntimeError, match="policy bug"):
            ev.evaluate(quick(tmp_path, policies=[], episodes=1, out_dir=str(tmp_path / "b")), policies={"x": broken})
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


# --- 2. one accuracy per controller ----------------------------------------------------------
@pytest.mark.parametrize(("name", "make"), [("qp", QPPolicy), ("lloyd", LloydPolicy)])
def test_the_python_policy_and_the_cli_policy_give_the_same_rows(tmp_path, name, make):
    env = supply_env.parallel_env(scenario="paper1", max_cycles=4, reward="team")
    policy = make(env)
    assert policy.controller.tau == env.tau
    own = ev.run_episode(env, policy, 10_000)
    ev.evaluate(quick(tmp_path, policies=[name], episodes=1, max_cycles=4))
    (row,) = ev.read_episodes(tmp_path / "out" / "episodes.csv")
    for key in ("J_initial", "J_final", "J_mean", "steps", "num_robots"):
        assert row[key] == own[key], key  # the same computation: bit for bit


# --- 3. repeated default runs do not collide -------------------------------------------------
def test_default_output_folders_do_not_collide(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    base = {"policies": ["stationary"], "episodes": 1, "max_cycles": 2, "progress_bar": False}
    ev.evaluate(EvalConfig(**base))
    ev.evaluate(EvalConfig(**base, scenario=TWO_SITES))
    ev.evaluate(EvalConfig(**base))
    assert sorted(p.name for p in (tmp_path / "runs" / "eval").iterdir()) == ["paper1", "paper1-2", "two_sites"]
    assert ev.with_out_dir(EvalConfig(**base, resume=True)).out_dir == str(Path("runs/eval/paper1-2"))
    assert ev.with_out_dir(EvalConfig(**base, overwrite=True)).out_dir == str(Path("runs/eval/paper1"))
    assert ev.with_out_dir(EvalConfig(**base)).out_dir == str(Path("runs/eval/paper1-3"))
    assert ev.with_out_dir(EvalConfig(**base, out_dir="x")).out_dir == "x"


# --- 4. the table explains itself ------------------------------------------------------------
def test_the_table_says_lower_is_better_and_what_the_columns_mean(tmp_path):
    summary, table = ev.evaluate(quick(tmp_path, policies=["stationary", "qp"]))
    assert "Lower J is better" in table and "ties counting 1/2" in table and "qp itself scores 0.50" in table
    assert summary[1]["win_rate_vs_qp"] == 0.5


# --- 5. progress moves within a batch --------------------------------------------------------
class _Bar:
    def __init__(self):
        self.updates: list[int] = []

    def update(self, n: int = 1) -> None:
        self.updates.append(n)


@pytest.mark.parametrize("num_envs", [1, 3])
def test_progress_counts_episode_steps_as_they_run(num_envs):
    cfg = EvalConfig(policies=["lloyd"], episodes=3, max_cycles=4, num_envs=num_envs, progress_bar=False)
    bar = _Bar()
    ev.evaluate_policy("lloyd", cfg, bar, label="lloyd")
    assert sum(bar.updates) == cfg.episodes * cfg.max_cycles
    assert len(bar.updates) >= cfg.max_cycles  # one update per step, not one per group of episodes


# --- 6. fixed episodes said; files follow the umask ------------------------------------------
def test_a_scenario_file_with_fixed_positions_says_so(capsys):
    ev.note_fixed_episodes(EvalConfig(scenario=TWO_SITES, episodes=5))
    note = capsys.readouterr().err
    assert note.count("\n") == 1 and "fixed start positions" in note
    ev.note_fixed_episodes(EvalConfig(scenario=TWO_SITES, episodes=1))
    ev.note_fixed_episodes(EvalConfig(scenario="paper1", episodes=5))
    assert capsys.readouterr().err == ""


def test_written_files_follow_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        path = atomic_write_text(tmp_path / "a.txt", "x")
        assert stat.S_IMODE(path.stat().st_mode) == 0o644
        ev.evaluate(quick(tmp_path, policies=["stationary"], episodes=1, max_cycles=1))
        for file in (tmp_path / "out").iterdir():
            assert stat.S_IMODE(file.stat().st_mode) == 0o644, file.name
        os.umask(0o077)
        assert stat.S_IMODE(atomic_write_text(tmp_path / "b.txt", "x").stat().st_mode) == 0o600
    finally:
        os.umask(old)


# --- 7. an RLlib run's checkpoint file stands for its folder ---------------------------------
def test_an_rllib_checkpoint_file_is_accepted_like_its_run_folder(tmp_path):
    model = tmp_path / "r" / "model"
    model.mkdir(parents=True)
    (model / "supply_env.json").write_text(json.dumps({"scenario": "paper1"}))
    (model / "rllib_checkpoint.json").write_text("{}")
    file = model / "rllib_checkpoint.json"
    assert checkpoint_folder(file) == model == checkpoint_folder(tmp_path / "r")
    assert is_rllib_spec(str(file)) and rllib_label(str(file)) == rllib_label(str(tmp_path / "r")) == "rllib:r"
    ev.check_policies(EvalConfig(policies=[str(file), "qp"]))  # not "unknown policy"
    assert not is_rllib_spec(str(tmp_path / "r" / "notes.txt"))
