"""Coil-current output node: the last gate before the amplifiers.

Subscribes /hexapole/coil_currents/command and /hexapole/bead/position (for
tracking status); publishes /hexapole/coil_currents/applied, which in the
simulator backend is what the simulated amplifiers drive; the 'dry_run' and
'nidaqmx' backends (amplifier_backends.py) get each output first and the topic
then says what they applied. The safety rules (limit clamp, NaN/infinity
rejection, watchdog, safe state on LOST) are in output_safety.py. A
LATERAL_ONLY position (no z measured) counts as LOST unless
`accept_lateral_only` is set, for a controller in 'lateral' mode (the z
calibration): an output in a z-controlled graph never acts on a z it never
got (and a controller in another mode refuses such positions, so its commands
stop and the watchdog trips). A refused command is answered with the held output, its reason starting
"command refused (N so far): ...", N counting every refused command.
"""

from __future__ import annotations

import time

import numpy as np
from builtin_interfaces.msg import Time
from hexapole_msgs.msg import BeadPosition, CoilCurrents
from rclpy.duration import Duration
from rclpy.node import Node

from .amplifier_backends import BACKENDS, make_backend
from .answer_stamp import AnswerStamp
from dataclasses import asdict

from .output_safety import CoilOutputSafety, OutputDecision
from hexapole_common.ros_diagnostics import OK, WARN, NodeDiagnostics
from hexapole_common.ros_conventions import (
    COIL_OUTPUT_NODE_NAME, CONTROL_QOS, CONTROLLER_NODE_NAME, SIMULATOR_NODE_NAME, TOPIC_APPLIED, TOPIC_BEAD_POSITION, TOPIC_COMMAND,
    declare_parameters, loop_reader_qos, msg_to_ns, msg_to_time, ns_to_msg,
)
from hexapole_common.node_runner import run_node
from hexapole_common.reader_links import SubscribeWhenReached

DEFAULTS = {
    "backend": "sim",
    "current_limit_a": 1.2,
    "command_timeout_s": 0.05,
    "watchdog_period_s": 0.005,
    "safe_currents_a": (0.0,) * 6,
    "ramp_time_s": 0.0,
    "tracking_lost_timeout_s": 0.0,
    "accept_lateral_only": False,
    "device": "Dev1",
    "channels": "ao0:5",
    "amperes_per_volt": (0.5,) * 6,
    "offset_v": (0.0,) * 6,
    "daq_range_v": 10.0,
    "amplifier_rating_a": 1.2,
    "command_publisher_node": CONTROLLER_NODE_NAME,
    "refuse_other_command_publishers": False,
}
DESCRIPTIONS = {
    "backend": f"where currents go, one of {BACKENDS}: 'sim' publishes them for the simulated amplifiers, "
               "'dry_run' logs the volts it would write, 'nidaqmx' writes them to the DAQ",
    "current_limit_a": "no coil current beyond +-this, A",
    "command_timeout_s": "safe state when the newest command is older than this, s (ROS clock)",
    "watchdog_period_s": "how often the watchdog looks, s (ROS clock)",
    "safe_currents_a": "currents of the safe state, A (zero by default)",
    "ramp_time_s": "ramp into and out of the safe state over this time instead of a step, s (0: step)",
    "tracking_lost_timeout_s": "safe state when the bead is LOST or OUT_OF_RANGE for this long, s (0: at once); until then each "
                               "such frame is answered with the last command (held)",
    "accept_lateral_only": "LATERAL_ONLY positions (x, y without z) count as tracking, only with the controller in 'lateral' mode; "
                           "false: they count as LOST",
    "device": "nidaqmx: the DAQ device name, e.g. 'Dev1'",
    "channels": "nidaqmx: six analogue outputs of the device, coil j on the j-th, e.g. 'ao0:5'",
    "amperes_per_volt": "dry_run, nidaqmx: current per input volt of each coil's amplifier, A/V",
    "offset_v": "dry_run, nidaqmx: DAQ volts at zero current per channel, V",
    "daq_range_v": "dry_run, nidaqmx: the DAQ outputs within +-this, V",
    "amplifier_rating_a": "dry_run, nidaqmx: the amplifiers' rated current; current_limit_a must not exceed it, A",
    "command_publisher_node": "the node whose commands are expected (other publishers of the command topic are reported "
                              "and counted); empty: anyone",
    "refuse_other_command_publishers": "while a publisher of another node is on the command topic, refuse every command "
                                       "(safe state), since a message cannot be traced to its publisher",
}
RANGES = {"current_limit_a": (0.0, 100.0), "command_timeout_s": (0.0, 3600.0), "watchdog_period_s": (1e-4, 1.0),
          "ramp_time_s": (0.0, 3600.0), "tracking_lost_timeout_s": (0.0, 3600.0), "daq_range_v": (0.0, 10.0),
          "amplifier_rating_a": (0.0, 100.0)}
