"""An rclpy node that spins in a background thread and keeps every message of chosen topics.

Used by the main job (trap_and_move) and the integration tests to watch the graph.
"""

from __future__ import annotations

import threading
import time

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node


class TopicCollector:
    def __init__(self, name: str = "hexapole_collector") -> None:
        self.node = Node(name)
        self.messages: dict[str, list] = {}
        self.subscriptions: dict[str, object] = {}
        self.receive_times: dict[str, list] = {}
        self._lock = threading.Lock()
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def collect(self, msg_type, topic: str, qos) -> list:
        """Subscribe and return the (growing) list of messages received on `topic`."""
        store = self.messages.setdefault(topic, [])
        times = self.receive_times.setdefault(topic, [])

        def keep(msg):
            with self._lock:
                times.append(time.time())
                store.append(msg)

        self.subscriptions[topic] = self.node.create_subscription(msg_type, topic, keep, qos)
        return store

    def matched_publishers(self, topic: str) -> int:
        """How many publishers the subscription to `topic` is matched with (discovery done for that pair)."""
        return self.subscriptions[topic].get_publisher_count()

    def received(self, topic: str) -> list[tuple[float, object]]:
        """(time.time() at receipt, message) of every message received on `topic` so far."""
        with self._lock:
            return list(zip(self.receive_times[topic], self.messages[topic]))

    def wait_for(self, condition, timeout_s: float, what) -> None:
        """Poll `condition` until true; AssertionError naming `what` (a string, or a function giving one) after timeout_s."""
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s} s waiting for {what() if callable(what) else what}")
            time.sleep(0.02)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
