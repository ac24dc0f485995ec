"""Run one experiment plan through the ROS graph and keep its raw data as a rosbag2 bag.

A plan is a duration and a list of timed actions (controller parameters to
set, setpoints to send) on the simulated time line. `run_plan` writes the
parameters file (hexapole_bringup/config/graph.yaml plus the plan's overrides), starts the
graph (simulator, [tracker,] controller, coil output) and the recorder
(hexapole_bag, one more process), waits for the loop's simulated time to
reach each action's time and carries it out, and stops everything after the
duration. The run's folder then holds:

    bag/           rosbag2 MCAP bag: positions, truth, controller status,
                   command and applied currents, setpoints (+ images if asked)
    graph.yaml     the parameters every node started with
    run.json       the plan, the time mode, the measurement backend, seed, date
    logs/          one log per node

Lock-step by default (as fast as the machine allows, and deterministic): an
action's time is rounded to a tick, and the session holds the simulator at that
tick (hexapole_common.lockstep_actions) until the action is acknowledged (the
parameter service's answer, the controller's echo of the setpoint), so every
action lands at its planned tick and a seeded run gives the same messages on a
quiet or a busy machine. In real time the actions are taken when the client
sees the first frame at or after their time (a few ticks late). Either way the
analysis segments by what the controller reports it used (ControllerStatus
carries the gain and the reference of every tick). Setpoints are shaped by
the controller's reference rate limit (controller parameter
setpoint_max_speed_m_per_s), so no move asks more than the force capacity.

Ctrl-C: the graph is stopped (the output node goes to its safe state, zero
current, as its process ends), the recorder closes the bag, and run.json is
marked interrupted, so the partial data stays readable.
"""

from __future__ import annotations

import datetime
import json
import shutil
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import rclpy
from rclpy.node import Node

from hexapole_common.lockstep_actions import LockstepActions
from hexapole_msgs.msg import LockstepHold
from hexapole_bringup.parameter_client import set_parameter
from hexapole_common.parameters_file import node_parameters, write_with_overrides
from hexapole_common.ros_conventions import (
    CONTROL_QOS, TOPIC_APPLIED, TOPIC_BEAD_POSITION, TOPIC_COMMAND, TOPIC_CONTROLLER_STATUS, TOPIC_IMAGE, TOPIC_SETPOINT,
    LATCHED_QOS, TOPIC_LOCKSTEP_HOLD, TOPIC_TRUE_POSITION, msg_to_time,
)
from hexapole_bringup.setpoint_publisher import SetpointPublisher
from hexapole_bringup.graph import CONTROLLER, SIMULATOR, TRACKER, Graph, NodeProcess, graph_params_file
from hexapole_sim.simulator_parameters import DEFAULTS as SIMULATOR_DEFAULTS
from hexapole_bringup.topic_collector import TopicCollector
from hexapole_msgs.msg import BeadPosition

RECORDER = "hexapole_recorder"
RECORDED_TOPICS = (TOPIC_BEAD_POSITION, TOPIC_TRUE_POSITION, TOPIC_CONTROLLER_STATUS, TOPIC_COMMAND, TOPIC_APPLIED, TOPIC_SETPOINT)
SAMPLE_TIME_S = 0.005
RECORDER_LEAD_S = 1.0
"""Lock-step: the simulator runs at most this far (simulated s) ahead of the recorder, so no message is lost under load."""


@dataclass
class Action:
    """At simulated time at_s (seconds after the first frame): set controller parameters and/or send a setpoint (m)."""

    at_s: float
    parameters: dict = field(default_factory=dict)
    setpoint_m: tuple | None = None


@dataclass
class Plan:
    """One graph run: its duration (simulated s), actions, and parameter overrides per node."""

    name: str
    duration_s: float
    actions: list[Action] = field(default_factory=list)
    overrides: dict = field(default_factory=dict)


