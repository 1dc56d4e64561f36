"""``benchmarl:<checkpoint.pt>``: a BenchMARL experiment's checkpoint as a ``--policies`` entry.

The checkpoint is one of ``<experiment folder>/checkpoints/checkpoint_<frames>.pt`` of an
experiment on a `supply_env.benchmarl` task; `supply_env.benchmarl.BenchMARLPolicy` loads it
(BenchMARL unpickles it and the folder's ``config.pkl``: only checkpoints you trust) and acts
for every robot, batched over the copies of a vector env. Needs the ``benchmarl`` extra, which
lives in a venv of its own (docs/benchmarl.md).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from supply_env.utils.flags import ConfigError

from .model_files import sha256_file

PREFIX = "benchmarl:"


def is_benchmarl_spec(spec: Any) -> bool:
    """``spec`` (a ``--policies`` entry) names a BenchMARL checkpoint (``benchmarl:<path>``)."""
    return isinstance(spec, str) and spec.startswith(PREFIX)


def benchmarl_checkpoint(spec: str) -> Path:
    """The checkpoint file of ``benchmarl:<path>``, else a one-line `ConfigError`."""
    path = Path(spec[len(PREFIX) :])
    if not path.is_file():
        raise ConfigError(f"EvalConfig.policies: BenchMARL checkpoint {str(path)!r} does not exist")
    return path


def benchmarl_label(spec: str) -> str:
    """Table label: ``benchmarl:<experiment folder>/<checkpoint stem>``."""
    path = benchmarl_checkpoint(spec).resolve()
    return f"benchmarl:{path.parent.parent.name}/{path.stem}"


def benchmarl_digest(spec: str) -> str:
    """sha256 of the checkpoint file (evaluate reuses episodes only for the same weights)."""
    return sha256_file(benchmarl_checkpoint(spec))


def load_benchmarl_policy(spec: str, deterministic: bool = True) -> Any:
    """The `supply_env.benchmarl.BenchMARLPolicy` of ``benchmarl:<path>``."""
    path = benchmarl_checkpoint(spec)
    try:
        from supply_env.benchmarl import BenchMARLPolicy
    except ImportError as exc:
        raise ConfigError(f"EvalConfig.policies: {spec!r} needs the benchmarl extra ({exc})") from exc
    return BenchMARLPolicy(path, deterministic=deterministic)
