"""A policy trained by the RLlib backend (``rllib_backend.py``), for ``supply-env evaluate``.

``--policies`` takes an RLlib run folder (its final checkpoint ``model/``) or one checkpoint
folder of it (``checkpoints/rllib_<t>/``). Telling them apart needs no ray; loading one does
(the rllib extra). The checkpoint's shared RLModule acts for every robot, as in training:
the mean action (or a sample, ``deterministic=False``) of its Gaussian, mapped onto the action
space the way RLlib's env runners do (``[-1, 1]`` -> the box, clipped).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from supply_env.utils.files import load_json_bounded

from .config import ConfigError
from .model_files import sha256_file, stacked_call

FINAL = "model"
"""Folder of a run's final checkpoint."""

META = "supply_env.json"
"""File inside every checkpoint folder: what evaluation needs to rebuild the training env."""

SHARED = "shared"
"""Module id of the one policy every robot maps to."""

MODULE_PATH = ("learner_group", "learner", "rl_module")
"""Where RLlib's ``Algorithm.save_to_path`` puts the RLModules inside a checkpoint."""


def checkpoint_folder(spec: str | Path) -> Path:
    """The RLlib checkpoint folder ``spec`` names (a run folder: its final ``model/``; a file
    inside a checkpoint folder, such as the ``rllib_checkpoint.json`` RLlib writes: that
    folder); a one-line error if ``spec`` is not one."""
    path = Path(spec)
    if path.is_file():
        path = path.parent
    for folder in (path, path / FINAL):
        if (folder / META).is_file() and (folder / "rllib_checkpoint.json").is_file():
            return folder
    raise ConfigError(f"EvalConfig.policies: {str(spec)!r} is not an RLlib run folder or checkpoint")


def is_rllib_spec(spec: Any) -> bool:
    """``spec`` (a ``--policies`` entry) names an RLlib run folder or checkpoint."""
    try:
        return isinstance(spec, (str, Path)) and bool(checkpoint_folder(spec))
    except ConfigError:
        return False


def checkpoint_run_folder(checkpoint: Path) -> Path:
    """The run folder a checkpoint folder belongs to."""
    return checkpoint.parent if checkpoint.name == FINAL else checkpoint.parent.parent


def rllib_label(spec: str | Path) -> str:
    """Table label: ``rllib:<run folder>`` for a run's final model, ``rllib:<run>/<checkpoint>``."""
    folder = checkpoint_folder(spec).resolve()
    run = checkpoint_run_folder(folder).name
    return f"rllib:{run}" if folder.name == FINAL else f"rllib:{run}/{folder.name}"


def rllib_digest(spec: str | Path) -> str:
    """sha256 of the shared module's weights file in the checkpoint (evaluate's model digest:
    an evaluation's episodes are reused only for the same weights)."""
    folder = checkpoint_folder(spec)
    return sha256_file(folder.joinpath(*MODULE_PATH, SHARED, "module_state.pkl"))


class RLlibPolicy:
    """An RLlib RLModule (the shared one) acting for every robot.

    :param module: a torch RLModule of RLlib's PPO (e.g. the one `load_rllib_policy` reads from
        a checkpoint, or a running ``Algorithm.get_module("shared")``).
    :param deterministic: act with the Gaussian's mean (else sample from it, torch's RNG).
    :param meta: the checkpoint's `META` (scenario, env keywords), if it came from one.
    """

    def __init__(self, module: Any, deterministic: bool = True, meta: dict[str, Any] | None = None):
        import torch

        self.module = module
        self.torch = torch
        self.deterministic = deterministic
        self.meta: dict[str, Any] = dict(meta or {})
        self.path: Path | None = None  # the checkpoint folder, if loaded from one
        space = module.action_space
        self.low = np.asarray(space.low, dtype=np.float64)
        self.high = np.asarray(space.high, dtype=np.float64)

    def actions(self, x: np.ndarray) -> np.ndarray:
        """``(n, obs_dim)`` observations -> ``(n, act_dim)`` actions in the action space."""
        torch = self.torch
        with torch.no_grad():
            out = self.module.forward_inference({"obs": torch.as_tensor(x, dtype=torch.float32)})
            dist = self.module.get_inference_action_dist_cls().from_logits(out["action_dist_inputs"])
            raw = (dist.to_deterministic() if self.deterministic else dist).sample()
        raw = raw.numpy().astype(np.float64)
        # RLlib's normalize_actions: the module acts in [-1, 1], unsquashed onto the box and clipped
        return np.clip(self.low + (raw + 1.0) * (self.high - self.low) / 2.0, self.low, self.high)

    def __call__(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return stacked_call(lambda x: self.actions(x).astype(np.float32), observations)


def load_rllib_policy(spec: str | Path, deterministic: bool = True) -> RLlibPolicy:
    """The shared policy of an RLlib run folder or checkpoint folder (`checkpoint_folder`)."""
    from ray.rllib.core.rl_module.rl_module import RLModule  # pyright: ignore[reportMissingImports]

    folder = checkpoint_folder(spec)
    module = RLModule.from_checkpoint(str(folder.joinpath(*MODULE_PATH, SHARED)))
    policy = RLlibPolicy(module, deterministic, load_json_bounded(folder / META, what="RLlib run metadata"))
    policy.path = folder
    return policy
