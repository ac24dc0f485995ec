"""Every loop node reports its rate and counters on /diagnostics."""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray

from hexapole_common.ros_diagnostics import TOPIC_DIAGNOSTICS, WARN
from hexapole_bringup.graph import COIL_OUTPUT, CONTROLLER, SIMULATOR, Graph


def test_nodes_publish_diagnostics(probe, params_file, tmp_path):
    path = params_file({SIMULATOR: {"seed": 2}})
    arrays = probe.collect(DiagnosticArray, TOPIC_DIAGNOSTICS, 10)

    def latest_status(name):
        return [s for a in list(arrays) for s in a.status if s.name == name][-1]

    def latest(name):
        return {kv.key: kv.value for kv in latest_status(name).values}

    def reports(name):
        return sum(s.name == name for a in list(arrays) for s in a.status)

    with Graph(path, tmp_path / "logs"):
        # the loop starts when discovery is done, a time that depends on the machine: wait for the output to have taken
        # commands, then for one more report of each node, so that every rate read covers a period of a running loop
        probe.wait_for(lambda: reports(COIL_OUTPUT) and int(latest(COIL_OUTPUT)["accepted"]) > 100, 60, "output accepting commands")
        seen = {name: reports(name) for name in (SIMULATOR, CONTROLLER, COIL_OUTPUT)}
        for name, count in seen.items():
            probe.wait_for(lambda: reports(name) > count, 60, f"{name} diagnostics")
        # read while the loop runs: a report a node sends as the graph stops covers a period with no ticks (rate 0)
        sim, ctrl, out = latest(SIMULATOR), latest(CONTROLLER), latest(COIL_OUTPUT)
        sim_level = latest_status(SIMULATOR).level
    assert float(out["loop_rate_hz"]) > 50 and out["safe_state"] == "False" and int(out["rejected_non_finite"]) == 0
    assert int(out["accepted"]) > 100 and out["backend"] == "sim"
    assert float(sim["loop_rate_hz"]) > 50 and sim["time_mode"] == "lockstep"
    # a missed deadline (rare: the lock-step start can race discovery under load) must show as WARN, and only then
    assert (sim_level == WARN) == (int(sim["missed_deadlines"]) > 0)
    assert float(ctrl["loop_rate_hz"]) > 50 and ctrl["mode"] == "minimum_variance" and int(ctrl["rejected_setpoints"]) == 0
