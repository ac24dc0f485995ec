"""What the code imports is declared: ROS packages in package.xml, other distributions pinned in packages/runtime.txt.

Read with the standard library's ast, every import in every module of every ament_python package (the ones inside
functions too); an import guarded by `except ImportError` is optional and left out.
"""

from __future__ import annotations

import ast
import importlib.metadata
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from import_scan import optional_import_lines
from ament_index_python.packages import get_packages_with_prefixes

REPO = Path(__file__).resolve().parents[1]
PACKAGES = sorted(path.parent for path in REPO.glob("hexapole_*/setup.py"))
ROS_PACKAGES = set(get_packages_with_prefixes())


def imported_top_levels(package: Path) -> dict[str, set[str]]:
    """{top-level module imported absolutely: the files importing it} over the package's modules, optional imports left out."""
    found: dict[str, set[str]] = {}
    for path in sorted((package / package.name).rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        optional = optional_import_lines(tree)
        for node in ast.walk(tree):
            if not isinstance(node, (ast.Import, ast.ImportFrom)) or node.lineno in optional:
                continue
            names = [alias.name for alias in node.names] if isinstance(node, ast.Import) else [node.module] if node.level == 0 else []
            for name in names:
                found.setdefault(name.split(".")[0], set()).add(path.name)
    return found


def declared(package: Path) -> set[str]:
    return {element.text.strip() for element in ET.parse(package / "package.xml").getroot() if element.tag.endswith("depend")}


def pinned_distributions() -> set[str]:
    text = (REPO / "packages" / "runtime.txt").read_text()
    return {normalise(match) for match in re.findall(r"^([A-Za-z0-9_.\-]+)(?:\[[^\]]*\])?==", text, flags=re.MULTILINE)}


def normalise(distribution: str) -> str:
    return re.sub(r"[-_.]+", "-", distribution).lower()


@pytest.mark.parametrize("package", PACKAGES, ids=[package.name for package in PACKAGES])
def test_every_imported_ros_package_is_declared_in_package_xml(package):
    missing = {name: sorted(files) for name, files in imported_top_levels(package).items()
               if name in ROS_PACKAGES and name != package.name and name not in declared(package)}
    assert not missing, f"{package.name}/package.xml does not declare {missing}"


@pytest.mark.parametrize("package", PACKAGES, ids=[package.name for package in PACKAGES])
def test_every_other_imported_distribution_is_pinned(package):
    distributions = importlib.metadata.packages_distributions()
    pinned = pinned_distributions()
    unpinned = {}
    for name, files in imported_top_levels(package).items():
        if name in ROS_PACKAGES or name in sys.stdlib_module_names:
            continue
        owners = distributions.get(name)
        assert owners, f"{package.name} imports {name!r} ({sorted(files)}), which no installed distribution provides"
        if not any(normalise(owner) in pinned for owner in owners):
            unpinned[name] = owners
    assert not unpinned, f"{package.name} imports distributions not pinned in packages/runtime.txt: {unpinned}"
