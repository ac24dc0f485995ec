"""Fixtures for tests that start real nodes on real DDS.

Isolation: scripts/test gives each run its own ROS_DOMAIN_ID, and
scripts/env.sh points Fast DDS at the loopback-only profile.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import rclpy

from hexapole_common.parameters_file import node_parameters, write_with_overrides
from hexapole_sim.camera import BeadCamera
from hexapole_sim.simulator_parameters import DEFAULTS as SIMULATOR_DEFAULTS
from hexapole_bringup.graph import SIMULATOR, graph_params_file
from hexapole_bringup.topic_collector import TopicCollector
from hexapole_bringup.z_calibration_run import calibrate_offline, stage_steps_m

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
    """Write a params YAML: the installed config/graph.yaml (hexapole_bringup's share folder) with per-node overrides."""

    def write(overrides: dict[str, dict]) -> Path:
        return write_with_overrides(graph_params_file(), overrides, tmp_path / "graph.yaml")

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


@pytest.fixture
def lockstep_answers(probe, tmp_path):
    """Run a lock-step graph from a params file for `ticks` frames (the nodes' executor: node_runner's default or
    'single' / 'events'); return the measured positions (ticks, 3) and the applied currents (ticks, 6) that answered
    them, frame by frame (KeyError: an answer missed)."""
    import numpy as np
    from hexapole_msgs.msg import BeadPosition, CoilCurrents

    from hexapole_common.ros_conventions import CONTROL_QOS, TOPIC_APPLIED, TOPIC_BEAD_POSITION, point_to_array, stamp_key
    from hexapole_bringup.graph import Graph

    def run(path: Path, ticks: int, executor: str | None = None):
        # the simulator also waits for this probe's reader of the applied currents (beside its own): the output node's
        # writer must know it before the first answer, or a reliable volatile writer never sends it that answer (seen on
        # a loaded machine: the first frame's answer missing)
        wanted = node_parameters(path, SIMULATOR, SIMULATOR_DEFAULTS)["min_applied_subscribers"]
        path = write_with_overrides(path, {SIMULATOR: {"min_applied_subscribers": max(wanted, 2)}}, tmp_path / "lockstep_answers.yaml")
        applied = probe.collect(CoilCurrents, TOPIC_APPLIED, CONTROL_QOS)
        with Graph(path, tmp_path / "logs", executor=executor):
            # The simulator starts once its readers see the positions. Subscribing to them only after our subscription
            # to the applied currents has matched the output node means we cannot miss an answer to discovery.
            probe.wait_for(lambda: probe.matched_publishers(TOPIC_APPLIED) >= 1, 60, "the output node's applied currents")
            positions = probe.collect(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
            probe.wait_for(lambda: len(positions) >= ticks, 120, f"{ticks} bead positions")
            last = stamp_key(positions[ticks - 1].header.stamp)
            probe.wait_for(lambda: any(stamp_key(m.measurement_stamp) == last for m in list(applied)), 30, "the answer to the last frame")
        measured = np.array([point_to_array(m.position) for m in positions[:ticks]])
        answers = {stamp_key(m.measurement_stamp): list(m.currents_a) for m in applied}
        return measured, np.array([answers[stamp_key(m.header.stamp)] for m in positions[:ticks]])

    return run


@pytest.fixture(scope="session")
def static_z_model_file(tmp_path_factory):
    """The same small z model of a still bead (no motion blur), for frames rendered of a still bead."""
    path = tmp_path_factory.mktemp("static_z_model") / "z_model.npz"
    model = calibrate_offline(BeadCamera(), stage_steps_m(3e-6), frames_per_step=6, positions=6, seed=11)
    model.save(path, {"source": "tests/integration/conftest.py (still bead)"})
    return path
