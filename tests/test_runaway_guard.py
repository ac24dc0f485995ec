"""benchmark_loop.RunawayGuard: a SCHED_FIFO run that outlives its longest expected length has its nodes killed."""

from __future__ import annotations

import time
import types

from hexapole_bringup.benchmark_loop import RunawayGuard


def fake_graph():
    killed = []
    return types.SimpleNamespace(nodes={"sim": None, "controller": None}, kill=killed.append), killed


def test_a_run_past_its_limit_has_its_nodes_killed(capsys):
    graph, killed = fake_graph()
    with RunawayGuard(graph, 80, 0.05) as guard:
        time.sleep(0.5)
    assert guard.tripped and killed == ["sim", "controller"]
    assert "still going after 0 s (the nodes starve the machine): its nodes were killed" in capsys.readouterr().err


def test_a_run_within_its_limit_is_left_alone():
    graph, killed = fake_graph()
    with RunawayGuard(graph, 99, 30) as guard:  # priority 99 + 1 is capped at the system's maximum
        pass
    assert not guard.tripped and killed == [] and guard.priority == 99
