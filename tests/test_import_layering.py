"""The imports point one way: no cycle between packages or between modules, hexapole_common at the bottom, hexapole_bringup
at the top, and no function-local import but of an optional dependency (guarded by `except ImportError`).

Read with the standard library's ast over every module of every ament_python package, the imports inside functions too.
"""

from __future__ import annotations

import ast
import graphlib
from pathlib import Path

import pytest
from import_scan import optional_import_lines

REPO = Path(__file__).resolve().parents[1]
PACKAGES = sorted(path.parent.name for path in REPO.glob("hexapole_*/setup.py"))
MODULES = {f"{path.parent.name}.{path.stem}": path for package in PACKAGES for path in sorted((REPO / package / package).glob("*.py"))
           if path.stem != "__init__"}
BOTTOM, TOP = "hexapole_common", "hexapole_bringup"


def imported_modules(module: str, tree: ast.AST) -> set[str]:
    """This project's modules that `module` imports (relative imports resolved; `from package import module` included)."""
    package = module.split(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package + ("." + node.module if node.module else "") if node.level else node.module
            found.add(base)
            found |= {f"{base}.{alias.name}" for alias in node.names}
    return {name for name in found if name in MODULES and name != module}


TREES = {module: ast.parse(path.read_text(), str(path)) for module, path in MODULES.items()}
EDGES = {module: imported_modules(module, tree) for module, tree in TREES.items()}


def test_no_import_cycle_between_modules():
    graphlib.TopologicalSorter(EDGES).prepare()  # CycleError names the cycle


def test_no_import_cycle_between_packages_and_the_layers_hold():
    packages = {package: set() for package in PACKAGES}
    for module, imported in EDGES.items():
        packages[module.split(".")[0]] |= {name.split(".")[0] for name in imported} - {module.split(".")[0]}
    graphlib.TopologicalSorter(packages).prepare()
    assert packages[BOTTOM] == set(), f"{BOTTOM} imports {packages[BOTTOM]}"
    assert not [package for package, imported in packages.items() if TOP in imported], f"only tests and scripts import {TOP}"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_function_local_import_but_of_an_optional_dependency(module):
    tree = TREES[module]
    optional = optional_import_lines(tree)
    local = [f"line {node.lineno}: {ast.unparse(node)}" for function in ast.walk(tree) if isinstance(function, (ast.FunctionDef, ast.AsyncFunctionDef))
             for node in ast.walk(function) if isinstance(node, (ast.Import, ast.ImportFrom)) and node.lineno not in optional]
    assert not local, f"{module} imports inside functions: {local}"
