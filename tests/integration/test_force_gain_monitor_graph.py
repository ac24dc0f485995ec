"""The force-gain monitor node beside a lock-step graph whose simulated actuator is 10 % stronger than the
controller's calibration: its first full (20 s) window is already beyond 3 SE, the next update (10 s of
confirmation: two updates) warns on /diagnostics, and the estimate is the simulator's true k_Ihat. (No alarm at the true gain: tests/experiments/test_force_gain_monitor.py.)"""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from hexapole_control import controller_parameters
from hexapole_common.ros_diagnostics import TOPIC_DIAGNOSTICS
from hexapole_bringup.graph import SIMULATOR, Graph

CONFIGURED_GAIN_N = controller_parameters.DEFAULTS["force_gain_n"]


def start_monitor(name: str, force_gain_n: float, logs) -> subprocess.Popen:
    log = open(logs / f"{name}.log", "w")
    return subprocess.Popen([sys.executable, "-m", "hexapole_experiments.force_gain_monitor_node", "--ros-args", "-r", f"__node:={name}",
                             "-p", "window_s:=20.0", "-p", "update_period_s:=5.0", "-p", "confirm_s:=10.0", "-p", f"force_gain_n:={force_gain_n!r}"],
                            stdout=log, stderr=subprocess.STDOUT, env=os.environ.copy())


def estimates(messages, name):
    """(level, values) of the monitor `name`'s diagnostics once it has an estimate."""
    out = []
    for array in list(messages):
        for status in array.status:
            values = {kv.key: kv.value for kv in status.values}
            if status.name == name and values.get("force_gain_n"):
                out.append((status.level, values))
    return out


@pytest.mark.graph
def test_monitor_node_flags_an_actuator_stronger_than_calibrated(probe, params_file, tmp_path):
    true_gain_n = 1.1 * CONFIGURED_GAIN_N
    path = params_file({SIMULATOR: {"seed": 99, "force_gain_n": true_gain_n}})
    diagnostics = probe.collect(DiagnosticArray, TOPIC_DIAGNOSTICS, 10)
    logs = tmp_path / "logs"
    logs.mkdir()
    monitor = start_monitor("hexapole_force_gain_monitor", CONFIGURED_GAIN_N, logs)
    try:
        with Graph(path, logs):
            probe.wait_for(lambda: any(level == DiagnosticStatus.WARN for level, _ in estimates(diagnostics, "hexapole_force_gain_monitor")),
                           240, "a warning from the monitor")
    finally:
        monitor.send_signal(signal.SIGINT)
        try:
            monitor.wait(timeout=10)
        except subprocess.TimeoutExpired:
            monitor.kill()
            monitor.wait()
    seen = estimates(diagnostics, "hexapole_force_gain_monitor")
    first_time = float(seen[0][1]["estimate_time_s"])
    assert seen[0][0] == DiagnosticStatus.OK and float(seen[0][1]["deviation_se"]) > 3, seen[0]  # beyond, not yet confirmed
    level, values = next((level, values) for level, values in seen if level == DiagnosticStatus.WARN)
    assert float(values["deviation_se"]) > 3, values
    assert float(values["estimate_time_s"]) - first_time == pytest.approx(4 * 256 * 0.005, abs=1e-6), (first_time, values)
    estimate, se = float(values["force_gain_n"]), float(values["force_gain_se_n"])
    assert abs(float(values["configured_force_gain_n"]) - CONFIGURED_GAIN_N) < 1e-6 * CONFIGURED_GAIN_N
    assert abs(estimate - true_gain_n) <= 4 * se, values
