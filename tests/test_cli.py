"""The ``supply-env`` command line: flags parsed by tyro from the config dataclasses, the one
form of ``--resume``, and errors that are one line naming the flag (exit status 2)."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import re
import textwrap

import pytest
from supply_env.baselines import reproduce

import supply_env
from supply_env import cli
from supply_env.problem.sources import HELD_OUT_NAMES, SCENARIO_NAMES

pytest.importorskip("yaml")  # training.config reads the hyperparameter YAML (the train extra)

from supply_env.training import config, evaluate, train  # noqa: E402
from supply_env.training.render import RenderConfig  # noqa: E402


def one_error_line(capsys, command: str) -> str:
    """The error the last command printed: exactly one line on stderr, no traceback."""
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and "Traceback" not in captured.err, captured.err
    assert captured.err.startswith(f"supply-env {command}: error: "), captured.err
    return captured.err


def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out == f"supply-env {supply_env.__version__}\n"


def test_resume_alone_works_on_every_command(tmp_path):
    """``--resume`` alone, as the README writes it: train continues <out_dir>/<run_name> ("auto",
    a new run while it does not exist), evaluate and reproduce continue their out folders."""
    cfg = train.parse_args(["--out-dir", str(tmp_path), "--run-name", "r", "--resume"])
    assert cfg.resume == "auto"
    assert train.parse_args(["--resume", "--out-dir", str(tmp_path), "--run-name", "r"]).resume == "auto"
    assert train.parse_args(["--out-dir", str(tmp_path), "--run-name", "r", "--resume", "auto"]).resume == "auto"
    assert train.parse_args([]).resume is None
    assert evaluate.parse_args(["--resume"]).resume is True
    assert evaluate.parse_args(["--resume", "--episodes", "3"]).resume is True
    assert evaluate.parse_args([]).resume is False
    assert reproduce.parse_args(["--resume"]).resume is True
    assert reproduce.parse_args([]).resume is False


def test_resume_alone_without_a_run_name_is_one_line(capsys):
    assert cli.main(["train", "--resume"]) == 2
    assert "--resume='auto' needs --run-name" in one_error_line(capsys, "train")


def test_bool_flags_alone_or_with_a_value():
    assert evaluate.parse_args(["--overwrite"]).overwrite is True
    cfg = evaluate.parse_args(["--progress-bar", "false", "--deterministic", "no", "--overwrite", "true"])
    assert (cfg.progress_bar, cfg.deterministic, cfg.overwrite) == (False, False, True)
    with pytest.raises(config.ConfigError, match=r"--overwrite: expected true or false, got 'maybe'"):
        evaluate.parse_args(["--overwrite", "maybe"])
    rcfg = reproduce.parse_args(["--no-progress", "--no-tau-sensitivity", "--tau", "0"])
    assert (rcfg.progress, rcfg.tau_sensitivity, rcfg.tau) == (False, False, None)
    rcfg = reproduce.parse_args(["--progress-bar", "false", "--out-dir", "elsewhere"])  # as train / evaluate
    assert (rcfg.progress, str(rcfg.out)) == (False, "elsewhere")
    assert reproduce.parse_args(["--out", "elsewhere"]).out == reproduce.parse_args(["--out-dir", "elsewhere"]).out


def test_a_bad_json_says_where_it_broke(capsys):
    assert cli.main(["evaluate", "--env-kwargs", '{"tau": 16,}']) == 2
    err = one_error_line(capsys, "evaluate")
    assert "--env-kwargs: not valid JSON" in err and "line 1 column 12 (char 11)" in err
    assert cli.main(["train", "--env-kwargs", "[16]"]) == 2
    assert "--env-kwargs: must be a JSON object" in one_error_line(capsys, "train")
    assert evaluate.parse_args(["--env-kwargs", '{"delivery": {"radius": 0.3}}']).env_kwargs == {
        "delivery": {"radius": 0.3}
    }


def test_a_missing_hyperparams_file_names_the_flag(tmp_path, capsys):
    missing = tmp_path / "nope.yml"
    assert cli.main(["train", "--hyperparams", str(missing)]) == 2
    err = one_error_line(capsys, "train")
    assert f"--hyperparams: cannot read {str(missing)!r} (No such file or directory)" in err
    assert "Errno" not in err


@pytest.mark.parametrize(
    "command, argv, suggestion",
    [
        ("train", ["--total-timestep", "3"], "--total-timesteps"),
        ("train", ["--progress-ba", "false"], "--progress-bar"),
        ("evaluate", ["--polices", "qp"], "--policies"),
        ("reproduce", ["--trails", "3"], "--trials"),
        ("reproduce", ["--progres-bar", "false"], "--progress-bar"),
    ],
)
def test_a_misspelt_flag_gets_a_suggestion(capsys, command, argv, suggestion):
    assert cli.main([command, *argv]) == 2
    err = one_error_line(capsys, command)
    assert f"unknown flag {argv[0]}; did you mean {suggestion}?" in err
    assert f"(see 'supply-env {command} --help')" in err


def test_a_misspelt_command_gets_a_suggestion(capsys):
    assert cli.main(["evalute"]) == 2
    assert capsys.readouterr().err.startswith("supply-env: error: unknown command evalute; did you mean evaluate?")
    assert cli.main(["--verison"]) == 2
    assert capsys.readouterr().err.startswith("supply-env: error: unknown flag --verison; did you mean --version?")


@pytest.mark.parametrize(
    "command, argv, message",
    [
        ("train", ["--gamma", "1.5"], "--gamma must be in (0, 1], got 1.5"),
        ("train", ["--n-steps", "many"], "--n-steps: invalid literal for int() with base 10: 'many'"),
        ("train", ["--scenario", "nowhere"], "--scenario must be one of"),
        ("evaluate", ["--episodes", "0"], "--episodes must be a positive integer, got 0"),
        ("evaluate", ["--resume", "--overwrite"], "--overwrite cannot be combined with resume, got True"),
        ("reproduce", ["--trials", "0"], "--trials must be >= 1, got 0"),
        ("reproduce", ["--parts", "fig9"], "invalid choice 'fig9' for argument '--parts'"),
    ],
)
def test_errors_name_the_flag_without_config_prefixes(capsys, command, argv, message):
    assert cli.main([command, *argv]) == 2
    err = one_error_line(capsys, command)
    assert message in err and "Config." not in err and "Config:" not in err


def test_yaml_values_are_read_as_flags_and_errors_name_the_file(tmp_path):
    good = tmp_path / "good.yml"
    good.write_text(
        "defaults:\n  n_epochs: 3\npaper1:\n  learning_rate: 3e-4\n  net_arch: [32, 16]\n  target_kl: null\n"
    )
    assert config.load_hyperparams("paper1", str(good)) == {
        "n_epochs": 3,
        "learning_rate": 3e-4,  # "3e-4" is a string in YAML 1.1
        "net_arch": [32, 16],
        "target_kl": None,
    }
    bad = tmp_path / "bad.yml"
    bad.write_text("paper1:\n  n_epochs: many\n")
    with pytest.raises(config.ConfigError, match=r"bad.yml \[paper1\]: n_epochs: invalid literal for int"):
        config.load_hyperparams("paper1", str(bad))
    bad.write_text("paper1:\n  seed: null\n")
    with pytest.raises(config.ConfigError, match=r"bad.yml \[paper1\]: seed must not be None"):
        config.load_hyperparams("paper1", str(bad))


def test_flags_override_the_yaml_which_overrides_the_defaults(tmp_path):
    recipe = tmp_path / "r.yml"
    recipe.write_text("paper1:\n  n_epochs: 4\n  n_steps: 64\n")
    cfg = train.parse_args(["--hyperparams", str(recipe), "--n_epochs", "2"])
    assert (cfg.n_epochs, cfg.n_steps, cfg.batch_size) == (2, 64, config.TrainConfig.batch_size)


def test_reproduce_help_shows_the_defaults(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["reproduce", "--help"])
    assert info.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for default in ("(default: 50)", "(default: 16.0)", "(default: fig2 fig3 hardware safety)", "(default: results)"):
        assert default in text


def _field_docs(cls: type) -> dict[str, str]:
    """The string literal written under each field of ``cls`` (the source tyro reads)."""
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body  # type: ignore[attr-defined]
    return {
        node.target.id: " ".join(nxt.value.value.split())
        for node, nxt in zip(body, body[1:])
        if isinstance(node, ast.AnnAssign)
        and isinstance(node.target, ast.Name)
        and isinstance(nxt, ast.Expr)
        and isinstance(nxt.value, ast.Constant)
    }


@pytest.mark.parametrize(
    "cls, command",
    [(config.TrainConfig, "train"), (config.EvalConfig, "evaluate"), (reproduce.Config, "reproduce")],
)
def test_every_field_is_a_flag_with_its_docstring_in_the_help(capsys, monkeypatch, cls, command):
    monkeypatch.setenv("COLUMNS", "100000")  # one row per flag
    docs = _field_docs(cls)
    assert set(docs) == {f.name for f in dataclasses.fields(cls)} and all(docs.values())
    with pytest.raises(SystemExit):
        cli.main([command, "--help"])
    text = " ".join(capsys.readouterr().out.replace("│", " ").split())
    for name, doc in docs.items():
        assert f"--{name.replace('_', '-')}" in text and doc in text, name


@pytest.mark.parametrize(
    "cls, names",
    [
        (config.TrainConfig, SCENARIO_NAMES),
        (config.EvalConfig, SCENARIO_NAMES + HELD_OUT_NAMES),
        (RenderConfig, SCENARIO_NAMES + HELD_OUT_NAMES),
    ],
)
def test_the_scenario_help_names_every_scenario(cls, names):
    """tyro prints the docstrings as written, so they list the names by hand: none may be missing."""
    doc = _field_docs(cls)["scenario"]
    missing = [name for name in names if not re.search(rf"(?<![\w-]){re.escape(name)}(?![\w-])", doc)]
    assert not missing, f"{cls.__name__}.scenario's docstring does not name {missing}"
