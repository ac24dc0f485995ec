"""Fixtures for tests that start real nodes on real DDS.

Isolation: scripts/test gives each run its own ROS_DOMAIN_ID, and
scripts/env.sh points Fast DDS at the loopback-only profile.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest
import rclpy
import yaml
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

REPO = Path(__file__).resolve().parents[2]


class Probe:
    """An rclpy node spinning in a background thread, collecting messages per topic."""

    def __init__(self) -> None:
        self.node = Node("test_probe")
        self.messages: dict[str, list] = {}
        self._lock = threading.Lock()
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def collect(self, msg_type, topic: str, qos) -> list:
        store = self.messages.setdefault(topic, [])

        def keep(msg):
            with self._lock:
                store.append(msg)

        self.node.create_subscription(msg_type, topic, keep, qos)
        return store

    def wait_for(self, condition, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
            time.sleep(0.02)


@pytest.fixture
def probe():
    rclpy.init()
    p = Probe()
    yield p
    p.executor.shutdown()
    p.node.destroy_node()
    rclpy.try_shutdown()


@pytest.fixture
def params_file(tmp_path):
    """Write a params YAML: the repository's config/graph.yaml with per-node overrides."""

    def write(overrides: dict[str, dict]) -> Path:
        document = yaml.safe_load((REPO / "config" / "graph.yaml").read_text())
        for node, values in overrides.items():
            document.setdefault(node, {"ros__parameters": {}})["ros__parameters"].update(values)
        path = tmp_path / "graph.yaml"
        path.write_text(yaml.safe_dump(document))
        return path

    return write
