"""Scenario files (supply_env.problem.scenario_files): dict form, YAML/JSON round trips, validation, CLIs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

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


# --------------------------------------------------------------------------------------------
# hostile and broken files (supply_env.utils.files' bounded loaders; issue 26)
# --------------------------------------------------------------------------------------------
# The child imports everything first, then caps its address space at what it has mapped plus
# EXTRA_BYTES: a file that made the loader build anything large would hit the cap
# (MemoryError) instead of its one-line refusal. No timing is asserted.
EXTRA_BYTES = 100 * 2**20
_CAPPED = r"""
import contextlib, importlib, io, json, resource, sys
for name in sys.argv[2].split(","):
    importlib.import_module(name)
def mapped():
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) * 1024 for line in status if line.startswith("VmSize:"))
cap = mapped() + int(sys.argv[1])
resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
if sys.argv[3] == "cli":
    from supply_env.cli import main
    sys.exit(main(sys.argv[4:]))
from supply_env.problem.scenario_files import load_scenario
results = []
for path in sys.argv[4:]:
    try:
        load_scenario(path)
        results.append("loaded")
    except (ValueError, TypeError, OSError) as error:
        results.append(f"{type(error).__name__}: {error}")
print(json.dumps(results))
"""
_CHILD_ENV = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _capped(mode: str, modules: str, *args: str):
    import os
    import subprocess
    import sys

    env = {**os.environ, **_CHILD_ENV}
    return subprocess.run(
        [sys.executable, "-c", _CAPPED, str(EXTRA_BYTES), modules, mode, *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )


def _good() -> dict:
    """tests.cases.GOOD as plain lists (what a file holds)."""
    return {key: np.asarray(value).tolist() for key, value in GOOD.items()}


def _alias_bomb(levels: int = 9) -> str:
    """A few hundred bytes whose aliases expand to 9^levels strings (9^9 = 387 million)."""
    lines = ['l0: &l0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for k in range(1, levels):
        lines.append(f"l{k}: &l{k} [" + ",".join([f"*l{k - 1}"] * 9) + "]")
    return "\n".join(lines) + f"\nregion: *l{levels - 1}\n"


def _hostile_files(folder: Path) -> dict[str, tuple[Path, str]]:
    """name -> (file, the start of its one-line refusal)."""
    from supply_env.problem.scenario import MAX_ROBOTS
    from supply_env.utils.files import MAX_INPUT_BYTES, MAX_INPUT_NODES

    good = yaml.safe_dump(_good(), default_flow_style=None)
    files = {
        "alias bomb": ("bomb.yaml", _alias_bomb(), "YAML aliases (*name) are not accepted"),
        "huge file": (
            "huge.yaml",
            good + "# " + "x" * MAX_INPUT_BYTES + "\n",
            f"more than the limit of {MAX_INPUT_BYTES} bytes",
        ),
        "long supplies": (
            "long.yaml",
            good.split("supplies:")[0] + "supplies:\n" + "- [1.0, 1.0]\n" * (MAX_ROBOTS + 1),
            f"Scenario.supplies has {MAX_ROBOTS + 1} rows, more than the limit of {MAX_ROBOTS} robots",
        ),
        "wide row": (
            "wide.json",
            json.dumps({**_good(), "demands": [[1.0] * 10_000]}),
            "Scenario.demands has a row of 10000 entries, more than the limit of 64",
        ),
        "many nodes": (
            "many.yaml",
            "region: [" + "0," * MAX_INPUT_NODES + "0]\n",
            f"more than the limit of {MAX_INPUT_NODES} YAML nodes",
        ),
        "deep nesting": ("deep.yaml", "region: " + "[" * 500 + "]" * 500 + "\n", "nested deeper than the limit"),
        # libyaml refuses beyond its own limit (1000) first, in words of its own
        "deeper nesting": ("deeper.yaml", "region: " + "[" * 5000 + "]" * 5000 + "\n", "nest"),
        "deep JSON": ("deep.json", "[" * 100_000 + "]" * 100_000, "nested deeper than the limit"),
        "truncated": ("cut.yaml", good[: good.index("supplies") + 14], "not valid YAML"),
        "corrupted": ("bad.yaml", good[:20] + "\x00\x07{[" + good[20:], "not valid YAML"),
        "not UTF-8": ("binary.yaml", "", "is not UTF-8 text"),
        "wrong type": ("list.json", "[1, 2, 3]", "a scenario file holds a mapping of field -> value, got list"),
        "wrong field type": (
            "typed.yaml",
            yaml.safe_dump({**_good(), "region": "five"}),
            "Scenario.region must be a numeric array",
        ),
    }
    out = {}
    for name, (filename, text, message) in files.items():
        path = folder / filename
        if name == "not UTF-8":
            path.write_bytes(b"region: \xff\xfe\xfa\n")
        else:
            path.write_text(text)
        out[name] = (path, message)
    return out


def test_hostile_and_broken_files_are_refused_in_one_line_within_a_memory_cap(tmp_path):
    cases = _hostile_files(tmp_path)
    run = _capped(
        "load", "numpy,yaml,supply_env,supply_env.problem.scenario_files", *(str(p) for p, _ in cases.values())
    )
    assert run.returncode == 0, run.stderr[-2000:]
    results = json.loads(run.stdout)
    for (name, (path, message)), result in zip(cases.items(), results):
        assert result.startswith(("ValueError", "TypeError", "InputLimitError")), (name, result[:300])
        assert message in result, (name, result[:300])
        assert "\n" not in result and len(result) < 400, (name, result[:300])
        assert str(path) in result, (name, result[:300])  # names the file


@pytest.mark.parametrize("parser", ["libyaml", "pure Python"])
def test_both_yaml_parsers_keep_the_limits_and_read_the_same_data(monkeypatch, parser):
    """PyYAML without libyaml (no ``CSafeLoader``) falls back to its pure-Python parser: the
    same refusals, and the same data for a valid document."""
    from supply_env.utils import files

    if parser == "pure Python":
        monkeypatch.delattr(yaml, "CSafeLoader", raising=False)
    elif not hasattr(yaml, "CSafeLoader"):
        pytest.skip("this PyYAML has no libyaml")
    files._bounded_loader.cache_clear()
    try:
        expected = "CSafeLoader" if parser == "libyaml" else "SafeLoader"
        assert files._bounded_loader().__mro__[1].__name__ == expected
        text = EXAMPLE.read_text() + "extra: [3e-1, 1e6, .5, '3e-1', yes, ~, 7, -0x1f]\n"
        data = files.loads_yaml_bounded(text)
        assert data["extra"] == [0.3, 1e6, 0.5, "3e-1", True, None, 7, -31]
        assert data["supplies"] == yaml.safe_load(EXAMPLE.read_text())["supplies"]
        refusals = {
            _alias_bomb(): "YAML aliases (*name) are not accepted (line 2)",
            "a: " + "[" * 40 + "]" * 40: "nested deeper than the limit of 32 (line 1)",
            "a: [" + "0," * files.MAX_INPUT_NODES + "0]": f"more than the limit of {files.MAX_INPUT_NODES} YAML nodes",
            "a: [1, 2": "not valid YAML",
            "a: 1\n---\nb: 2\n": "not valid YAML",
        }
        for text, message in refusals.items():
            with pytest.raises(files.InputLimitError) as error:
                files.loads_yaml_bounded(text, "doc.yaml")
            assert str(error.value).startswith("doc.yaml: ") and message in str(error.value), str(error.value)
            assert "\n" not in str(error.value)
    finally:
        files._bounded_loader.cache_clear()


@pytest.mark.parametrize("name", ["alias bomb", "huge file", "long supplies"])
def test_the_cli_refuses_hostile_scenario_files_with_exit_code_2(tmp_path, name):
    path, message = _hostile_files(tmp_path)[name]
    run = _capped(
        "cli",
        "numpy,yaml,supply_env,supply_env.cli,supply_env.training.evaluate",
        "evaluate",
        "--scenario",
        str(path),
        "--policies",
        "qp",
        "--episodes",
        "1",
        "--out-dir",
        str(tmp_path / "eval"),
    )
    assert run.returncode == 2, (run.returncode, run.stderr[-2000:])
    # on a cold numba cache the console script says first that it will compile (docs/performance.md)
    lines = [line for line in run.stderr.strip().splitlines() if not line.startswith("supply_env: compiling")]
    assert len(lines) == 1 and message in lines[0], run.stderr[-2000:]
    assert not (tmp_path / "eval").exists()


def test_a_truncated_or_corrupted_file_loads_or_is_refused_in_one_line(tmp_path):
    """Every prefix of a valid file, and the file with each byte replaced by a bracket, either
    loads (a valid scenario) or raises ValueError / TypeError with one line naming the file."""
    text = EXAMPLE.read_text()
    path = tmp_path / "x.yaml"
    variants = [text[:cut] for cut in range(0, len(text), max(1, len(text) // 60))]
    variants += [text[:k] + "[" + text[k + 1 :] for k in range(0, len(text), max(1, len(text) // 40))]
    for variant in variants:
        path.write_text(variant)
        try:
            scenario = load_scenario(path, rng=np.random.default_rng(0))
        except (ValueError, TypeError) as error:
            message = str(error)
            assert "\n" not in message and str(path) in message, message
        else:
            assert isinstance(scenario, Scenario)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    cut=st.integers(min_value=0, max_value=10_000),
    junk=st.text(alphabet=st.sampled_from(list("&*[]{}:-!|>'\"#,\n\t 0123456789.eE+xyz")), max_size=12),
    suffix=st.sampled_from([".yaml", ".json"]),
)
def test_fuzzed_scenario_files_load_or_are_refused_in_one_line(tmp_path, cut, junk, suffix):
    """A valid document with junk spliced in at any point (YAML and JSON punctuation, anchors,
    aliases, tags, digits) loads as a valid Scenario or raises ValueError / TypeError with one
    line naming the file: never another exception, never a traceback's worth of text."""
    data = _good()
    text = json.dumps(data) if suffix == ".json" else yaml.safe_dump(data, default_flow_style=None)
    cut %= len(text) + 1
    path = tmp_path / f"fuzz{suffix}"
    path.write_text(text[:cut] + junk + text[cut:])
    try:
        scenario = load_scenario(path, rng=np.random.default_rng(0))
    except (ValueError, TypeError) as error:
        message = str(error)
        assert "\n" not in message and str(path) in message and len(message) < 2000, message
    else:
        assert isinstance(scenario, Scenario)