@dataclass
class SessionOptions:
    time_mode: str = "lockstep"
    measurement: str = "position"  # 'position' (the simulator's measurement backend) or 'camera' (images + tracker)
    z_model_file: str | None = None  # needed for 'camera'
    seed: int = 0
    record_images: bool = False
    params_file: Path = field(default_factory=graph_params_file)  # hexapole_bringup's config/graph.yaml
    stall_timeout_s: float = 30.0


class RunInterrupted(Exception):
    """The run was stopped (Ctrl-C) before its end; its bag holds what was recorded."""


def _subscribers(options: SessionOptions) -> dict:
    """How many readers the simulator must see before it starts in lock-step: the loop's nodes and the recorder.

    This client follows /clock, not the positions, and the simulator waits for its first hold (lockstep_sessions)."""
    positions = 3  # controller, coil output, recorder
    counts = {"min_position_subscribers": positions, "min_applied_subscribers": 2}  # simulator itself + recorder
    if options.measurement == "camera":
        counts["min_image_subscribers"] = 1 + int(options.record_images)
    return counts


def run_plan(plan: Plan, out_dir: str | Path, options: SessionOptions = SessionOptions(),
             progress: Callable[[float], None] | None = None) -> Path:
    """Carry out `plan` through the graph; returns the run folder (bag/, graph.yaml, run.json, logs/)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if (out / "bag").exists():  # a rerun of this plan replaces its earlier data
        shutil.rmtree(out / "bag")
    ticks = int(round(plan.duration_s / SAMPLE_TIME_S))
    overrides = {node: dict(values) for node, values in plan.overrides.items()}
    simulator = overrides.setdefault(SIMULATOR, {})
    simulator.update({"seed": options.seed, "max_ticks": ticks})
    with_tracker = options.measurement == "camera"
    if with_tracker:
        if not options.z_model_file:
            raise ValueError("the camera measurement needs a z model (scripts/calibrate-z)")
        overrides.setdefault(TRACKER, {})["z_model_file"] = str(options.z_model_file)
        overrides[TRACKER]["min_position_subscribers"] = _subscribers(options)["min_position_subscribers"]
    elif options.measurement != "position":
        raise ValueError(f"measurement must be 'position' or 'camera', got {options.measurement!r}")
    lockstep = options.time_mode == "lockstep"
    if lockstep:
        simulator.update(_subscribers(options), lockstep_sessions=2)  # this session and the recorder
    params = write_with_overrides(options.params_file, overrides, out / "graph.yaml")
    start_s = node_parameters(params, SIMULATOR, SIMULATOR_DEFAULTS)["start_time_s"]
    record = {"plan": asdict(plan), "time_mode": options.time_mode, "measurement": options.measurement,
              "z_model_file": options.z_model_file, "seed": options.seed, "sample_time_s": SAMPLE_TIME_S,
              "started": datetime.datetime.now().isoformat(timespec="seconds"), "complete": False}
    (out / "run.json").write_text(json.dumps(record, indent=1))

    graph = Graph(params, out / "logs", time_mode=options.time_mode, with_tracker=with_tracker)
    topics = RECORDED_TOPICS + ((TOPIC_IMAGE,) if options.record_images else ())
    recorder = [sys.executable, "-m", "hexapole_bag.recorder_node", "-o", str(out / "bag"), *topics]
    if options.time_mode == "lockstep":
        recorder += ["--use-sim-time", "--lockstep-lead", str(RECORDER_LEAD_S)]
    graph.nodes[RECORDER] = NodeProcess(RECORDER, recorder, out / "logs" / f"{RECORDER}.log")

    owns_rclpy = not rclpy.ok()
    if owns_rclpy:
        rclpy.init()
    collector = TopicCollector("hexapole_experiment")
    sender = SetpointPublisher(collector.node)
    param_node = Node("hexapole_experiment_parameters")  # not spun by the collector: the parameter client spins it
    if lockstep:
        driver = _LockstepDriver(collector, start_s, options.stall_timeout_s)
        driver.announce(plan.actions)  # before the simulator starts: its first tick waits for it (lockstep_sessions)
    else:
        driver = _RealtimeDriver(collector, options.stall_timeout_s, out / "logs")
    wall_start = time.monotonic()
    interrupted = False
    try:
        graph.start()
        if not sender.wait_for_controller(60, subscribers=2):  # the controller and the recorder: no setpoint goes unrecorded
            raise RuntimeError(f"the controller or the recorder did not appear; see {out / 'logs'}")
        driver.run(plan.actions, ticks, lambda action, at_s: _carry_out(action, sender, param_node, at_s, options.stall_timeout_s),
                   progress)
        record["wall_s"] = time.monotonic() - wall_start
        record["frames"] = driver.frames
        record["complete"] = True
    except KeyboardInterrupt:
        interrupted = True
        record["interrupted_at_s"] = driver.time_s
    finally:
        if lockstep and record.get("complete"):
            if not driver.wait_for_recorder(RECORDER, 10.0):  # it has heard the last tick (it holds the loop up to 1 s behind)
                print(f"[session] {plan.name}: the recorder's hold stood still for 10 s before the last tick; its final drain takes the rest "
                      f"(see {out / 'logs' / (RECORDER + '.log')})", file=sys.stderr, flush=True)
        codes = graph.stop(last=(RECORDER,))  # the recorder last: it hears the coil output's final message too
        record["exit_codes"] = codes
        param_node.destroy_node()
        collector.close()
        if owns_rclpy:
            rclpy.try_shutdown()
        (out / "run.json").write_text(json.dumps(record, indent=1))
    if interrupted:
        raise RunInterrupted(f"{plan.name} interrupted at {record['interrupted_at_s']:.2f} s; partial data in {out / 'bag'}")
    return out


def _carry_out(action: Action, sender: SetpointPublisher, param_node: Node, stamp_s: float | None, timeout_s: float) -> None:
    """Set the action's parameters (the service answers once they are in force), then send its setpoint and wait for the echo."""
    for name, value in action.parameters.items():
        ok, reason, _ = set_parameter(param_node, CONTROLLER, name, json.dumps(value) if not isinstance(value, str) else value)
        if not ok:
            raise RuntimeError(f"the controller refused {name} = {value!r}: {reason}")
    if action.setpoint_m is not None:
        stamp = sender.send(action.setpoint_m, stamp_s)
        sender.wait_for_ack(stamp, action.setpoint_m, timeout_s)


