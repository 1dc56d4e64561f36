"""Scenario files (supply_env.problem.scenario_files): dict form, YAML/JSON round trips, validation, CLIs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

import supply_env
from supply_env import Scenario
from supply_env.problem import scenarios
from supply_env.problem.scenario_files import is_scenario_file, load_scenario, read_scenario_data, save_scenario
from tests.cases import GOOD

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "scenarios" / "two_sites.yaml"
ARRAYS = ("region", "demand_locations", "demands", "supplies", "positions", "Sigma")


def _assert_same(a: Scenario, b: Scenario) -> None:
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert (a.sigma, a.v_max, a.dt, a.name) == (b.sigma, b.v_max, b.dt, b.name)


def test_the_example_file_round_trips_exactly(tmp_path):
    data = yaml.safe_load(EXAMPLE.read_text())
    scenario = load_scenario(EXAMPLE)
    assert scenario.to_dict() == data  # file -> Scenario -> dict: the file's own data
    for suffix in (".yaml", ".json"):
        first = save_scenario(scenario, tmp_path / f"a{suffix}")
        again = load_scenario(first)
        _assert_same(again, scenario)  # bit for bit
        second = save_scenario(again, tmp_path / f"b{suffix}")
        assert first.read_text() == second.read_text()  # file -> Scenario -> file: the same text


def test_dict_round_trip_is_exact_for_awkward_floats():
    sc = scenarios.paper(2, seed=11).replace(sigma=0.1 + 0.2, Sigma=[[1e-3, 1e-20], [1e-20, 2.0 / 3.0]])
    _assert_same(Scenario.from_dict(sc.to_dict()), sc)
    _assert_same(Scenario.from_dict(json.loads(json.dumps(sc.to_dict()))), sc)
    _assert_same(Scenario.from_dict(yaml.safe_load(yaml.safe_dump(sc.to_dict()))), sc)


@pytest.mark.parametrize(
    "changes",
    [
        dict(positions=[[0.5, 0.5]]),
        dict(positions=[[0.5, 0.5], [1.5, 0.0]]),
        dict(supplies=[[1.0, -1.0], [0.0, 3.0]]),
        dict(demands=[[1.0, 2.0, 3.0]]),
        dict(region=[[0, 0], [1, 0], [0.2, 0.2], [0, 1]]),
        dict(sigma=0.0),
        dict(v_max=-0.1),
        dict(dt="fast"),
        dict(Sigma=[[1.0, 2.0], [2.0, 1.0]]),
        dict(supplies=[["a", "b"], ["c", "d"]]),
    ],
)
def test_bad_fields_give_the_constructors_message(changes, tmp_path):
    fields = {**GOOD, **changes}
    with pytest.raises((TypeError, ValueError)) as direct:
        Scenario(**fields)
    with pytest.raises(direct.type) as from_dict:
        Scenario.from_dict(fields)
    assert str(from_dict.value) == str(direct.value)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(fields, default=np.ndarray.tolist))
    with pytest.raises(direct.type) as from_file:
        load_scenario(path)
    assert str(from_file.value) == f"{path}: {direct.value}"  # the file, then the field and value


def test_unknown_missing_and_malformed_input_is_named(tmp_path):
    with pytest.raises(ValueError, match=r"Scenario has no field\(s\) \['colour'\]"):
        Scenario.from_dict({**GOOD, "colour": "red"})
    partial = {k: v for k, v in GOOD.items() if k != "supplies"}
    with pytest.raises(ValueError, match=r"Scenario.supplies is missing"):
        Scenario.from_dict(partial)
    with pytest.raises(TypeError, match="needs a mapping"):
        Scenario.from_dict([1, 2])
    with pytest.raises(ValueError, match=r"must end in one of \('.yaml', '.yml', '.json'\), got 'a.txt'"):
        load_scenario("a.txt")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_scenario(tmp_path / "absent.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(ValueError, match="holds a mapping of field -> value, got list"):
        read_scenario_data(tmp_path / "list.yaml")
    (tmp_path / "broken.yaml").write_text("region: [[0, 0]\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        read_scenario_data(tmp_path / "broken.yaml")
    save_scenario(load_scenario(EXAMPLE), tmp_path / "kept.yaml")
    with pytest.raises(FileExistsError, match="exists; pass overwrite=True"):
        save_scenario(load_scenario(EXAMPLE), tmp_path / "kept.yaml")
    assert is_scenario_file("x/y.YML") and not is_scenario_file("paper1")


def test_random_draw_spec_for_start_positions():
    spec = {**GOOD, "region": [[0.0, 0.0], [2.0, 0.0], [0.0, 1.0]], "demand_locations": [[0.5, 0.2]]}
    spec["positions"] = {"draw": "uniform"}
    with pytest.raises(ValueError, match="random-draw spec without a seed"):
        Scenario.from_dict(spec)
    a = Scenario.from_dict(spec, rng=np.random.default_rng(4))
    b = Scenario.from_dict(spec, rng=np.random.default_rng(4))
    c = Scenario.from_dict(spec, rng=np.random.default_rng(5))
    np.testing.assert_array_equal(a.positions, b.positions)
    assert a.positions.shape == (2, 2) and not np.array_equal(a.positions, c.positions)
    assert a.contains(a.positions).all()
    # uniform in the triangle: over many draws the mean is the centroid (2/3, 1/3), to ~4 sigma
    many = Scenario.from_dict({**spec, "supplies": np.ones((4000, 2)).tolist()}, rng=np.random.default_rng(0))
    np.testing.assert_allclose(many.positions.mean(axis=0), [2 / 3, 1 / 3], atol=4 * 0.47 / np.sqrt(4000))
    seeded = {**spec, "positions": {"draw": "uniform", "seed": 7}}
    np.testing.assert_array_equal(Scenario.from_dict(seeded).positions, Scenario.from_dict(seeded).positions)
    with pytest.raises(ValueError, match=r"draw must be one of \['uniform'\], got 'grid'"):
        Scenario.from_dict({**spec, "positions": {"draw": "grid"}})
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['count'\]"):
        Scenario.from_dict({**spec, "positions": {"draw": "uniform", "count": 3}})
    with pytest.raises(ValueError, match="seed must be an int >= 0, got -1"):
        Scenario.from_dict({**spec, "positions": {"draw": "uniform", "seed": -1}})


def test_the_env_takes_a_scenario_file(tmp_path):
    env = supply_env.parallel_env(scenario=str(EXAMPLE), max_cycles=3)
    env.reset(seed=0)
    _assert_same(env.scenario, load_scenario(EXAMPLE))
    data = yaml.safe_load(EXAMPLE.read_text())
    data["positions"] = {"draw": "uniform"}
    drawn = tmp_path / "drawn.yaml"
    drawn.write_text(yaml.safe_dump(data))
    env = supply_env.parallel_env(scenario=drawn, max_cycles=3)  # a Path works too
    starts = [np.array(env.reset(seed=s) and env.positions) for s in (1, 1, 2)]
    np.testing.assert_array_equal(starts[0], starts[1])  # same seed, same draw
    assert not np.array_equal(starts[0], starts[2])  # every reset draws anew
    with pytest.raises(FileNotFoundError, match="does not exist"):
        supply_env.parallel_env(scenario=str(tmp_path / "absent.json"))


def test_evaluate_train_and_reproduce_take_a_scenario_file(tmp_path):
    from supply_env.baselines import reproduce
    from supply_env.training import evaluate, train
    from supply_env.training.config import ConfigError

    assert train.parse_args(["--scenario", str(EXAMPLE)]).scenario == str(EXAMPLE)
    cfg = evaluate.parse_args(["--scenario", str(EXAMPLE), "--policies", "qp", "lloyd"])
    assert cfg.scenario == str(EXAMPLE)
    bad = tmp_path / "bad.yaml"
    bad.write_text(EXAMPLE.read_text().replace("sigma: 0.12", "sigma: -1"))
    with pytest.raises(
        ConfigError, match=r"EvalConfig.scenario: .*bad.yaml: Scenario.sigma must be a finite number > 0, got -1"
    ):
        evaluate.parse_args(["--scenario", str(bad)])
    with pytest.raises(ConfigError, match=r"TrainConfig.scenario: .*does not exist"):
        train.parse_args(["--scenario", str(tmp_path / "absent.yaml")])
    out = tmp_path / "eval"
    argv = ["--scenario", str(EXAMPLE), "--policies", "qp", "lloyd", "--episodes", "1", "--max-cycles", "4"]
    assert evaluate.main([*argv, "--out-dir", str(out), "--progress-bar", "false"]) == 0
    assert "two_sites" in (out / "config.yaml").read_text() and (out / "results.md").is_file()

    rcfg = reproduce.parse_args(["--parts", "delivery", "--scenario", str(EXAMPLE)])
    assert rcfg.scenario == EXAMPLE
    for argv, message in (
        (["--scenario", str(EXAMPLE)], "--scenario applies to the delivery part only"),
        (["--parts", "delivery", "--scenario", str(bad)], "Scenario.sigma must be a finite number > 0"),
    ):
        with pytest.raises(ValueError, match=message):
            reproduce.parse_args(argv)