@pytest.mark.parametrize(
    "text",
    ["sigma: 3e-1\n", "sigma: '3e-1'\n", "sigma: 0.3\n", "sigma: 3.0e-1\n"],
)
def test_scalars_given_as_numeric_strings_load_as_numbers(tmp_path, text):
    base = yaml.safe_dump(_good(), default_flow_style=None)
    path = tmp_path / "s.yaml"
    path.write_text(base + text + "v_max: 1e-1\ndt: '5e-2'\n")
    scenario = load_scenario(path)
    assert (scenario.sigma, scenario.v_max, scenario.dt) == (0.3, 0.1, 0.05)
    as_json = tmp_path / "s.json"
    as_json.write_text(json.dumps({**_good(), "sigma": "3e-1"}))
    assert load_scenario(as_json).sigma == 0.3
    path.write_text(base + "sigma: three\n")
    with pytest.raises(TypeError, match=r"Scenario.sigma must be a positive number, got 'three'"):
        load_scenario(path)


def test_hyperparameters_and_env_kwargs_are_read_with_the_same_limits(tmp_path):
    from supply_env.training.config import ConfigError, load_hyperparams
    from supply_env.training.evaluate import parse_args

    from supply_env.utils.files import MAX_INPUT_BYTES

    bomb = tmp_path / "hp.yml"
    bomb.write_text(_alias_bomb().replace("region:", "paper1:"))
    with pytest.raises(ValueError, match=r"hp.yml: YAML aliases \(\*name\) are not accepted"):
        load_hyperparams("paper1", str(bomb))
    huge = tmp_path / "huge.yml"
    huge.write_text("# " + "x" * MAX_INPUT_BYTES)
    with pytest.raises(ValueError, match=f"more than the limit of {MAX_INPUT_BYTES} bytes"):
        load_hyperparams("paper1", str(huge))
    hp = tmp_path / "ok.yml"
    hp.write_text("paper1:\n  learning_rate: 3e-4\n")
    assert load_hyperparams("paper1", str(hp))["learning_rate"] == 3e-4
    with pytest.raises(ConfigError, match=r"not valid JSON: Expecting"):
        parse_args(["--env-kwargs", '{"tau": 12'])
    with pytest.raises(ConfigError, match=r"nested deeper than the limit"):
        parse_args(["--env-kwargs", '{"a": ' + "[" * 1000 + "]" * 1000 + "}"])