def action_ticks(actions: list[Action], sample_time_s: float = SAMPLE_TIME_S) -> list[tuple[int, list[Action]]]:
    """The plan's actions grouped by the tick they land at (at_s rounded to a tick), in time order."""
    by_tick: dict[int, list[Action]] = {}
    for action in sorted(actions, key=lambda a: a.at_s):
        by_tick.setdefault(int(round(action.at_s / sample_time_s)), []).append(action)
    return sorted(by_tick.items())


class _LockstepDriver:
    """Carries out each action at its exact tick by holding the simulator there (lockstep_actions)."""

    def __init__(self, collector: TopicCollector, start_s: float, stall_timeout_s: float) -> None:
        self.start_s, self.stall_timeout_s = start_s, stall_timeout_s
        self.holds = LockstepActions(collector.node)
        self._holds_seen: dict[str, tuple[bool, float]] = {}  # every session's newest hold (the recorder's among them)
        collector.node.create_subscription(LockstepHold, TOPIC_LOCKSTEP_HOLD, self._on_hold, LATCHED_QOS)

    @property
    def time_s(self) -> float:
        """The loop's simulated time, s after tick 0 (0 before the first /clock)."""
        return 0.0 if self.holds.time_s is None else self.holds.time_s - self.start_s

    @property
    def frames(self) -> int:
        return int(round(self.time_s / SAMPLE_TIME_S))

    def _tick_time(self, tick: int) -> float:
        return self.start_s + tick * SAMPLE_TIME_S

    def _on_hold(self, msg) -> None:
        self._holds_seen[msg.session] = (msg.done, msg_to_time(msg.until))

    def wait_for_recorder(self, name: str, timeout_s: float) -> bool:
        """Wait until the recorder has handled the loop's last /clock (its hold is then that clock plus its lead) or is done;
        False after timeout_s of wall time in which its hold did not move (a recorder catching up on a busy machine is
        waited for however long it takes)."""
        deadline, seen = time.monotonic() + timeout_s, None
        while time.monotonic() < deadline:
            done, until_s = self._holds_seen.get("/" + name, self._holds_seen.get(name, (False, -1.0)))
            if done or (self.holds.time_s is not None and until_s >= self.holds.time_s + RECORDER_LEAD_S - 1e-7):
                return True
            if until_s != seen:
                deadline, seen = time.monotonic() + timeout_s, until_s
            time.sleep(0.02)
        return False

    def announce(self, actions: list[Action]) -> None:
        due = action_ticks(actions)
        if due:
            self.holds.hold(self._tick_time(due[0][0]))
        else:
            self.holds.done()

    def _advance(self, t_s: float, progress) -> None:
        self.holds.wait_until(t_s, self.stall_timeout_s)
        if progress is not None:
            progress(self.time_s)

    def run(self, actions, ticks: int, carry_out, progress) -> None:
        due = action_ticks(actions)
        for i, (tick, group) in enumerate(due):
            at_s = self._tick_time(tick)
            self._advance(at_s, progress)  # the simulator now waits before this tick's frame
            for action in group:
                carry_out(action, at_s)
            if i + 1 < len(due):
                self.holds.hold(self._tick_time(due[i + 1][0]))  # releases this tick
            else:
                self.holds.done()
        end_s = self._tick_time(ticks)
        while self.time_s < end_s - self.start_s - 1e-7:  # progress about once a simulated second
            self._advance(min(end_s, self.start_s + self.time_s + 1.0), progress)


