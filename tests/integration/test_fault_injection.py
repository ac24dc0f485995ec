"""Kill -9 each loop node in turn while the loop runs (issue 6's fault injection).

Image source (the simulator; the file camera node in an open chain), tracker
or controller killed: the output node reaches its safe state within its
command timeout and says why; restarting the node resumes control. Output
node killed: the simulator's amplifiers see no input and drive zero current.
The simulator, controller and output node run in real time; the tracker in
the camera loop runs in lock-step (rendering a 128 x 128 frame takes about
16 ms, more than the 5 ms period: test_kill_the_tracker_... says more).

Timing margin: the watchdog looks every 5 ms; on this shared 2-core machine
its timer can itself be late by tens of ms (docs/benchmarks.md shows stalls),
so the safe state is required within timeout + 60 ms of the last command.
"""

from __future__ import annotations

import cv2
import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from hexapole_msgs.msg import CoilCurrents

from hexapole_common.ros_conventions import CONTROL_QOS, TOPIC_APPLIED, msg_to_time
from hexapole_common.ros_diagnostics import TOPIC_DIAGNOSTICS
from hexapole_sim.camera import BeadCamera
from hexapole_bringup.graph import CAMERA, COIL_OUTPUT, CONTROLLER, SIMULATOR, TRACKER, Graph

TIMEOUT_S = 0.05
MARGIN_S = 0.06
TS = 0.005


def answered(m: CoilCurrents) -> bool:
    return not m.safe_state and msg_to_time(m.measurement_stamp) > 0


def kill_and_restart(graph: Graph, probe, applied: list, victim: str, bound_s: float, wait_s: float = 120) -> str:
    """Kill -9 `victim` while control runs; check the watchdog's safe state within bound_s of the last answered
    command (header stamps, the output node's clock) with zero current; restart it and wait for control. Returns the reason."""
    probe.wait_for(lambda: sum(answered(m) for m in applied[-100:]) >= 50, wait_s, f"control running before killing {victim}")
    mark = len(applied)
    graph.kill(victim)
    probe.wait_for(lambda: any(m.safe_state for m in applied[mark:]), 30, f"the safe state after killing {victim}")
    first_safe = next(i for i in range(mark, len(applied)) if applied[i].safe_state)
    last_command = max(msg_to_time(m.header.stamp) for m in applied[:first_safe] if answered(m))
    safe = applied[first_safe]
    assert "watchdog" in safe.reason, safe.reason
    assert msg_to_time(safe.header.stamp) - last_command <= bound_s, (victim, safe.reason)
    assert all(c == 0.0 for c in safe.currents_a)
    restart_mark = len(applied)
    graph.start(victim)

    def not_resumed() -> str:
        since = applied[restart_mark:]
        reasons = sorted({m.reason for m in since if m.safe_state})
        return (f"control resumed after restarting {victim}: {len(since)} applied currents since, {sum(answered(m) for m in since)} "
                f"answered, safe-state reasons {reasons}\n{graph.log_tails()}")

    probe.wait_for(lambda: sum(answered(m) for m in applied[restart_mark:]) >= 50, wait_s, not_resumed)
    return safe.reason


def test_kill_each_node_then_restart(probe, params_file, tmp_path):
    path = params_file({SIMULATOR: {"seed": 5}})
    applied = probe.collect(CoilCurrents, TOPIC_APPLIED, CONTROL_QOS)
    diagnostics = probe.collect(DiagnosticArray, TOPIC_DIAGNOSTICS, 10)
    graph = Graph(path, tmp_path / "logs", time_mode="realtime")
    graph.start()
    try:
        for victim in (SIMULATOR, CONTROLLER):
            kill_and_restart(graph, probe, applied, victim, TIMEOUT_S + MARGIN_S)

        def simulator_input():
            found = [kv.value for a in list(diagnostics) for s in a.status if s.name == SIMULATOR for kv in s.values if kv.key == "coil_input"]
            return found[-1] if found else None

        probe.wait_for(lambda: simulator_input() == "fresh", 30, "the simulator seeing coil currents")
        mark = len(diagnostics)
        graph.kill(COIL_OUTPUT)
        probe.wait_for(lambda: len(diagnostics) > mark and simulator_input() == "stale: zero current", 30, "zero current after the output node died")
    finally:
        graph.stop()


def test_kill_the_tracker_in_the_camera_loop_then_restart(probe, params_file, tmp_path, z_model_file):
    """The camera loop (simulator camera backend, 128 x 128 mono16 -> tracker -> controller -> output), in lock-step:
    rendering takes about 16 ms a frame, so real time at 200 Hz misses most deadlines, while lock-step answers every
    frame at 20-25 frames/s of wall time (the whole test takes about 25 s). With the tracker dead, the simulator's
    clock moves one tick per answer_timeout_s (0.2 s of wall time) and the output node's watchdog, on that clock,
    must reach the safe state within command_timeout_s of simulated time (plus its period and one tick)."""
    path = params_file({SIMULATOR: {"seed": 5, "min_applied_subscribers": 2, "answer_timeout_s": 0.2},  # a dead tracker: 0.2 s a tick
                        TRACKER: {"z_model_file": str(z_model_file)}})
    applied = probe.collect(CoilCurrents, TOPIC_APPLIED, CONTROL_QOS)
    graph = Graph(path, tmp_path / "logs", with_tracker=True)
    graph.start()
    try:
        reason = kill_and_restart(graph, probe, applied, TRACKER, TIMEOUT_S + 2 * TS)
        print(f"\ntracker killed: {reason}")
        assert all(graph.running().values()), graph.running()
    finally:
        graph.stop()


def test_kill_the_file_camera_node_in_an_open_chain_then_restart(probe, params_file, tmp_path, z_model_file):
    """Real time, no simulator: the camera node plays a looping FFV1 video of a simulated bead at 200 frames/s into
    the tracker, the controller and the output node (open loop: the bead does not move). Killing the camera node
    starves the chain; the output node reaches its safe state within its timeout; a restarted camera node resumes it."""
    camera = BeadCamera()
    rng = np.random.default_rng(3)
    frames = [camera.sample_frame(camera.expected_image_e([x, 0.0, 0.0]), rng) for x in np.linspace(-50e-9, 50e-9, 10)]
    video = tmp_path / "bead.mkv"
    writer = cv2.VideoWriter(str(video), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*"FFV1"), 200.0, (128, 128),
                             [cv2.VIDEOWRITER_PROP_DEPTH, cv2.CV_16U, cv2.VIDEOWRITER_PROP_IS_COLOR, 0])
    for frame in frames:
        writer.write(frame)
    writer.release()
    path = params_file({CAMERA: {"backend": "video_file", "path": str(video), "loop": True, "frame_rate_hz": 200.0},
                        TRACKER: {"z_model_file": str(z_model_file)}})
    applied = probe.collect(CoilCurrents, TOPIC_APPLIED, CONTROL_QOS)
    graph = Graph(path, tmp_path / "logs", time_mode="realtime", nodes=(CAMERA, CONTROLLER, COIL_OUTPUT), with_tracker=True)
    graph.start()
    try:
        reason = kill_and_restart(graph, probe, applied, CAMERA, TIMEOUT_S + MARGIN_S)
        print(f"\ncamera node killed: {reason}")
    finally:
        graph.stop()
