"""The package's architecture, checked from the source: no module reaches into another's privates.

The layers themselves (imports only go down: cli > policies > envs > viz > control > maths >
problem > utils) are import-linter's contract in pyproject.toml, run by .ci/run. This test adds
what import-linter does not see: a module may use another module's private names (``_x``) or
import a private module only from inside the package that holds it (``supply_env.maths`` may
use ``supply_env.maths._compiled``; ``supply_env.envs`` may not).
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"supply_env": ROOT / "supply_env", "supply_env.training": ROOT / "training"}


def modules():
    for prefix, folder in PACKAGES.items():
        for path in sorted(folder.rglob("*.py")):
            parts = path.relative_to(folder).with_suffix("").parts
            is_package = parts[-1] == "__init__"
            name = ".".join((prefix, *(parts[:-1] if is_package else parts)))
            yield name, is_package, path


def allowed(importer: str, importer_is_package: bool, target: str) -> bool:
    """May ``importer`` use the private module path ``target`` (one with a ``_x`` part)?"""
    parts = target.split(".")
    first_private = next(k for k, part in enumerate(parts) if part.startswith("_") and not part.startswith("__"))
    holder = ".".join(parts[:first_private])  # the package that holds the private part
    package = importer if importer_is_package else importer.rpartition(".")[0]
    return package == holder or package.startswith(holder + ".")


def private(name: str) -> bool:
    return any(part.startswith("_") and not part.startswith("__") for part in name.split("."))


def violations():
    found = []
    for name, is_package, path in modules():
        tree = ast.parse(path.read_text())
        bound = {}  # local name -> supply_env module it is bound to
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("supply_env"):
                for alias in node.names:
                    target = f"{node.module}.{alias.name}"
                    if private(target) and not allowed(name, is_package, target):
                        found.append(f"{path.relative_to(ROOT)}:{node.lineno} imports {target}")
                    bound[alias.asname or alias.name] = target
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.startswith("supply_env"):
                        if private(alias.name) and not allowed(name, is_package, alias.name):
                            found.append(f"{path.relative_to(ROOT)}:{node.lineno} imports {alias.name}")
                        bound[alias.asname or alias.name.split(".")[0]] = alias.asname and alias.name or "supply_env"
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in bound:
                target = f"{bound[node.value.id]}.{node.attr}"
                if (
                    node.attr.startswith("_")
                    and not node.attr.startswith("__")
                    and not allowed(name, is_package, target)
                ):
                    found.append(f"{path.relative_to(ROOT)}:{node.lineno} uses {target}")
    return found


def test_no_module_uses_another_packages_private_names():
    assert violations() == []


def test_the_check_sees_a_private_import():
    assert not allowed("supply_env.envs.vector", False, "supply_env.problem.scenario._INSIDE_RTOL")
    assert allowed("supply_env.maths.coverage", False, "supply_env.maths._compiled.loops")
    assert not allowed("supply_env.envs.vector", False, "supply_env.maths._compiled.loops")


def test_old_public_module_paths_are_the_moved_modules():
    import importlib

    from supply_env import _moved

    for old, new in _moved.MOVED.items():
        module = importlib.import_module(old)
        assert module is importlib.import_module(new), old
        assert module.__spec__ is not None and module.__spec__.name == new  # the alias left it intact
    from supply_env.coverage import evaluate  # the README's spelling

    from supply_env.maths.coverage import evaluate as moved

    assert evaluate is moved
