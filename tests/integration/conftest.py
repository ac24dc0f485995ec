"""Fixtures for tests that start real nodes on real DDS.

Isolation: scripts/test gives each run its own ROS_DOMAIN_ID, and
scripts/env.sh points Fast DDS at the loopback-only profile.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import rclpy

from hexapole_control.parameters_file import write_with_overrides
from hexapole_sim.camera import BeadCamera
from hexapole_sim.topic_collector import TopicCollector
from hexapole_tracker.z_calibration_run import calibrate_offline, stage_steps_m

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


@pytest.fixture(scope="session")
def z_model_file(tmp_path_factory):
    """A small z model of the default simulated camera (+-3 um, 6 frames per step, each at its own position and with the
    motion blur of a Brownian bead, 128 x 128 px), for the tracker node in the simulated loop (blurred frames: the
    calibration's measured thresholds must have seen that blur, as a rig's calibration of a Brownian bead does)."""
    path = tmp_path_factory.mktemp("z_model") / "z_model.npz"
    model = calibrate_offline(BeadCamera(), stage_steps_m(3e-6), frames_per_step=6, positions=6, seed=11, blur_m=30e-9)
    model.save(path, {"source": "tests/integration/conftest.py"})
    return path


@pytest.fixture(scope="session")
def static_z_model_file(tmp_path_factory):
    """The same small z model of a still bead (no motion blur), for frames rendered of a still bead."""
    path = tmp_path_factory.mktemp("static_z_model") / "z_model.npz"
    model = calibrate_offline(BeadCamera(), stage_steps_m(3e-6), frames_per_step=6, positions=6, seed=11)
    model.save(path, {"source": "tests/integration/conftest.py (still bead)"})
    return path
