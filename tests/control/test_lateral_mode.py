"""Mode 'lateral' (the z calibration's 2-D control, paper Sec. III-B): x, y by the configured law, z a constant
pull-down force; only this mode acts on LATERAL_ONLY positions, and the output node counts them as LOST unless told.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from published_messages import keep_published

from hexapole_control import controller_parameters as cp
from hexapole_control.bead import BeadProperties
from hexapole_control.controllers import MinimumVarianceController, ProportionalController
from hexapole_control.inverse_force_model import InverseForceModel
from hexapole_control.servo import DEFAULT_PULL_DOWN_FORCE_N, LATERAL, VisualServo
from hexapole_sim.closed_loop import run_offline_loop
from hexapole_sim.plant import BeadPlant, PlantConfig

bead = BeadProperties()
inverse = InverseForceModel()


@pytest.mark.parametrize("law, reference", [("minimum_variance", MinimumVarianceController), ("proportional", ProportionalController)])
def test_lateral_mode_pulls_down_and_uses_the_law_on_x_y(law, reference):
    gain = 1.5e-6
    servo = VisualServo(LATERAL, gain, inverse, lateral_law=law, pull_down_force_n=0.5e-12)
    expected = reference(gain)
    rng = np.random.default_rng(1)
    for _ in range(6):
        measured = np.r_[rng.normal(0, 80e-9, 2), rng.normal(0, 3e-6)]  # z anything: no feedback
        command = servo.update(measured, np.zeros(3))
        want = expected.desired_force(-measured[:2])
        expected.commit(command.allocation.applied_force_n[:2])
        assert np.allclose(command.desired_force_n[:2], want, rtol=1e-12, atol=0)
        assert command.desired_force_n[2] == -0.5e-12
        assert not command.allocation.saturated and np.allclose(command.allocation.applied_force_n, command.desired_force_n)
    assert not servo.needs_z and VisualServo("minimum_variance", gain, inverse).needs_z and VisualServo("off", 0, inverse).needs_z


def test_lateral_parameters_are_checked_and_build_the_servo():
    params = dict(cp.DEFAULTS, mode="lateral")
    assert cp.check(params) is None
    servo = cp.make_servo(params)
    assert servo.mode == "lateral" and servo.pull_down_force_n == DEFAULT_PULL_DOWN_FORCE_N
    assert isinstance(servo.controller, MinimumVarianceController)
    assert np.isclose(servo.controller.gain_n_per_m, params["minimum_variance_gain_n_per_m"])
    p_servo = cp.make_servo(dict(params, lateral_law="proportional"))
    assert isinstance(p_servo.controller, ProportionalController) and np.isclose(p_servo.controller.gain_n_per_m, params["proportional_gain_n_per_m"])
    assert "lateral_law" in cp.check(dict(params, lateral_law="off"))
    assert "pull_down_force_n" in cp.check(dict(params, pull_down_force_n=-1e-13))
    assert "pull_down_force_n" in cp.check(dict(params, pull_down_force_n=float("nan")))
    assert "half the force capacity" in cp.check(dict(params, pull_down_force_n=2.0e-12))  # capacity along -z_m: 3.7 pN
    # the capacity check is the lateral mode's: a small I_max (Fig. 9's sweep) is fine for the other laws
    small = dict(params, max_current_a=0.4, force_gain_n=0.53e-12 * (0.4 / 1.2) ** 2)
    assert cp.check(dict(small, mode="proportional")) is None and "half the force capacity" in cp.check(small)
    assert {"mode", "lateral_law", "pull_down_force_n"} <= cp.LIVE_PARAMETERS


def test_lateral_loop_holds_the_bead_on_the_coverslip():
    """Offline loop, 40 beads on a coverslip at -radius: the centre never below contact, the mean height k_B T / F
    (F = pull-down plus buoyant weight, 7.4 nm), and x, y held as in 3-D minimum-variance control (62.5 nm)."""
    beads, steps = 40, 1500
    plant = BeadPlant(PlantConfig(coverslip_z_m=-bead.radius_m), bead, batch=beads, seed=6)
    servo = cp.make_servo(dict(cp.DEFAULTS, mode="lateral"), inverse)
    record = run_offline_loop(plant, servo, steps, current_limit_a=inverse.max_current_a)
    assert record.true_m[..., 2].min() >= 0.0
    heights = record.true_m[200:, :, 2]
    scale = bead.thermal_energy_j / (DEFAULT_PULL_DOWN_FORCE_N + bead.buoyant_weight_n)
    assert abs(heights.mean() - scale) < 4 * scale / np.sqrt(heights.size)
    lateral_std = record.measured_m[200:, :, :2].std(axis=(0, 1))
    assert np.all(np.abs(lateral_std / 62.5e-9 - 1) < 0.1), lateral_std
    assert not record.saturated.any()


# --- the nodes, in process (no DDS traffic: callbacks called directly) ---------------------------------------------

@pytest.fixture
def ros_args():
    rclpy = pytest.importorskip("rclpy")
    started = []

    def init(*parameters: str):
        args = ["--ros-args"] + [item for p in parameters for item in ("-p", p)]
        rclpy.init(args=args)
        started.append(True)

    yield init
    if started:
        rclpy.try_shutdown()


def position(status, xyz=(10e-9, -20e-9, 0.0)):
    from hexapole_msgs.msg import BeadPosition

    msg = BeadPosition()
    msg.header.frame_id = "hexapole_measurement"
    now = time.time()  # the node's clock (wall): a fresh measurement, not dropped as stale
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(now), int((now % 1) * 1e9)
    msg.position.x, msg.position.y, msg.position.z = xyz
    msg.status = status
    return msg


@pytest.mark.parametrize("mode, acts", [("lateral", True), ("minimum_variance", False), ("proportional", False), ("off", False)])
def test_controller_acts_on_lateral_only_positions_only_in_lateral_mode(ros_args, mode, acts):
    from hexapole_msgs.msg import BeadPosition

    from hexapole_control.controller_node import ControllerNode

    ros_args(f"mode:='{mode}'")  # quoted: YAML reads a bare off as false
    node = ControllerNode()
    sent = []
    node.command_pub.publish = keep_published(sent)
    node.status_pub.publish = lambda msg: None
    try:
        node._on_position(position(BeadPosition.STATUS_LATERAL_ONLY))
        assert len(sent) == int(acts) and node.rejected_measurements == int(not acts)
        for status in (BeadPosition.STATUS_LOST, BeadPosition.STATUS_OUT_OF_RANGE):  # never usable
            node._on_position(position(status))
        assert len(sent) == int(acts)
        node._on_position(position(BeadPosition.STATUS_TRACKING))  # every mode acts on a full 3-D position
        assert len(sent) == int(acts) + 1
        assert all(np.all(np.isfinite(msg.currents_a)) for msg in sent)
    finally:
        node.destroy_node()


@pytest.mark.parametrize("accept", [False, True])
def test_output_node_counts_lateral_only_as_lost_unless_accepted(ros_args, accept):
    from hexapole_msgs.msg import BeadPosition, CoilCurrents

    from hexapole_control.coil_output_node import CoilOutputNode

    ros_args(f"accept_lateral_only:={'true' if accept else 'false'}", "command_timeout_s:=1000.0")
    node = CoilOutputNode()
    node.applied_pub.publish = lambda msg: None
    try:
        command = CoilCurrents()
        command.header.stamp = node.get_clock().now().to_msg()  # fresh: not refused as stale
        command.currents_a = [0.1] * 6
        node._on_command(command)
        assert not node.safety.output.safe_state
        node._on_position(position(BeadPosition.STATUS_LATERAL_ONLY))
        assert node.safety.output.safe_state is (not accept)
        node._on_command(command)
        node._on_position(position(BeadPosition.STATUS_LOST))
        assert node.safety.output.safe_state  # LOST is LOST either way
    finally:
        node.destroy_node()


def test_controller_drops_a_stale_backlog_and_counts_it(ros_args):
    """Message acceptance of the controller node beyond the status: a position older than max_measurement_age_s is
    dropped (counted in ControllerStatus.stale_measurements), never answered."""
    from hexapole_msgs.msg import BeadPosition

    from hexapole_control.controller_node import ControllerNode

    ros_args("max_measurement_age_s:=0.05")
    node = ControllerNode()
    sent, statuses = [], []
    node.command_pub.publish = keep_published(sent)
    node.status_pub.publish = keep_published(statuses)
    try:
        old = position(BeadPosition.STATUS_TRACKING)
        old.header.stamp.sec -= 1  # a second old
        node._on_position(old)
        assert not sent and node.stale_measurements == 1 and node.rejected_measurements == 0
        node._on_position(position(BeadPosition.STATUS_TRACKING))
        assert len(sent) == 1 and statuses[-1].stale_measurements == 1
    finally:
        node.destroy_node()
