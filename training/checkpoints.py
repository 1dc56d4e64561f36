"""Resumable training checkpoints and logs that a resumed run appends to.

A checkpoint ``<run>/checkpoints/ppo_<t>`` is ``.zip`` (``PPO.save``), ``.vecnormalize.pkl``
and ``.npz`` (the statistics, the latter read without pickle, `model_files`), ``.state.pkl``
(what SB3 leaves out: env copies, random states, pending log values, schedules, log row
counts) and, written last, ``.json`` (metadata and the files' sha256): a checkpoint is
complete when its ``.json`` exists and the digests match. Checkpoints are taken between PPO
iterations, so a resumed run replays the uninterrupted one exactly; its logs are cut back to
the checkpoint first (docs/training.md, "What a checkpoint holds").
"""

from __future__ import annotations

import hashlib
import io
import json
import pickle
import random
import re
import sys
from pathlib import Path
from typing import Any, NamedTuple

import cloudpickle
import numpy as np
from stable_baselines3.common.logger import CSVOutputFormat, Logger, TensorBoardOutputFormat, make_output_format

from supply_env.utils.files import (
    atomic_write_bytes,
    atomic_write_text,
    complete_lines,
    load_json_bounded,
    remove_temporaries,
)

from .config import ConfigError
from .model_files import DIGESTS_KEY, POLICY_KEY, VECNORM_ARRAYS_SUFFIX, array_form, sha256_file
from .runs import csv_rows

MODEL_SUFFIX = ".zip"
VECNORM_SUFFIX = ".vecnormalize.pkl"
STATE_SUFFIX = ".state.pkl"
META_SUFFIX = ".json"
STATE_VERSION = 1
CHECKPOINT_NAME = re.compile(r"^ppo_(\d+)(_bc)?\.json$")
WALL_CLOCK_COLUMNS = ("time/fps", "time/time_elapsed")
"""progress.csv columns that measure wall-clock time (they differ between any two runs)."""


class AppendingCSVOutputFormat(CSVOutputFormat):
    """SB3's CSV log, continued when the file exists (its header gives the known columns).

    New columns are added in sorted order (SB3 adds them in set order, which differs
    between processes), and ``rows`` counts the data rows for the checkpoints.
    """

    def __init__(self, filename: str):
        path = Path(filename)
        lines = complete_lines(path)
        if lines:
            self.file = open(path, "r+")  # noqa: SIM115 (closed by close())
            self.file.seek(0, 2)
            self.keys = lines[0].split(",")
        else:
            self.file = open(path, "w+")  # noqa: SIM115
            self.keys = []
        self.rows = max(len(lines) - 1, 0)
        self.separator = ","
        self.quotechar = '"'

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, tuple[str, ...]], step: int = 0) -> None:
        shown = {k for k in key_values if "csv" not in (key_excluded.get(k) or ())}
        extra = sorted(shown - set(self.keys))
        if extra:  # SB3 rewrites the header and pads the old rows: do it in a fixed order
            self.file.seek(0)
            lines = self.file.readlines()
            self.keys.extend(extra)
            self.file.seek(0)
            self.file.write(",".join(self.keys) + "\n")
            for line in lines[1:]:
                self.file.write(line[:-1] + self.separator * len(extra) + "\n")
            self.file.truncate()
        super().write(key_values, key_excluded, step)
        self.rows += 1


class PurgingTensorBoardOutputFormat(TensorBoardOutputFormat):
    """SB3's TensorBoard output with ``purge_step``: events of a killed run at steps
    >= ``purge_step`` are hidden, so the resumed run's events replace them."""

    def __init__(self, folder: str, purge_step: int | None):
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(log_dir=folder, purge_step=purge_step)
        self._is_closed = False


class RunLogger(Logger):
    """SB3's logger with the iteration count and elapsed time continued across resumes
    (SB3's ``learn`` counts both from 0 at every call)."""

    def __init__(self, folder: str, output_formats: list[Any], iterations: int = 0, elapsed: float = 0.0):
        super().__init__(folder=folder, output_formats=output_formats)
        self.iteration_offset = iterations
        self.elapsed_offset = elapsed
        self.iterations = iterations
        self.elapsed = elapsed

    def record(self, key: str, value: Any, exclude: Any = None) -> None:
        if key == "time/iterations":
            value = self.iterations = self.iteration_offset + int(value)
        elif key == "time/time_elapsed":
            value = self.elapsed_offset + value
            self.elapsed = float(value)
        super().record(key, value, exclude)

    def pending(self) -> dict[str, Any]:
        """Values recorded but not yet dumped (PPO's update statistics wait for the next dump)."""
        return {
            "name_to_value": dict(self.name_to_value),
            "name_to_count": dict(self.name_to_count),
            "name_to_excluded": dict(self.name_to_excluded),
        }

    def restore_pending(self, pending: dict[str, Any]) -> None:
        self.name_to_value.update(pending["name_to_value"])
        self.name_to_count.update(pending["name_to_count"])
        self.name_to_excluded.update(pending["name_to_excluded"])

    def csv_rows(self) -> int:
        return next((f.rows for f in self.output_formats if isinstance(f, AppendingCSVOutputFormat)), 0)


