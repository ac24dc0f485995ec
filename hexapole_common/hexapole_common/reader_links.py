"""Lock-step start-up: a node's answers reach their readers before the node takes the input it answers.

The simulator starts the loop once it sees every node in its own graph, but whether the controller's command
writer has matched the coil output's reader (or the output's writer the simulator's reader) is known only inside
those processes: DDS discovery runs in each participant on its own. A frame answered before its reader matched
is lost (volatile durability), so that tick's answer never arrives and the run differs from one with faster
discovery. Each loop node in lock-step therefore subscribes to its input only once its output's writer has
matched its named readers and every other reader its graph shows; the simulator, which waits for those input
subscriptions, then starts a loop whose links are all matched.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.publisher import Publisher


def reaches_readers(node: Node, publisher: Publisher, topic: str, reader_nodes: Iterable[str]) -> bool:
    """True when the node's graph shows a reader of topic from each of reader_nodes and the publisher has matched
    at least as many readers as the graph shows (a reader seen in the graph but not yet matched holds it back)."""
    infos = node.get_subscriptions_info_by_topic(topic)
    present = {info.node_name for info in infos}
    return all(name in present for name in reader_nodes) and publisher.get_subscription_count() >= len(infos)


class SubscribeWhenReached:
    """Calls subscribe() once reaches_readers holds, checked every period_s of steady time, or after wait_s with a
    warning (a reader that never matches, such as one with incompatible QoS, must not keep the node deaf)."""

    def __init__(self, node: Node, publisher: Publisher, topic: str, reader_nodes: Iterable[str],
                 subscribe: Callable[[], None], wait_s: float = 10.0, period_s: float = 0.02) -> None:
        self._node, self._publisher, self._topic = node, publisher, topic
        self._reader_nodes = tuple(reader_nodes)
        self._subscribe = subscribe
        self._deadline = time.monotonic() + wait_s
        self.done = False
        self._timer = node.create_timer(period_s, self._check, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _check(self) -> None:
        if self.done:
            return
        reached = reaches_readers(self._node, self._publisher, self._topic, self._reader_nodes)
        if not reached and time.monotonic() < self._deadline:
            return
        self.done = True
        self._timer.cancel()
        if reached:
            self._node.get_logger().info(f"{self._topic} reaches {', '.join(self._reader_nodes)} and every reader seen: "
                                         "subscribing to the input")
        else:
            self._node.get_logger().warning(f"{self._topic}: not matched with {', '.join(self._reader_nodes)} and every reader "
                                            "seen in time; subscribing to the input anyway (the first answers may be lost)")
        self._subscribe()
