"""The launcher (scripts/run-graph): one process per node, clean Ctrl-C, no orphans even if it is killed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import psutil

from hexapole_bringup.graph import NODE_MODULES, graph_params_file

REPO_CONFIG = str(graph_params_file())


def node_children(launcher: psutil.Process) -> list[psutil.Process]:
    found = []
    for child in launcher.children(recursive=True):
        try:
            if any(module in " ".join(child.cmdline()) for module in NODE_MODULES.values()):
                found.append(child)
        except psutil.NoSuchProcess:
            pass
    return found


def start_launcher(tmp_path, preexec_fn=None) -> tuple[subprocess.Popen, list[psutil.Process]]:
    launcher = subprocess.Popen([sys.executable, "-m", "hexapole_bringup.graph", "--time-mode", "realtime", "--log-dir", str(tmp_path / "logs"), "--params", REPO_CONFIG],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, preexec_fn=preexec_fn)
    parent = psutil.Process(launcher.pid)
    deadline = time.monotonic() + 60
    children: list[psutil.Process] = []
    while time.monotonic() < deadline:
        children = node_children(parent)
        if len(children) >= len(NODE_MODULES):
            break
        time.sleep(0.1)
    assert len(children) >= len(NODE_MODULES), "the launcher did not start its three nodes"
    return launcher, children


def wait_gone(processes: list[psutil.Process], timeout_s: float) -> list[psutil.Process]:
    _, alive = psutil.wait_procs(processes, timeout=timeout_s)
    return alive


def kill_leftovers(launcher: subprocess.Popen, children: list[psutil.Process]) -> None:
    """A failed test leaves no graph behind (it would answer the next tests' topics)."""
    for process in [*children, psutil.Process(launcher.pid)] if launcher.poll() is None else children:
        try:
            process.kill()
        except psutil.NoSuchProcess:
            pass
    launcher.wait(timeout=10)


def test_ctrl_c_stops_every_node(tmp_path):
    # as a script's background job (`run-graph &` without job control): started with SIGINT ignored, Ctrl-C still stops it
    launcher, children = start_launcher(tmp_path, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        time.sleep(2.0)  # let the nodes finish starting, as a user would before pressing Ctrl-C
        launcher.send_signal(signal.SIGINT)
        output, _ = launcher.communicate(timeout=30)
        assert launcher.returncode == 0, output
        assert "stopped:" in output
        assert wait_gone(children, 5) == []
    finally:
        kill_leftovers(launcher, children)


def test_nodes_die_with_a_killed_launcher(tmp_path):
    launcher, children = start_launcher(tmp_path)
    os.kill(launcher.pid, signal.SIGKILL)
    launcher.wait(timeout=10)
    assert wait_gone(children, 15) == [], "orphaned node processes"