def make_logger(run_dir: Path, tensorboard: bool, verbose: int, state: dict[str, Any] | None) -> RunLogger:
    """progress.csv (appended), TensorBoard events in <run>/tb, stdout if verbose; continued
    from a checkpoint's ``state`` when resuming."""
    outputs: list[Any] = [AppendingCSVOutputFormat(str(run_dir / "progress.csv"))]
    if tensorboard:
        purge = None if state is None else state["num_timesteps"] + 1  # its own dump at t was written
        outputs.append(PurgingTensorBoardOutputFormat(str(run_dir / "tb"), purge))
    if verbose:
        outputs.append(make_output_format("stdout", str(run_dir)))
    if state is None:
        return RunLogger(str(run_dir), outputs)
    logger = RunLogger(str(run_dir), outputs, state["logger"]["iterations"], state["logger"]["elapsed"])
    logger.restore_pending(state["logger"]["pending"])
    return logger


def env_keeps_state(venv: Any) -> bool:
    """Whether pickling the env copies keeps their state. Envs built on gymnasium's
    ``EzPickle`` (MPE2) pickle their constructor arguments only and come back fresh."""
    from gymnasium.utils import EzPickle

    for env in getattr(venv.unwrapped, "envs", []):
        layer = env
        for _ in range(20):  # walk the wrapper chain (PettingZoo wrappers: .env / .aec_env)
            if isinstance(layer, EzPickle):
                return False
            layer = getattr(layer, "env", None) or getattr(layer, "aec_env", None)
            if layer is None:
                break
    return True


def capture_state(model: Any, run_dir: Path, callbacks: dict[str, Any]) -> dict[str, Any]:
    """Everything beyond ``PPO.save`` that the continuation from this moment needs."""
    import torch

    venv = model.get_env()
    inner = venv.unwrapped
    vecnorm = model.get_vec_normalize_env()
    exact = env_keeps_state(venv)
    logger = model.logger
    return {
        "version": STATE_VERSION,
        "num_timesteps": int(model.num_timesteps),
        "env": cloudpickle.dumps(inner) if exact else None,
        "env_seeds": list(getattr(inner, "_seeds", [])),
        "env_options": list(getattr(inner, "_options", [])),
        "vecnorm_returns": None if vecnorm is None else np.array(vecnorm.returns, copy=True),
        "rng": {
            "python": random.getstate(),
            "numpy": np.random.get_state(),
            "torch": torch.get_rng_state(),
        },
        "logger": {
            "pending": logger.pending() if isinstance(logger, RunLogger) else {},
            "iterations": getattr(logger, "iterations", 0),
            "elapsed": getattr(logger, "elapsed", 0.0),
        },
        "log_rows": {
            "progress.csv": logger.csv_rows() if isinstance(logger, RunLogger) else 0,
            "eval.csv": csv_rows(run_dir / "eval.csv"),
        },
        "callbacks": dict(callbacks),
    }


class CheckpointFiles(NamedTuple):
    """A checkpoint as of one moment, not yet written: its files' bytes (suffix -> bytes) and the
    network's description for loading without pickle (None where the model has none)."""

    files: dict[str, bytes]
    policy_spec: dict[str, Any] | None


def checkpoint_files(model: Any, state: dict[str, Any] | None) -> CheckpointFiles:
    """The checkpoint's files as of now: ``.zip``, ``.vecnormalize.pkl`` and its array form
    ``.vecnormalize.npz`` (if the env normalises), ``.state.pkl`` (if ``state``)."""
    files: dict[str, bytes] = {}
    buffer = io.BytesIO()
    model.save(buffer)
    files[MODEL_SUFFIX] = buffer.getvalue()
    vecnorm = model.get_vec_normalize_env()
    if vecnorm is not None:
        files[VECNORM_SUFFIX] = pickle.dumps(vecnorm)  # what VecNormalize.save writes
    spec, arrays = array_form(model)  # what evaluation reads without unpickling (model_files.py)
    if arrays is not None:
        files[VECNORM_ARRAYS_SUFFIX] = arrays
    if state is not None:
        files[STATE_SUFFIX] = cloudpickle.dumps(state)
    return CheckpointFiles(files, spec)


def write_checkpoint(stem: Path, checkpoint: CheckpointFiles, meta: dict[str, Any]) -> Path:
    """Write the `checkpoint_files` as ``<stem><suffix>`` and, last, ``<stem>.json`` with their
    digests and the network's description; each file atomically. Returns the ``.zip`` path."""
    for suffix, data in checkpoint.files.items():
        atomic_write_bytes(str(stem) + suffix, data)
    digests = {suffix: hashlib.sha256(data).hexdigest() for suffix, data in checkpoint.files.items()}
    spec = checkpoint.policy_spec
    meta = meta | ({} if spec is None else {POLICY_KEY: spec})
    atomic_write_text(str(stem) + META_SUFFIX, json.dumps(meta | {DIGESTS_KEY: digests}, indent=2) + "\n")
    return Path(str(stem) + MODEL_SUFFIX)


