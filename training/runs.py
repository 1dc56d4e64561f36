"""The run folder, its metadata, its logs and its schedules, for every training backend.

`supply-env train` writes one folder per run, whichever library trains (``sb3_backend.py``,
``rllib_backend.py``)::

    config.yaml            resolved TrainConfig (every field)
    command.txt            every command line the run was started or resumed with
    progress.csv, tb/      one row / TensorBoard scalars per update, appended to on resume
    eval.csv               periodic held-out evaluation (`append_eval_row`), appended to on resume
    eval_reference.csv     the scripted policies on the same held-out episodes (`reference_levels`)
    checkpoints/           the backend's resumable checkpoints
    model...               the final model and its metadata (`model_metadata`)
    learning_curves.png

A run folder is never silently reused: an existing ``--run-name`` is an error unless
``--resume`` (continue it) or ``--overwrite`` (delete it and start again).

Checkpoints and periodic evaluations follow a `Schedule` in timesteps (one robot slot of one
env step); both backends count them alike. A run shorter than `EVALUATIONS_AT_LEAST` times its
``eval_freq`` evaluates more often (`eval_every`), so that a short try still draws a curve.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime as _dt
import json
import shlex
import signal
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from supply_env.utils.files import atomic_write_text, complete_lines, remove_tree

from .config import ConfigError, TrainConfig

LOG_FILES = ("progress.csv", "eval.csv")
"""Logs cut back to their checkpoint's row count on resume (header + rows)."""

REPOSITORY = Path(__file__).resolve().parent.parent
"""The repository (or installed package) root: metadata paths are recorded relative to it."""

PATH_FIELDS = ("out_dir", "hyperparams", "init_from", "resume")
"""TrainConfig fields holding a file-system path (recorded relative to `REPOSITORY`, or None)."""


def run_folder(cfg: TrainConfig, kind: str) -> Path:
    """``<out_dir>/<run_name>``; without a run name ``<scenario>__<kind>__<seed>__<UTC time>``."""
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    return Path(cfg.out_dir) / (cfg.run_name or f"{Path(cfg.scenario).stem}__{kind}__{cfg.seed}__{stamp}")


def start_run_folder(cfg: TrainConfig, run_dir: Path) -> None:
    """Create ``run_dir`` for a new run. An existing non-empty folder is refused, or emptied
    with ``--overwrite``; with ``--resume`` it holds no run yet."""
    if cfg.resume is None and run_dir.is_dir() and any(run_dir.iterdir()):
        if not cfg.overwrite:
            raise ConfigError(
                f"TrainConfig.run_name: run folder {str(run_dir)!r} already exists; add --resume auto to "
                "continue it, --overwrite to replace it, or choose another --run-name"
            )
        remove_tree(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)


def record_invocation(cfg: TrainConfig, run_dir: Path, command: str) -> None:
    """config.yaml (the resolved config, rewritten) and command.txt (one entry per start or resume)."""
    saved = dataclasses.asdict(cfg) | {"resume": None, "overwrite": False}
    atomic_write_text(run_dir / "config.yaml", yaml.safe_dump(saved, sort_keys=False))
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    previous = (run_dir / "command.txt").read_text() if (run_dir / "command.txt").is_file() else ""
    entry = f"{command or shlex.join(sys.argv)}\n# {stamp} process: {shlex.join(sys.argv)}\n"
    atomic_write_text(run_dir / "command.txt", previous + entry)


DEPENDENT_FIELDS = {
    **{name: "bc_teacher" for name in ("bc_rounds", "bc_episodes", "bc_epochs", "bc_learning_rate", "bc_log_std")},
    "init_log_std": "init_from",
    "set_centroid_gain": "policy_arch",
    "residual_lloyd": "policy_arch",
    "residual_gain_bins": "policy_arch",
    "residual_gain_noise": "policy_arch",
}
"""Fields that act only together with another one (their docstrings say so): a backend honours
or refuses them by honouring or refusing that one."""


def refuse_unsupported(cfg: TrainConfig, backend: str, unsupported: dict[str, tuple[Any, str]], other: str) -> None:
    """A one-line ConfigError naming the first field of ``unsupported`` (name -> (the only value
    ``backend`` accepts, why)) that ``cfg`` sets to anything else; ``other`` is the backend that
    has it."""
    for name, (neutral, why) in unsupported.items():
        if getattr(cfg, name) != neutral:
            raise ConfigError(
                f"TrainConfig.{name}={getattr(cfg, name)!r} is not used by the {backend} backend ({why}); "
                f"set it to {neutral!r} or use --backend {other}"
            )


