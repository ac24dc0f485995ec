"""Test tiers: every test under tests/integration starts real nodes on DDS and is marked `graph`.

scripts/test runs the default tier (neither `graph` nor `slow`: the pure cores, a few minutes);
scripts/test --all runs everything, as .ci/run does.
"""

from __future__ import annotations

from pathlib import Path

import pytest

INTEGRATION = Path(__file__).resolve().parent / "integration"


def pytest_collection_modifyitems(config, items) -> None:
    for item in items:
        if INTEGRATION in Path(str(item.fspath)).resolve().parents:
            item.add_marker(pytest.mark.graph)