READ_ONLY = set(DEFAULTS)  # nothing is re-read after start: every parameter is fixed for the node's life


PUBLISHER_CHECK_PERIOD_S = 1.0
NO_STAMP = Time()  # measurement_stamp of an applied message that answers no frame (never modified)


class CoilOutputNode(Node):
    def __init__(self) -> None:
        super().__init__(COIL_OUTPUT_NODE_NAME)
        p = declare_parameters(self, DEFAULTS, DESCRIPTIONS, RANGES, READ_ONLY)
        self._usable = {BeadPosition.STATUS_TRACKING} | ({BeadPosition.STATUS_LATERAL_ONLY} if p["accept_lateral_only"] else set())
        self.safety = CoilOutputSafety(p["current_limit_a"], p["command_timeout_s"], tuple(p["safe_currents_a"]), p["ramp_time_s"],
                                       p["tracking_lost_timeout_s"])
        self._answer_stamp = AnswerStamp() if self.get_parameter("use_sim_time").value else None
        self._lost_answer_stamp = AnswerStamp() if self.get_parameter("use_sim_time").value else None  # frames lag their tick by d t_s
        self.held_frames = 0  # unusable frames answered with the last command (within tracking_lost_timeout_s)
        self._applied_msg = CoilCurrents()  # refilled for every publish (publish serialises it; a fresh one costs 20-40 us)
        self.applied_pub = self.create_publisher(CoilCurrents, TOPIC_APPLIED, CONTROL_QOS)
        if self._answer_stamp is not None:  # lock-step: take commands once their answers reach the simulator (reader_links)
            self._commands_link = SubscribeWhenReached(self, self.applied_pub, TOPIC_APPLIED, (SIMULATOR_NODE_NAME, CONTROLLER_NODE_NAME),
                                                       self._subscribe_commands)
        else:
            self._subscribe_commands()
        self.create_subscription(BeadPosition, TOPIC_BEAD_POSITION, self._on_position, CONTROL_QOS)
        self.create_timer(p["watchdog_period_s"], self._on_watchdog)
        self._expected_commander = p["command_publisher_node"]
        self._refuse_others = bool(p["refuse_other_command_publishers"]) and bool(self._expected_commander)
        self.other_publishers: dict[bytes, str] = {}  # publishers of the command topic from other nodes, now
        self.other_publishers_seen = 0  # counted once per publisher
        self.refused_for_publisher = 0
        self._next_check = 0.0  # monotonic s: the graph is looked at on the first command and then at most once a period
        if self._expected_commander:
            self.create_timer(PUBLISHER_CHECK_PERIOD_S, self._check_command_publishers)
        self.backend = make_backend(p, lambda text: self.get_logger().info(text, throttle_duration_sec=1.0))
        self.diagnostics = NodeDiagnostics(
            self, lambda: {"backend": p["backend"], "safe_state": self.safety.output.safe_state, "held_frames": self.held_frames,
                           **asdict(self.safety.counters)},
            lambda: (WARN, f"SAFE STATE: {self.safety.output.reason}") if self.safety.output.safe_state else (OK, "applying commands"),
        )
        self._publish(self.safety.output, None)

    def _subscribe_commands(self) -> None:
        self.create_subscription(CoilCurrents, TOPIC_COMMAND, self._on_command, loop_reader_qos(self._answer_stamp is not None))

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _publish(self, decision: OutputDecision, answered: CoilCurrents | None, refusal: str = "", lost: BeadPosition | None = None) -> None:
        """Apply and publish a decision; answered: the command it answers; lost: or the unusable frame it answers."""
        if self.backend is not None:
            self.backend.apply(decision.currents_a)
        msg = self._applied_msg
        now_ns = self.get_clock().now().nanoseconds
        if answered is not None and self._answer_stamp is not None:  # lock-step: the command's tick, whatever /clock shows yet
            now_ns = self._answer_stamp(now_ns, msg_to_ns(answered.header.stamp))
        if lost is not None and self._lost_answer_stamp is not None:  # the frame's tick: the controller's answer would have had it
            now_ns = self._lost_answer_stamp(now_ns, msg_to_ns(lost.header.stamp))
        msg.header.stamp = ns_to_msg(now_ns)
        msg.header.frame_id, msg.measurement_stamp = "", NO_STAMP  # answers nothing (the safe state, a ramp step)
        if answered is not None:
            msg.header.frame_id, msg.measurement_stamp = answered.header.frame_id, answered.measurement_stamp
        if lost is not None:
            msg.header.frame_id, msg.measurement_stamp = lost.header.frame_id, lost.header.stamp
        msg.currents_a = decision.currents_a.tolist()
        msg.clamped, msg.safe_state = decision.clamped, decision.safe_state
        msg.reason = "; ".join(filter(None, (refusal, decision.reason)))
        self.applied_pub.publish(msg)

    def _check_command_publishers(self) -> None:
        """Who publishes commands: any publisher of a node other than command_publisher_node is reported once and counted."""
        self._next_check = time.monotonic() + PUBLISHER_CHECK_PERIOD_S
        now = {}
        for info in self.get_publishers_info_by_topic(TOPIC_COMMAND):
            name = info.node_name if info.node_namespace in ("/", "") else f"{info.node_namespace}/{info.node_name}"
            if info.node_name != self._expected_commander:
                now[bytes(info.endpoint_gid)] = name
        for gid, name in now.items():
            if gid not in self.other_publishers:
                self.other_publishers_seen += 1
                self.get_logger().warning(f"{TOPIC_COMMAND} has a publisher of node {name!r}, not {self._expected_commander!r}"
                                          + ("; commands are refused while it is there" if self._refuse_others else ""))
        self.other_publishers = now

    def _on_command(self, msg: CoilCurrents) -> None:
        self.diagnostics.tick()
        if self._expected_commander and time.monotonic() >= self._next_check:
            self._check_command_publishers()
        if self._refuse_others and self.other_publishers:
            self.refused_for_publisher += 1
            names = ", ".join(sorted(set(self.other_publishers.values())))
            decision = self.safety.enter_safe_state("commands of unknown origin", self._now())
            self._publish(decision, msg, f"command refused ({self.refused_for_publisher} so far): the command topic has "
                                         f"publishers other than {self._expected_commander} ({names})")
            return
        was_safe = self.safety.output.safe_state
        decision, rejected = self.safety.on_command(list(msg.currents_a), self._now(), msg_to_time(msg.header.stamp))
        refusal = ""
        if rejected:
            counters = self.safety.counters
            refusal = f"command refused ({counters.rejected_non_finite + counters.rejected_shape + counters.rejected_stale} so far): {rejected}"
            self.get_logger().warning(f"{refusal} (counters {counters})", throttle_duration_sec=1.0)
        elif decision.clamped:
            self.get_logger().warning(f"command {decision.reason}", throttle_duration_sec=1.0)
        if was_safe and not decision.safe_state:
            self.get_logger().info("commands arriving: leaving the safe state")
        self._publish(decision, msg, refusal)

    def _on_watchdog(self) -> None:
        was_safe, was_ramping = self.safety.output.safe_state, self.safety.ramping
        decision = self.safety.on_tick(self._now())
        if decision.safe_state and not was_safe:
            self.get_logger().warning(f"SAFE STATE: {decision.reason}")
            self._publish(decision, None)
        elif was_ramping:  # a ramp moves the output between commands: apply and publish every step of it
            self._publish(decision, None)

    def _on_position(self, msg: BeadPosition) -> None:
        """A frame's status. An unusable one (the controller does not answer it) is answered here with what is applied for
        it: the last command while the bead has been unusable for less than tracking_lost_timeout_s (held, counted), else
        the safe state; so every frame has an answer (lock-step goes on at once, the applied topic says what the coils got)."""
        usable = msg.status in self._usable
        reason = f"bead position status {msg.status} since t = {msg_to_time(msg.header.stamp):.3f} s"
        decision = self.safety.on_tracking_status(usable, reason, self._now())
        if decision is not None:
            self.get_logger().warning(f"SAFE STATE: {decision.reason}")
        if usable:
            return
        if decision is None and not self.safety.output.safe_state:
            self.held_frames += 1
            self.get_logger().info(f"{reason}: the last command held ({self.held_frames} frames so far)", throttle_duration_sec=1.0)
        self._publish(self.safety.output, None, lost=msg)

    def stop(self, reason: str = "shutdown") -> None:
        """Called by node_runner on shutdown: the backend leaves the coils at zero current, and the topic says so.

        The last message on the applied topic is zero current with safe_state
        true and the reason, with every backend (published after the backend
        closed, so it is the truth), and reliable readers get it before we go.
        """
        if self.backend is not None:
            self.backend.close()
            self.backend = None
        final = OutputDecision(np.zeros(6), False, True, f"{reason}: coils at zero current, output stopped")
        try:
            self._publish(final, None)
            self.applied_pub.wait_for_all_acked(Duration(seconds=1.0))
        except Exception as error:  # noqa: BLE001 - the context may already be gone (rclpy shut down elsewhere)
            self.get_logger().warning(f"final zero-current message not published: {error}")


def main(args=None) -> None:
    run_node(CoilOutputNode, args)


if __name__ == "__main__":
    main()
