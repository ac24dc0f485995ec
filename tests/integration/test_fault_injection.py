"""Kill -9 each loop node in turn while the loop runs in real time (issue 6's fault injection).

Image source (the simulator, until the camera and tracker exist) or controller
killed: the output node reaches its safe state within its command timeout and
says why; restarting the node resumes control. Output node killed: the
simulator's amplifiers see no input and drive zero current.

Timing margin: the watchdog looks every 5 ms; on this shared 2-core machine
its timer can itself be late by tens of ms (docs/benchmarks.md shows stalls),
so the safe state is required within timeout + 60 ms of the last command.
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray
from hexapole_msgs.msg import CoilCurrents

from hexapole_control.ros_conventions import CONTROL_QOS, TOPIC_APPLIED, msg_to_time
from hexapole_control.ros_diagnostics import TOPIC_DIAGNOSTICS
from hexapole_sim.graph import COIL_OUTPUT, CONTROLLER, SIMULATOR, Graph

TIMEOUT_S = 0.05
MARGIN_S = 0.06


def answered(m: CoilCurrents) -> bool:
    return not m.safe_state and msg_to_time(m.measurement_stamp) > 0


def test_kill_each_node_then_restart(probe, params_file, tmp_path):
    path = params_file({SIMULATOR: {"seed": 5}})
    applied = probe.collect(CoilCurrents, TOPIC_APPLIED, CONTROL_QOS)
    diagnostics = probe.collect(DiagnosticArray, TOPIC_DIAGNOSTICS, 10)
    graph = Graph(path, tmp_path / "logs", time_mode="realtime")
    graph.start()
    try:
        for victim in (SIMULATOR, CONTROLLER):
            probe.wait_for(lambda: sum(answered(m) for m in applied[-100:]) >= 50, 120, f"control running before killing {victim}")
            mark = len(applied)
            graph.kill(victim)
            probe.wait_for(lambda: any(m.safe_state for m in applied[mark:]), 30, f"the safe state after killing {victim}")
            first_safe = next(i for i in range(mark, len(applied)) if applied[i].safe_state)
            last_command = max(msg_to_time(m.header.stamp) for m in applied[:first_safe] if answered(m))
            safe = applied[first_safe]
            assert "watchdog" in safe.reason, safe.reason
            assert msg_to_time(safe.header.stamp) - last_command <= TIMEOUT_S + MARGIN_S, (victim, safe.reason)
            assert all(c == 0.0 for c in safe.currents_a)
            restart_mark = len(applied)
            graph.start(victim)
            probe.wait_for(lambda: sum(answered(m) for m in applied[restart_mark:]) >= 50, 120, f"control resumed after restarting {victim}")

        def simulator_input():
            found = [kv.value for a in list(diagnostics) for s in a.status if s.name == SIMULATOR for kv in s.values if kv.key == "coil_input"]
            return found[-1] if found else None

        probe.wait_for(lambda: simulator_input() == "fresh", 30, "the simulator seeing coil currents")
        mark = len(diagnostics)
        graph.kill(COIL_OUTPUT)
        probe.wait_for(lambda: len(diagnostics) > mark and simulator_input() == "stale: zero current", 30, "zero current after the output node died")
    finally:
        graph.stop()
