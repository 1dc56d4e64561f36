"""``supply-env train``: train one PPO policy shared by every robot (parameter sharing).

Read top to bottom: parse the typed config (defaults < hyperparams YAML < flags, or with
``--resume`` the run's saved config), then hand it to the backend it names: ``sb3``
(stable-baselines3 in this process, `training.sb3_backend`) or ``rllib`` (Ray RLlib,
`training.rllib_backend`). Both write the run folder of `training.runs` and honour or refuse
every TrainConfig field (their ``HONOURED`` and ``UNSUPPORTED``).

    supply-env train --scenario paper1 --total-timesteps 2000000
    python -m supply_env.training.train --scenario mpe2_simple_spread --total-timesteps 20000
"""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import Any

from supply_env.utils.files import load_yaml_bounded

from .config import (
    ConfigError,
    TrainConfig,
    from_mapping,
    load_hyperparams,
    parse,
    validate_train,
)
from .runs import next_commands

RESUME_MAY_CHANGE = (
    *("total_timesteps", "progress_bar", "verbose", "resume", "overwrite", "out_dir", "run_name"),
    *("ray_address", "num_env_runners", "num_envs_per_env_runner"),  # rllib: where and how widely it samples
)
"""Fields a resumed run may take from the command line; every other one comes from its config.yaml."""


def resumed_run_folder(resume: str, out_dir: str, run_name: str | None) -> Path:
    """The run folder a ``--resume`` value names ("auto": <out_dir>/<run_name>)."""
    if resume == "auto":
        if run_name is None:
            raise ConfigError("TrainConfig.resume='auto' needs --run-name (the run folder to continue)")
        return Path(out_dir) / run_name
    path = Path(resume)
    return path if path.is_dir() else path.parent.parent  # <run>/checkpoints/ppo_<t>.zip


def resumed_layer(cli: dict[str, Any]) -> dict[str, Any] | None:
    """The saved config of the run ``cli['resume']`` continues (None: "auto" with no run yet).
    Flags other than `RESUME_MAY_CHANGE` must agree with it."""
    out_dir = cli.get("out_dir", TrainConfig.out_dir)
    run_dir = resumed_run_folder(cli["resume"], out_dir, cli.get("run_name"))
    config = run_dir / "config.yaml"
    if not config.is_file():
        if cli["resume"] == "auto" and not (run_dir.is_dir() and any(run_dir.iterdir())):
            return None  # nothing to continue: a new run
        raise ConfigError(f"TrainConfig.resume: {str(run_dir)!r} is not a run folder (no config.yaml)")
    if cli["resume"] != "auto":  # the folder is named by the path; flags may only repeat it
        if "out_dir" in cli and Path(cli["out_dir"]).resolve() != run_dir.parent.resolve():
            raise ConfigError(
                f"TrainConfig.out_dir: {cli['out_dir']!r} is not the resumed run's {str(run_dir.parent)!r}"
            )
        if "run_name" in cli and cli["run_name"] != run_dir.name:
            raise ConfigError(f"TrainConfig.run_name: {cli['run_name']!r} is not the resumed run's {run_dir.name!r}")
    saved = from_mapping(TrainConfig, load_yaml_bounded(config, what="run config") or {}, str(config))
    for key, value in cli.items():
        if key not in RESUME_MAY_CHANGE and saved.get(key) != value:
            raise ConfigError(
                f"TrainConfig.{key}: a resumed run keeps its configuration ({saved.get(key)!r} in {config}), "
                f"got {value!r}"
            )
    return saved | {"out_dir": str(run_dir.parent), "run_name": run_dir.name}


def parse_args(argv: list[str] | None = None) -> TrainConfig:
    """TrainConfig from the command line, with the scenario's YAML hyperparameters underneath
    (or, with ``--resume``, the resumed run's saved configuration)."""
    argv = sys.argv[1:] if argv is None else list(argv)

    def layer(cli: dict[str, Any]) -> dict[str, Any]:
        if cli.get("resume") is not None:
            saved = resumed_layer(cli)
            if saved is not None:
                return saved
        scenario = cli.get("scenario", TrainConfig.scenario)
        return load_hyperparams(scenario, cli.get("hyperparams"))

    description = (__doc__ or "").split("\n\n")[0] + (
        " Defaults shown are those of the --scenario (and --hyperparams) given: the dataclass defaults "
        "overridden by the scenario's entry of training/hyperparams/ppo.yml."
    )
    return validate_train(parse(TrainConfig, argv, prog="supply-env train", description=description, layers=layer))


def train(cfg: TrainConfig, command: str = "") -> Path:
    """Run one training of ``cfg.backend`` (or continue an interrupted one); return the run folder."""
    if cfg.backend == "rllib":
        from .rllib_backend import train as train_rllib  # imports ray (the rllib extra)

        return train_rllib(cfg, command=command)
    from .sb3_backend import train as train_sb3

    return train_sb3(cfg, command=command)


def main(argv: list[str] | None = None) -> int:
    """Console entry point (``supply-env train ...``); returns the exit status."""
    cfg = parse_args(argv)
    command = shlex.join(["supply-env", "train", *(sys.argv[1:] if argv is None else argv)])
    run_dir = train(cfg, command=command)
    print(f"run folder: {run_dir}")
    commands = next_commands(cfg, run_dir)
    if commands:
        print("next:\n" + "\n".join(f"  {c}" for c in commands))
    return 0


if __name__ == "__main__":  # through the console script's error handling (one line, exit 2)
    from supply_env.cli import main as cli_main

    raise SystemExit(cli_main(["train", *sys.argv[1:]]))
