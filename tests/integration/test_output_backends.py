"""The coil output node with a hardware backend that cannot start: it exits at once with the reason."""

from __future__ import annotations

import importlib.util
import subprocess
import sys


def test_output_node_with_missing_nidaqmx_exits_with_the_reason():
    started = subprocess.run([sys.executable, "-m", "hexapole_control.coil_output_node", "--ros-args", "-p", "backend:=nidaqmx"],
                             capture_output=True, text=True, timeout=60)
    assert started.returncode == 2, started.stdout + started.stderr  # node_runner: a refused configuration
    expected = "nidaqmx is not installed" if importlib.util.find_spec("nidaqmx") is None else "backend 'nidaqmx'"
    assert expected in started.stderr, started.stderr


def test_output_node_with_a_misconfigured_daq_exits_with_the_reason():
    started = subprocess.run([sys.executable, "-m", "hexapole_control.coil_output_node", "--ros-args", "-p", "backend:=dry_run",
                              "-p", "current_limit_a:=2.0"], capture_output=True, text=True, timeout=60)
    assert started.returncode == 2, started.stdout + started.stderr
    assert "current_limit_a 2.0 A is above the amplifier rating 1.2 A" in started.stderr, started.stderr


def test_lockstep_loop_runs_through_the_dry_run_backend(probe, params_file, tmp_path):
    """Every frame answered through the dry-run backend: the simulator counts no missed deadline."""
    from hexapole_bringup.graph import COIL_OUTPUT, SIMULATOR, Graph

    ticks = 100
    path = params_file({SIMULATOR: {"seed": 2, "max_ticks": ticks, "min_position_subscribers": 2},
                        COIL_OUTPUT: {"backend": "dry_run"}})
    graph = Graph(path, tmp_path / "logs")
    simulator_log = graph.nodes[SIMULATOR].log_path
    with graph:
        probe.wait_for(lambda: simulator_log.exists() and "max_ticks reached" in simulator_log.read_text(), 120, "the simulator's last tick")
    codes = graph.stop()
    assert codes[COIL_OUTPUT] == 0, codes
    assert f"max_ticks reached: {ticks} ticks, 0 missed deadlines" in simulator_log.read_text()
    assert "dry run: would apply" in graph.nodes[COIL_OUTPUT].log_path.read_text()
