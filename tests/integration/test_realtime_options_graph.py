"""The launcher's real-time options reach every node: applied (the node process's policy read back) when permitted,
and a refused option ends the node with the reason (here forced by a priority out of range, which no permission allows)."""

from __future__ import annotations

import os
import time

from hexapole_common.realtime_scheduling import RealtimeOptions, fifo_permitted, threads_of
from hexapole_bringup.graph import NODE_MODULES, Graph, graph_params_file



def wait_for_logs(graph: Graph, text: str, timeout_s: float = 60.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if all(node.log_path.exists() and text in node.log_path.read_text() for node in graph.nodes.values()):
            return True
        time.sleep(0.2)
    return False


def test_every_node_runs_sched_fifo_or_says_why_not(tmp_path):
    graph = Graph(graph_params_file(), tmp_path / "fifo", time_mode="realtime", realtime=RealtimeOptions(10, freeze_gc=True))
    with graph:
        if fifo_permitted():
            assert wait_for_logs(graph, "real time: SCHED_FIFO priority 10"), {n: p.log_path.read_text()[-400:] for n, p in graph.nodes.items()}
            for node in graph.nodes.values():
                threads = threads_of(node.process.pid)  # DDS's receive threads too: they deliver every message
                assert len(threads) > 1
                assert [os.sched_getscheduler(tid) for tid in threads] == [os.SCHED_FIFO] * len(threads)
                assert [os.sched_getparam(tid).sched_priority for tid in threads] == [10] * len(threads)
        else:
            assert wait_for_logs(graph, "real-time option refused: SCHED_FIFO priority 10")
    refused = Graph(graph_params_file(), tmp_path / "refused", time_mode="realtime", realtime=RealtimeOptions(100))  # out of 1..99: refused whatever the permissions
    with refused:
        assert wait_for_logs(refused, "real-time option refused: SCHED_FIFO priority 100"), "no refusal logged"
        deadline = time.monotonic() + 30
        while any(refused.running().values()) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert [node.process.returncode for node in refused.nodes.values()] == [3] * len(NODE_MODULES)