def repository_path(path: str | Path | None) -> str | None:
    """``path`` relative to `REPOSITORY` (POSIX separators), or None for no path or one outside
    it: a model's metadata names no folder of the machine it was trained on."""
    if path is None:
        return None
    try:
        return Path(path).resolve().relative_to(REPOSITORY).as_posix()
    except ValueError:
        return None


def model_metadata(cfg: TrainConfig, num_timesteps: int, training_seeds: Sequence[int]) -> dict[str, Any]:
    """What evaluation needs to rebuild the training env (`envs.ENV_ARGUMENTS`), and where the
    model came from: the resolved config, no machine path (`PATH_FIELDS` made `repository_path`)."""
    from .envs import ENV_ARGUMENTS

    saved = dataclasses.asdict(cfg) | {"resume": None, "overwrite": False}
    return {
        "algo": "ppo",
        **{name: getattr(cfg, name) for name in ENV_ARGUMENTS},
        "roster": cfg.env_kwargs.get("roster", "fixed"),
        "seed": cfg.seed,
        "num_timesteps": int(num_timesteps),
        "training_seeds": [int(s) for s in training_seeds],
        "config": saved | {name: repository_path(saved[name]) for name in PATH_FIELDS},
    }


def csv_rows(path: Path) -> int:
    """Data rows of a CSV log (complete lines after the header)."""
    return max(len(complete_lines(path)) - 1, 0)


def truncate_csv(path: Path, rows: int) -> None:
    """Keep the header and the first ``rows`` data rows of ``path`` (atomically; 0: delete it)."""
    lines = complete_lines(path)
    if not lines:
        return
    if rows == 0:
        path.unlink()
        return
    if len(lines) - 1 < rows:
        raise ConfigError(f"{path} has {len(lines) - 1} rows, fewer than the {rows} its checkpoint recorded")
    atomic_write_text(path, "\n".join(lines[: rows + 1]) + "\n")


def cut_logs(run_dir: Path, rows: dict[str, int] | None) -> None:
    """Cut `LOG_FILES` back to a checkpoint's ``log_rows`` (None: a new run; tb/ goes too)."""
    for name in LOG_FILES:
        truncate_csv(run_dir / name, (rows or {}).get(name, 0))
    if rows is None:
        remove_tree(run_dir / "tb")


def log_rows(run_dir: Path) -> dict[str, int]:
    """Data rows of each of `LOG_FILES` (what a checkpoint records, to cut back to on resume)."""
    return {name: csv_rows(run_dir / name) for name in LOG_FILES}


def append_csv(path: Path, row: dict[str, Any]) -> None:
    """One row, with the header if the file is new."""
    new = not path.is_file()
    with open(path, "a", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(row), lineterminator="\n")
        if new:
            writer.writeheader()
        writer.writerow(row)


def evaluation_rows(entry: Any, cfg: TrainConfig, env_cache: dict[str, Any]) -> list[dict[str, Any]]:
    """The periodic evaluation's episodes (seeds ``eval_seed + e``, ``eval_episodes`` of them)
    of the policy ``entry`` (an `evaluate.PolicyEntry`) on the training env's layout, through
    `evaluate.run_episodes` (all as copies of one vector env where it applies, else one
    ParallelEnv episode after the other, that env kept in ``env_cache``)."""
    from .evaluate import run_episodes

    seeds = [cfg.eval_seed + e for e in range(cfg.eval_episodes)]
    return run_episodes(entry, cfg.scenario, cfg.max_cycles, cfg.env_kwargs, seeds, len(seeds), env_cache=env_cache)


def append_eval_row(run_dir: Path, cfg: TrainConfig, timesteps: int, rows: list[dict[str, Any]]) -> dict[str, float]:
    """One eval.csv row from the periodic evaluation's episode ``rows`` (seeds ``eval_seed + e``);
    returns the logged scalars ``eval/final_J`` and ``eval/mean_J`` (medians over the episodes)."""
    final = float(np.median([r["J_final"] for r in rows]))
    mean = float(np.median([r["J_mean"] for r in rows]))
    row = {"timesteps": timesteps, "final_J_median": repr(final), "mean_J_median": repr(mean)}
    row |= {f"final_J_{cfg.eval_seed + e}": repr(r["J_final"]) for e, r in enumerate(rows)}
    append_csv(run_dir / "eval.csv", row)
    return {"eval/final_J": final, "eval/mean_J": mean}