def save_checkpoint(model: Any, stem: Path, meta: dict[str, Any], state: dict[str, Any] | None) -> Path:
    """Write ``<stem>.zip``, ``.vecnormalize.pkl``, ``.state.pkl`` (if ``state``) and, last,
    ``.json`` with their digests (`write_checkpoint`). Returns the ``.zip`` path."""
    return write_checkpoint(stem, checkpoint_files(model, state), meta)


def _digests(stem: Path) -> dict[str, str] | None:
    meta_path = Path(str(stem) + META_SUFFIX)
    if not meta_path.is_file():
        return None
    try:
        return load_json_bounded(meta_path, what="checkpoint metadata").get(DIGESTS_KEY)
    except ValueError:  # not JSON, or past a limit (json.JSONDecodeError is a ValueError)
        return None


def files_intact(stem: Path) -> bool:
    """``<stem>.json`` exists and the sha256 of every file it lists matches."""
    digests = _digests(stem) or {}
    paths = {Path(str(stem) + suffix): digest for suffix, digest in digests.items()}
    return bool(paths) and all(path.is_file() and sha256_file(path) == digest for path, digest in paths.items())


def is_complete(stem: Path) -> bool:
    """A resumable checkpoint: intact (`files_intact`) and with a state file."""
    return STATE_SUFFIX in (_digests(stem) or {}) and files_intact(stem)


def checkpoint_stems(run_dir: Path) -> list[tuple[int, Path]]:
    """``(timesteps, stem)`` of the run's checkpoint files, in training order."""
    folder = run_dir / "checkpoints"
    if not folder.is_dir():
        return []
    found = []
    for path in folder.iterdir():
        match = CHECKPOINT_NAME.match(path.name)
        if match:
            # the warm-start checkpoint ppo_0_bc comes before every PPO checkpoint
            found.append(((int(match.group(1)), match.group(2) is None), path.with_suffix("")))
    return [(key[0], stem) for key, stem in sorted(found)]


def latest_complete(run_dir: Path) -> Path | None:
    """Stem of the latest complete checkpoint of ``run_dir``, or None."""
    remove_temporaries(run_dir / "checkpoints")
    for _, stem in reversed(checkpoint_stems(run_dir)):
        if is_complete(stem):
            return stem
    return None


def remove_later(run_dir: Path, stem: Path) -> list[Path]:
    """Delete the checkpoints written after ``stem`` (a killed run's future, which the resumed
    run writes again); returns the removed stems."""
    stems = [s for _, s in checkpoint_stems(run_dir)]
    later = stems[stems.index(stem) + 1 :] if stem in stems else []
    for s in later:
        for suffix in (META_SUFFIX, MODEL_SUFFIX, VECNORM_SUFFIX, STATE_SUFFIX):
            Path(str(s) + suffix).unlink(missing_ok=True)
    return later


def load_state(stem: Path) -> dict[str, Any]:
    """The ``.state.pkl`` of a checkpoint."""
    path = Path(str(stem) + STATE_SUFFIX)
    if not path.is_file():
        raise ConfigError(f"TrainConfig.resume: checkpoint {str(stem)!r} has no {STATE_SUFFIX} (not resumable)")
    state = pickle.loads(path.read_bytes())
    if state.get("version") != STATE_VERSION:
        raise ConfigError(
            f"TrainConfig.resume: {path} has state version {state.get('version')!r}, expected {STATE_VERSION}"
        )
    return state


def restore_env(state: dict[str, Any], fresh: Any) -> Any:
    """The checkpoint's env copies (with their state), or ``fresh`` if they were not saved."""
    if state.get("env") is None:
        print(
            "note: this env does not pickle its state (EzPickle); the resumed run starts new "
            "episodes, so it is not an exact continuation",
            file=sys.stderr,
        )
        return fresh
    fresh.close()
    return pickle.loads(state["env"])


def restore_random_state(model: Any, state: dict[str, Any]) -> None:
    """After ``PPO.load`` (which reseeds everything): the env's pending seeds and the random
    states of Python, NumPy and torch as they were at the checkpoint."""
    import torch

    inner = model.get_env().unwrapped
    if state.get("env") is not None:
        inner._seeds = list(state["env_seeds"])
        inner._options = list(state["env_options"])
    vecnorm = model.get_vec_normalize_env()
    if vecnorm is not None and state["vecnorm_returns"] is not None:
        vecnorm.returns = np.array(state["vecnorm_returns"], copy=True)
    random.setstate(state["rng"]["python"])
    np.random.set_state(state["rng"]["numpy"])
    torch.set_rng_state(state["rng"]["torch"])
