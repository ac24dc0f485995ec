"""ROS interfaces as ros2cli sees them: parameter descriptors (ranges, read_only) through the parameter
service, as `ros2 param describe` asks for them, and the coil output's final zero-current message on SIGINT."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time

import pytest
from published_messages import keep_published
from hexapole_msgs.msg import CoilCurrents
from rcl_interfaces.srv import DescribeParameters
from rclpy.node import Node

from hexapole_bringup.parameter_client import _call, set_parameter
from hexapole_common.ros_conventions import CONTROL_QOS, TOPIC_APPLIED, TOPIC_COMMAND, time_to_msg


def _start(module: str, *params: str) -> subprocess.Popen:
    args = [sys.executable, "-m", module, "--ros-args", *(x for p in params for x in ("-p", p))]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _stop(process: subprocess.Popen, sig=signal.SIGINT) -> tuple[int, str]:
    if process.poll() is None:
        process.send_signal(sig)
    try:
        out, _ = process.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        process.kill()
        out, _ = process.communicate()
    return process.returncode, out


@pytest.mark.graph
def test_descriptors_show_ranges_and_read_only_through_the_parameter_service(probe):
    controller = _start("hexapole_control.controller_node")
    output = _start("hexapole_control.coil_output_node")
    client = Node("describe_client")
    try:
        def describe(node_name, names):
            response = _call(client, DescribeParameters, node_name, "describe_parameters",
                             DescribeParameters.Request(names=names), 30.0)
            return {d.name: d for d in response.descriptors}

        got = describe("hexapole_controller", ["proportional_gain_n_per_m", "delay_steps", "mode", "sample_time_s"])
        gain = got["proportional_gain_n_per_m"]
        assert not gain.read_only and [(r.from_value, r.to_value) for r in gain.floating_point_range] == [(0.0, 1e-3)]
        assert got["delay_steps"].read_only and [(r.from_value, r.to_value, r.step) for r in got["delay_steps"].integer_range] == [(0, 20, 1)]
        assert not got["mode"].read_only and got["sample_time_s"].read_only
        ok, reason, _ = set_parameter(client, "hexapole_controller", "proportional_gain_n_per_m", "-1e-6")
        assert not ok and reason  # refused by the range, with rcl's reason
        ok, reason, _ = set_parameter(client, "hexapole_controller", "delay_steps", "3")
        assert not ok and "read-only" in reason.lower()
        got = describe("hexapole_coil_output", ["current_limit_a", "backend"])
        assert got["current_limit_a"].read_only and got["backend"].read_only
        assert [(r.from_value, r.to_value) for r in got["current_limit_a"].floating_point_range] == [(0.0, 100.0)]
    finally:
        client.destroy_node()
        _stop(controller)
        _stop(output)


@pytest.mark.graph
@pytest.mark.parametrize("backend", ["sim", "dry_run"])
def test_output_node_ends_with_a_zero_current_safe_state_message_on_sigint(probe, backend):
    applied = probe.collect(CoilCurrents, TOPIC_APPLIED, CONTROL_QOS)
    command_pub = probe.node.create_publisher(CoilCurrents, TOPIC_COMMAND, CONTROL_QOS)
    process = _start("hexapole_control.coil_output_node", f"backend:={backend}", "command_timeout_s:=5.0")
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(process.stdout.readline, "")), daemon=True)
    reader.start()  # the node's log, read while it runs
    try:
        probe.wait_for(lambda: probe.matched_publishers(TOPIC_APPLIED) >= 1 and command_pub.get_subscription_count() >= 1, 30,
                       "the output node matched")
        command = CoilCurrents()
        command.currents_a = [0.5, -0.5, 0.25, -0.25, 0.1, -0.1]
        probe.wait_for(lambda: (setattr(command.header, "stamp", time_to_msg(time.time())), command_pub.publish(command))
                       and False or any(not m.safe_state and abs(m.currents_a[0] - 0.5) < 1e-12 for m in applied), 10,
                       "a command applied")
    finally:
        process.send_signal(signal.SIGINT)
        try:
            code = process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
            code = process.wait()
        reader.join(timeout=10)
        out = "".join(lines)
    assert code == 0, out
    assert "Traceback" not in out, out
    probe.wait_for(lambda: applied and applied[-1].safe_state, 10, f"the final message (output node said: {out})")
    last = applied[-1]
    assert list(last.currents_a) == [0.0] * 6 and last.safe_state and not last.clamped
    assert "shutdown (SIGINT)" in last.reason and "zero current" in last.reason


@pytest.mark.graph
def test_watch_says_it_is_waiting_and_ends_quietly_on_sigterm_and_a_closed_pipe():
    process = subprocess.Popen([sys.executable, "-m", "hexapole_bringup.loop_monitor", "--interval", "0.2"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = process.stdout.readline()  # blocks until the first line: the tool is running
    process.send_signal(signal.SIGTERM)
    out, err = process.communicate(timeout=20)
    assert process.returncode == 0 and err == "", err
    assert first.startswith("waiting for a publisher of /hexapole/controller/status")  # not "no controller status"
    piped = subprocess.run(f"{sys.executable} -m hexapole_bringup.loop_monitor --interval 0.1 | head -2", shell=True,
                           capture_output=True, text=True, timeout=60)
    assert len(piped.stdout.splitlines()) == 2 and piped.stderr == ""


@pytest.mark.graph
def test_output_node_reports_other_command_publishers_and_can_refuse_them(probe):
    """rclpy gives no publisher per message, so the node looks at the graph: a publisher of another node is
    reported and counted once; with refuse_other_command_publishers every command is refused meanwhile."""
    from hexapole_control.coil_output_node import CoilOutputNode

    node = CoilOutputNode()  # in this process (rclpy initialised by the probe), not spun: its checks are called here
    published = []
    node.applied_pub.publish = keep_published(published)
    try:
        publisher = probe.node.create_publisher(CoilCurrents, TOPIC_COMMAND, CONTROL_QOS)

        def seen() -> int:
            node._check_command_publishers()
            return node.other_publishers_seen

        probe.wait_for(lambda: seen() >= 1, 20, "the probe's command publisher in the graph")
        assert set(node.other_publishers.values()) == {"test_probe"} and seen() == 1  # counted once, not per look
        node._refuse_others = True  # what refuse_other_command_publishers:=true sets
        command = CoilCurrents()
        command.header.stamp = node.get_clock().now().to_msg()
        command.currents_a = [0.1] * 6
        node._on_command(command)
        assert node.safety.output.safe_state and list(published[-1].currents_a) == [0.0] * 6
        assert "command refused (1 so far): the command topic has publishers other than hexapole_controller (test_probe)" \
            in published[-1].reason
        probe.node.destroy_publisher(publisher)
        probe.wait_for(lambda: (seen(), not node.other_publishers)[1], 20, "the probe's publisher gone from the graph")
        node._on_command(command)
        assert not node.safety.output.safe_state and node.refused_for_publisher == 1
    finally:
        node.destroy_node()