class _RealtimeDriver:
    """Carries out each action when the first frame at or after its time arrives (a few ticks late)."""

    def __init__(self, collector: TopicCollector, stall_timeout_s: float, logs: Path) -> None:
        self.clock = _LoopClock(collector)
        self.stall_timeout_s, self.logs = stall_timeout_s, logs

    @property
    def frames(self) -> int:
        return self.clock.frames

    @property
    def time_s(self) -> float:
        return self.clock.time_s

    def run(self, actions, ticks: int, carry_out, progress) -> None:
        pending = sorted(actions, key=lambda a: a.at_s)
        while self.clock.frames < ticks:
            now = self.clock.wait_for_progress(self.stall_timeout_s, self.logs)
            while pending and now >= pending[0].at_s:
                carry_out(pending.pop(0), None)
            if progress is not None:
                progress(now)


class _LoopClock:
    """The loop's time: the stamp of the newest bead position (seconds after the first frame) and the frame count."""

    def __init__(self, collector: TopicCollector) -> None:

        self.frames = 0
        self.first_s: float | None = None
        self.time_s = 0.0
        self._changed = threading.Event()
        collector.node.create_subscription(BeadPosition, TOPIC_BEAD_POSITION, self._on_position, CONTROL_QOS)

    def _on_position(self, msg) -> None:
        stamp = msg_to_time(msg.header.stamp)
        if self.first_s is None:
            self.first_s = stamp
        self.time_s = stamp - self.first_s
        self.frames += 1
        self._changed.set()

    def wait_for_progress(self, timeout_s: float, logs: Path) -> float:
        """Block until a new frame arrives; RuntimeError after timeout_s of wall time without one."""
        if not self._changed.wait(timeout_s):
            raise RuntimeError(f"no new frame for {timeout_s} s after {self.frames}; see the logs in {logs}")
        self._changed.clear()
        return self.time_s
