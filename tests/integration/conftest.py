"""Fixtures for tests that start real nodes on real DDS.

Isolation: scripts/test gives each run its own ROS_DOMAIN_ID, and
scripts/env.sh points Fast DDS at the loopback-only profile.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import rclpy

from hexapole_control.parameters_file import write_with_overrides
from hexapole_sim.topic_collector import TopicCollector

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def probe():
    rclpy.init()
    collector = TopicCollector("test_probe")
    yield collector
    collector.close()
    rclpy.try_shutdown()


@pytest.fixture
def params_file(tmp_path):
    """Write a params YAML: the repository's config/graph.yaml with per-node overrides."""

    def write(overrides: dict[str, dict]) -> Path:
        return write_with_overrides(REPO / "config" / "graph.yaml", overrides, tmp_path / "graph.yaml")

    return write
