"""The operator's commands against a running lock-step graph: trajectories and live tuning."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
from hexapole_msgs.msg import BeadPosition, ControllerStatus

from hexapole_common.ros_conventions import CONTROL_QOS, TOPIC_BEAD_POSITION, TOPIC_CONTROLLER_STATUS, msg_to_ns, point_to_array
from hexapole_bringup import trajectory_publisher
from hexapole_bringup.graph import SIMULATOR, Graph


def run(module: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True, timeout=120)


def test_steps_trajectory_and_live_gain_change(probe, params_file, tmp_path):
    path = params_file({SIMULATOR: {"seed": 21, "min_position_subscribers": 3}})
    positions = probe.collect(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
    status = probe.collect(ControllerStatus, TOPIC_CONTROLLER_STATUS, CONTROL_QOS)
    with Graph(path, tmp_path / "logs"):
        probe.wait_for(lambda: len(positions) >= 20, 120, "the loop running")
        steps = ("steps", "--step", "1e-7", "--count", "3", "--dwell", "0.3", "--use-sim-time")
        played = run("hexapole_bringup.trajectory_publisher", *steps)
        assert played.returncode == 0, played.stderr
        seen = {tuple(np.round(point_to_array(s.setpoint_m) * 1e9)) for s in status}
        assert {(100.0, 0.0, 0.0), (200.0, 0.0, 0.0), (300.0, 0.0, 0.0)} <= seen
        # in lock-step each step lands at its planned tick: the references change exactly as far apart as planned
        first_ns = [next(msg_to_ns(s.header.stamp) for s in list(status) if round(s.setpoint_m.x * 1e9) == step) for step in (100, 200, 300)]
        planned = trajectory_publisher.change_points(trajectory_publisher.build(trajectory_publisher.parse_args(steps)))
        planned_s = [next(t for t, point in planned if round(point[0] * 1e9) == step) for step in (100, 200, 300)]
        assert np.diff(first_ns).tolist() == [round(d * 1e9) for d in np.diff(planned_s)]

        refused = run("hexapole_bringup.parameter_client", "hexapole_controller", "minimum_variance_gain_n_per_m", "9e-6")
        assert refused.returncode == 1 and "stability bound" in refused.stdout
        accepted = run("hexapole_bringup.parameter_client", "hexapole_controller", "mode", "proportional")
        assert accepted.returncode == 0, accepted.stdout + accepted.stderr
        probe.wait_for(lambda: status[-1].mode == "proportional", 30, "the controller in proportional mode")
        gain = run("hexapole_bringup.parameter_client", "hexapole_controller", "proportional_gain_n_per_m", "1e-6")
        assert gain.returncode == 0, gain.stdout  # '1e-6' is a string to YAML; coerced to the double it sets
