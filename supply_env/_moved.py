"""The public module paths of supply_env before its layers became folders, kept working.

``import supply_env.coverage`` (and ``from supply_env.coverage import evaluate``) loads
`supply_env.maths.coverage` under its old name too, through a finder on ``sys.meta_path``: the
old and new names are one module object, so isinstance checks, pickles and monkeypatches agree.
CHANGELOG.md lists every move.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
from types import ModuleType

#: old module path -> where the module lives now
MOVED: dict[str, str] = {
    "supply_env.coverage": "supply_env.maths.coverage",
    "supply_env.env": "supply_env.envs.parallel",
    "supply_env.vector": "supply_env.envs.vector",
    "supply_env.gym_env": "supply_env.envs.gym",
    "supply_env.controllers": "supply_env.control.controllers",
    "supply_env.simulation": "supply_env.control.simulation",
    "supply_env.scenario": "supply_env.problem.scenario",
    "supply_env.scenarios": "supply_env.problem.scenarios",
    "supply_env.torchrl_env": "supply_env.envs.torchrl",
    "supply_env.plotting": "supply_env.viz.plotting",
    "supply_env.qp": "supply_env.control.qp",
    "supply_env.safety": "supply_env.control.safety",
    "supply_env.delivery": "supply_env.control.delivery",
    "supply_env.scenario_files": "supply_env.problem.scenario_files",
    "supply_env.layouts": "supply_env.envs.layouts",
    "supply_env.geometry": "supply_env.maths.geometry",
    "supply_env.density": "supply_env.maths.density",
    "supply_env.quadrature": "supply_env.maths.quadrature",
    "supply_env.motion": "supply_env.control.motion",
    "supply_env.batch_coverage": "supply_env.maths.coverage",
    "supply_env.batch_simulation": "supply_env.control.simulation",
    "supply_env.batch_policies": "supply_env.policies",
}


class _Alias(importlib.abc.Loader):
    def __init__(self, target: str) -> None:
        self.target = target

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        module = importlib.import_module(self.target)
        self.spec = module.__spec__
        return module

    def exec_module(self, module: ModuleType) -> None:
        # the target ran when it was imported; importlib stamped the alias's spec on it: undo that
        module.__spec__ = self.spec


class MovedModuleFinder(importlib.abc.MetaPathFinder):
    """Finds the old public paths of `MOVED` and hands back the module at its new path."""

    def find_spec(self, fullname, path=None, target=None):
        new = MOVED.get(fullname)
        return None if new is None else importlib.util.spec_from_loader(fullname, _Alias(new))


def install() -> None:
    """Put the finder on ``sys.meta_path`` once."""
    if not any(isinstance(f, MovedModuleFinder) for f in sys.meta_path):
        sys.meta_path.append(MovedModuleFinder())
