"""supply_env: heterogeneous supply-constrained coverage as an RL environment.

Implements Coffey & Pierson, "Heterogeneous Coverage and Multi-Resource Allocation in
Supply-Constrained Teams": robots carrying several resource types deploy to several demand
locations through per-demand Voronoi partitions, a position-dependent density and a
minimum-energy QP controller. The subpackages are layers, imported only downward (README,
"Layout"): ``policies > envs > viz > control > maths > problem > utils``.

Heavier modules are imported lazily so ``import supply_env`` stays cheap; the Gymnasium and
PettingZoo ids are registered on import (string entry points, nothing is built).
"""

from __future__ import annotations

import importlib
from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _version
from typing import TYPE_CHECKING, Any

from supply_env import _moved, registration
from supply_env.problem import scenarios
from supply_env.problem.scenario import Scenario

#: The installed distribution's version (declared once, in pyproject.toml). A source tree on
#: sys.path that was never installed has no metadata: say so rather than guess a number.
try:
    __version__ = _version("supply_env")
except PackageNotFoundError:
    __version__ = "0+unknown"

# public name -> module that defines it (imported on first access)
_LAZY = {
    "coverage": "supply_env.maths.coverage",
    "controllers": "supply_env.control.controllers",
    "policies": "supply_env.policies",
    "simulate": "supply_env.control.simulation",
    "Trajectory": "supply_env.control.simulation",
    "parallel_env": "supply_env.envs.parallel",
    "aec_env": "supply_env.envs.parallel",
    "SupplyCoverageParallelEnv": "supply_env.envs.parallel",
    "vector_env": "supply_env.envs.vector",
    "SupplyCoverageVectorEnv": "supply_env.envs.vector",
}

if TYPE_CHECKING:  # what editors and type checkers see of the lazy names: their signatures
    from supply_env.envs.parallel import SupplyCoverageParallelEnv as SupplyCoverageParallelEnv
    from supply_env.envs.parallel import aec_env as aec_env
    from supply_env.envs.parallel import parallel_env as parallel_env
    from supply_env.envs.vector import SupplyCoverageVectorEnv as SupplyCoverageVectorEnv
    from supply_env.envs.vector import vector_env as vector_env

# pyright cannot follow the unpacking; the lazy names are the keys of _LAZY
__all__ = ["Scenario", "scenarios", "__version__", *_LAZY]  # pyright: ignore[reportUnsupportedDunderAll]


def __getattr__(name: str) -> Any:
    module_name = _LAZY.get(name)
    if module_name is None:
        raise AttributeError(f"module 'supply_env' has no attribute {name!r}")
    module = importlib.import_module(module_name)
    value = module if module_name.endswith("." + name) else getattr(module, name)
    globals()[name] = value
    return value


_moved.install()  # the old public module paths (supply_env.coverage, ...)
registration.register_all()
