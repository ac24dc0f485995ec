"""The controller node and the node runner in this process: live parameter changes, errors while spinning, acknowledged setpoints."""

from __future__ import annotations

import subprocess
import sys
import threading

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from hexapole_control.controller_node import ControllerNode
from hexapole_common.node_runner import run_node


@pytest.fixture
def controller():
    rclpy.init()
    node = ControllerNode()
    yield node
    node.destroy_node()
    rclpy.try_shutdown()


def test_a_live_gain_change_keeps_the_forces_in_flight(controller):
    """The minimum-variance law subtracts the d forces still in flight (eq. 18); a new gain does not change what was
    applied, so after the change a zero error still asks for minus their sum (a rebuilt law would ask for zero)."""
    rng = np.random.default_rng(3)
    for _ in range(5):
        controller.servo.update(rng.normal(0.0, 50e-9, 3), np.zeros(3))
    applied = [controller.servo.update(rng.normal(0.0, 50e-9, 3), np.zeros(3)).allocation.applied_force_n for _ in range(2)]
    assert np.linalg.norm(applied[0]) > 0 and np.linalg.norm(applied[1]) > 0
    result = controller.set_parameters([Parameter("minimum_variance_gain_n_per_m", value=1.5e-6)])[0]
    assert result.successful, result.reason
    assert float(controller.servo.controller.gain_n_per_m) == 1.5e-6
    force = controller.servo.controller.desired_force(np.zeros(3))
    assert np.allclose(force, -(applied[0] + applied[1]), rtol=1e-12, atol=0)
    # a change of law has no forces in flight to keep: the P law asks K_p e = 0 for a zero error
    assert controller.set_parameters([Parameter("mode", value="proportional")])[0].successful
    assert np.array_equal(controller.servo.controller.desired_force(np.zeros(3)), np.zeros(3))


def test_send_setpoint_waits_for_the_controllers_acknowledgement(controller):
    """send-setpoint returns once the controller answered: 0 when it took the setpoint, 1 with the reason when it kept another."""
    executor = SingleThreadedExecutor()
    executor.add_node(controller)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        def send(*point_um: str) -> subprocess.CompletedProcess:
            return subprocess.run([sys.executable, "-m", "hexapole_bringup.setpoint_publisher", *point_um, "--unit", "um"],
                                  capture_output=True, text=True, timeout=60)

        accepted = send("1", "0", "0")
        assert accepted.returncode == 0, accepted.stdout + accepted.stderr
        assert np.allclose(controller.gate.setpoint_m, [1e-6, 0.0, 0.0])
        refused = send("0", "0", "100")  # outside the +-9 um axial workspace
        assert refused.returncode == 1 and "refused" in refused.stdout, refused.stdout + refused.stderr
        assert np.allclose(controller.gate.setpoint_m, [1e-6, 0.0, 0.0])
    finally:
        executor.shutdown()
        spinner.join(timeout=5.0)


class _RefusedAtStart(Node):
    def __init__(self) -> None:
        super().__init__("hexapole_refused_at_start")
        raise ValueError("gain above the stability bound")


class _FailsWhileSpinning(Node):
    def __init__(self) -> None:
        super().__init__("hexapole_fails_while_spinning")
        self.create_timer(0.01, self._tick)

    def _tick(self) -> None:
        raise ValueError("a bug in a callback")


def test_node_runner_refuses_configurations_at_start_only(capsys):
    """A ValueError from the constructor is a refused configuration (exit 2, the reason on stderr); one raised in a
    callback while spinning is a bug and propagates, traceback and all."""
    with pytest.raises(SystemExit) as refused:
        run_node(_RefusedAtStart, [])
    assert refused.value.code == 2 and "stability bound" in capsys.readouterr().err
    with pytest.raises(ValueError, match="a bug in a callback"):
        run_node(_FailsWhileSpinning, [])