REFERENCE_POLICIES = ("qp", "lloyd")
"""Scripted policies whose median J on the periodic-evaluation episodes a run is measured against."""

REFERENCE_FILE = "eval_reference.csv"


def reference_levels(cfg: TrainConfig, run_dir: Path) -> dict[str, tuple[float, float]]:
    """policy -> (median final J, median episode-mean J) of the `REFERENCE_POLICIES` on the
    periodic evaluation's episodes (`evaluation_rows`, the training env's layout and keywords):
    the levels the learned policy's eval/final_J is read against. Computed once per run into
    ``<run>/eval_reference.csv`` (the columns of an evaluation's summary.csv, so
    ``curves.read_references`` reads it) and read from there on resume. Empty for an env the
    scripted controllers do not drive (MPE2) or with ``eval_freq`` 0."""
    from .config import is_supply_scenario
    from .curves import read_references
    from .evaluate import PolicyEntry

    path = run_dir / REFERENCE_FILE
    if not cfg.eval_freq or not is_supply_scenario(cfg.scenario):
        return {}
    if path.is_file():
        return read_references(path)
    print(
        f"evaluation: running {', '.join(REFERENCE_POLICIES)} on those episodes to compare with "
        f"(once per run: {REFERENCE_FILE})",
        file=sys.stderr,
    )
    levels = {}
    for name in REFERENCE_POLICIES:
        rows = evaluation_rows(PolicyEntry("scripted", spec=name), cfg, {})
        levels[name] = (float(np.median([r["J_final"] for r in rows])), float(np.median([r["J_mean"] for r in rows])))
    header = "policy,final_J_median,mean_J_median\n"
    atomic_write_text(path, header + "".join(f"{n},{f!r},{m!r}\n" for n, (f, m) in levels.items()))
    return levels


def eval_line(timesteps: int, scalars: dict[str, float], references: dict[str, tuple[float, float]]) -> str:
    """One line on a periodic evaluation: the learned policy's median final J and the
    reference levels on the same episodes."""
    against = ", ".join(f"{name} {final:.4g}" for name, (final, _) in references.items())
    return f"eval at {timesteps} timesteps: final J {scalars['eval/final_J']:.4g}" + (
        f" (same episodes: {against}; lower is better)" if against else " (lower is better)"
    )


def next_commands(cfg: TrainConfig, run_dir: Path) -> list[str]:
    """What to run after a training: evaluate its final model against the scripted policies on
    the scenario it was trained on (with its env keywords, the quadrature accuracy aside), and
    look at its logs in TensorBoard."""
    commands = []
    model = run_dir if cfg.backend == "rllib" else run_dir / "model.zip"  # an RLlib run's folder is its model
    if (run_dir / "model.json").is_file() and model.exists():
        words = ["supply-env", "evaluate", "--policies", str(model), *REFERENCE_POLICIES, "--scenario", cfg.scenario]
        kwargs = {k: v for k, v in cfg.env_kwargs.items() if k != "tau"}
        if kwargs:
            words += ["--env-kwargs", json.dumps(kwargs)]
        commands.append(shlex.join([*words, "--out-dir", str(run_dir / "eval")]))
    if (run_dir / "tb").is_dir():
        commands.append(shlex.join(["tensorboard", "--logdir", str(run_dir / "tb")]))
    return commands


