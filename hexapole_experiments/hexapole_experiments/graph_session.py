"""Run one experiment plan through the ROS graph and keep its raw data as a rosbag2 bag.

A plan is a duration and a list of timed actions (controller parameters to
set, setpoints to send) on the simulated time line. `run_plan` writes the
parameters file (config/graph.yaml plus the plan's overrides), starts the
graph (simulator, [tracker,] controller, coil output) and the recorder
(hexapole_bag, one more process), waits for the loop's simulated time to
reach each action's time and carries it out, and stops everything after the
duration. The run's folder then holds:

    bag/           rosbag2 MCAP bag: positions, truth, controller status,
                   command and applied currents, setpoints (+ images if asked)
    graph.yaml     the parameters every node started with
    run.json       the plan, the time mode, the measurement backend, seed, date
    logs/          one log per node

Lock-step by default (deterministic, as fast as the machine allows); the
actions are taken when the client sees the first frame at or after their time,
so in lock-step they land a few ticks late: the analysis segments by what the
controller reports it used (ControllerStatus carries the gain and the
reference of every tick), never by the plan's times. Setpoints are shaped by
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

from hexapole_control.parameter_client import set_parameter
from hexapole_control.parameters_file import write_with_overrides
from hexapole_control.ros_conventions import (
    CONTROL_QOS, TOPIC_APPLIED, TOPIC_BEAD_POSITION, TOPIC_COMMAND, TOPIC_CONTROLLER_STATUS, TOPIC_IMAGE, TOPIC_SETPOINT,
    TOPIC_TRUE_POSITION, msg_to_time,
)
from hexapole_control.setpoint_publisher import SetpointPublisher
from hexapole_sim.graph import CONTROLLER, SIMULATOR, TRACKER, Graph, NodeProcess
from hexapole_sim.topic_collector import TopicCollector

REPO = Path(__file__).resolve().parents[2]
DEFAULT_PARAMS = REPO / "config" / "graph.yaml"
RECORDER = "hexapole_recorder"
RECORDED_TOPICS = (TOPIC_BEAD_POSITION, TOPIC_TRUE_POSITION, TOPIC_CONTROLLER_STATUS, TOPIC_COMMAND, TOPIC_APPLIED, TOPIC_SETPOINT)
SAMPLE_TIME_S = 0.005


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
    params_file: Path = DEFAULT_PARAMS
    stall_timeout_s: float = 30.0


class RunInterrupted(Exception):
    """The run was stopped (Ctrl-C) before its end; its bag holds what was recorded."""


def _subscribers(options: SessionOptions) -> dict:
    """How many readers the simulator must see before it starts: the loop's nodes, the recorder and this client."""
    positions = 3 + 1  # controller, coil output, recorder, client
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
    if options.time_mode == "lockstep":
        simulator.update(_subscribers(options))
    params = write_with_overrides(options.params_file, overrides, out / "graph.yaml")
    record = {"plan": asdict(plan), "time_mode": options.time_mode, "measurement": options.measurement,
              "z_model_file": options.z_model_file, "seed": options.seed, "sample_time_s": SAMPLE_TIME_S,
              "started": datetime.datetime.now().isoformat(timespec="seconds"), "complete": False}
    (out / "run.json").write_text(json.dumps(record, indent=1))

    graph = Graph(params, out / "logs", time_mode=options.time_mode, with_tracker=with_tracker)
    topics = RECORDED_TOPICS + ((TOPIC_IMAGE,) if options.record_images else ())
    recorder = [sys.executable, "-m", "hexapole_bag.recorder_node", "-o", str(out / "bag"), *topics]
    if options.time_mode == "lockstep":
        recorder.append("--use-sim-time")
    graph.nodes[RECORDER] = NodeProcess(RECORDER, recorder, out / "logs" / f"{RECORDER}.log")

    owns_rclpy = not rclpy.ok()
    if owns_rclpy:
        rclpy.init()
    collector = TopicCollector("hexapole_experiment")
    clock = _LoopClock(collector)
    sender = SetpointPublisher(collector.node)
    param_node = Node("hexapole_experiment_parameters")  # not spun by the collector: the parameter client spins it
    wall_start = time.monotonic()
    interrupted = False
    try:
        graph.start()
        if not sender.wait_for_controller(60):
            raise RuntimeError(f"the controller did not appear; see {out / 'logs'}")
        pending = sorted(plan.actions, key=lambda a: a.at_s)
        while clock.frames < ticks:
            now = clock.wait_for_progress(options.stall_timeout_s, out / "logs")
            while pending and now >= pending[0].at_s:
                _carry_out(pending.pop(0), sender, param_node)
            if progress is not None:
                progress(now)
        record["wall_s"] = time.monotonic() - wall_start
        record["frames"] = clock.frames
        record["complete"] = True
    except KeyboardInterrupt:
        interrupted = True
        record["interrupted_at_s"] = clock.time_s
    finally:
        codes = graph.stop()
        record["exit_codes"] = codes
        param_node.destroy_node()
        collector.close()
        if owns_rclpy:
            rclpy.try_shutdown()
        (out / "run.json").write_text(json.dumps(record, indent=1))
    if interrupted:
        raise RunInterrupted(f"{plan.name} interrupted at {record['interrupted_at_s']:.2f} s; partial data in {out / 'bag'}")
    return out


def _carry_out(action: Action, sender: SetpointPublisher, param_node: Node) -> None:
    for name, value in action.parameters.items():
        ok, reason, _ = set_parameter(param_node, CONTROLLER, name, json.dumps(value) if not isinstance(value, str) else value)
        if not ok:
            raise RuntimeError(f"the controller refused {name} = {value!r}: {reason}")
    if action.setpoint_m is not None:
        sender.send(action.setpoint_m)


class _LoopClock:
    """The loop's time: the stamp of the newest bead position (seconds after the first frame) and the frame count."""

    def __init__(self, collector: TopicCollector) -> None:
        from hexapole_msgs.msg import BeadPosition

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