@dataclass
class Schedule:
    """Every ``every`` timesteps (0: never), the first time at ``next_at``."""

    every: int
    next_at: int

    @classmethod
    def after(cls, every: int, timesteps: int) -> Schedule:
        """The schedule of a run resumed at ``timesteps``: due next at the multiple of ``every`` above it."""
        return cls(every, (timesteps // every + 1) * every if every else 0)

    def due(self, timesteps: int) -> bool:
        """True once ``timesteps`` has reached the next time; the next time is then the first
        multiple step beyond ``timesteps`` (a long update skips the times it passed)."""
        if not self.every or timesteps < self.next_at:
            return False
        while self.next_at <= timesteps:
            self.next_at += self.every
        return True


EVALUATIONS_AT_LEAST = 4
"""Periodic evaluations (after the one at the start) a run of any length gets at least, as far
as its iterations allow (`eval_every`)."""


def eval_every(eval_freq: int, total_timesteps: int) -> int:
    """The evaluation interval of a run: ``eval_freq``, or for a run shorter than
    `EVALUATIONS_AT_LEAST` intervals ``total_timesteps // EVALUATIONS_AT_LEAST`` (0: never)."""
    if not eval_freq:
        return 0
    return max(min(eval_freq, total_timesteps // EVALUATIONS_AT_LEAST), 1)


def planned_end(total_timesteps: int, batch: int, start: int) -> int:
    """The timestep count a run ends at: it collects whole batches of ``batch`` timesteps."""
    return start + batch * -(-max(total_timesteps - start, 0) // batch)


def eval_plan_lines(cfg: TrainConfig, start: int) -> list[str]:
    """What the run prints about its periodic evaluation (`eval_every`): on which episodes,
    when, and whether a short run evaluates more often than ``eval_freq``."""
    every = eval_every(cfg.eval_freq, cfg.total_timesteps)
    if not every:
        return ["evaluation: none (eval_freq 0)"]
    last_seed = cfg.eval_seed + cfg.eval_episodes - 1
    seeds = f"seed {cfg.eval_seed}" if cfg.eval_episodes == 1 else f"seeds {cfg.eval_seed}-{last_seed}"
    start_at = "before training, " if start == 0 else ""
    lines = [
        f"evaluation: the deterministic policy on {cfg.eval_episodes} held-out episode"
        f"{'s' if cfg.eval_episodes != 1 else ''} ({seeds}) {start_at}at the first iteration boundary after every "
        f"{every} timesteps, and at the end (eval.csv, TensorBoard eval/)"
    ]
    if every < cfg.eval_freq:
        lines.append(
            f"note: eval_freq={cfg.eval_freq} gives fewer than {EVALUATIONS_AT_LEAST} evaluations in "
            f"total_timesteps={cfg.total_timesteps}: evaluating every {every} timesteps instead"
        )
    return lines


@contextmanager
def sigint_handled(handler: Any) -> Iterator[None]:
    """SIGINT goes to ``handler`` inside the block (main thread only; elsewhere signals cannot be
    handled anyway)."""
    try:
        previous = signal.signal(signal.SIGINT, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextmanager
def sigint_ignored() -> Iterator[None]:
    """No second Ctrl-C while the checkpoint of the first one is written."""
    with sigint_handled(signal.SIG_IGN):
        yield


@contextmanager
def sigint_deferred(notice: str | None = None) -> Iterator[None]:
    """A Ctrl-C inside the block raises KeyboardInterrupt only when the block is done, so that
    what it writes (a checkpoint, in memory or on disk) is whole (main thread only). With a
    ``notice``, the first Ctrl-C prints it and a second one raises at once."""
    caught: list[int] = []

    def handler(signum: int, frame: Any) -> None:
        caught.append(signum)
        if notice is None:
            return
        if len(caught) > 1:
            raise KeyboardInterrupt
        print(notice, file=sys.stderr, flush=True)

    with sigint_handled(handler):
        yield
    if caught:
        raise KeyboardInterrupt


def resume_command(run_dir: Path) -> str:
    """The command line that continues the run of ``run_dir`` from its latest complete checkpoint."""
    return shlex.join(["supply-env", "train", "--resume", str(run_dir)])


def report_interrupted(run_dir: Path, timesteps: int, saved: tuple[int, str] | None, before: str, which: str) -> None:
    """Say on stderr what a run stopped by Ctrl-C at ``timesteps`` saved (``saved``: the
    checkpoint's timesteps and name, None: nothing ``before`` the first one; ``which`` says
    which checkpoint it is) and the command that continues it (`resume_command`)."""
    if saved is None:
        print(f"interrupted at {timesteps} timesteps, before the first {before}: nothing saved", file=sys.stderr)
        print(f"start it again with: {resume_command(run_dir)}", file=sys.stderr)
        return
    print(
        f"interrupted at {timesteps} timesteps; saved checkpoint {saved[1]} ({saved[0]} timesteps, {which})",
        file=sys.stderr,
    )
    print(f"continue it with: {resume_command(run_dir)}", file=sys.stderr)
