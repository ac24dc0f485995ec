"""Actions at exact ticks of a lock-step graph: the session side of the hold protocol (hexapole_msgs/LockstepHold).

In lock-step the simulator runs as fast as the loop answers, far ahead of any
client that acts when it sees time pass. A session that must act at simulated
time t (a setpoint, a parameter change, a stage step) therefore *holds* the
simulator at t: before the frame of the tick at t the simulator publishes
/clock = t and waits while any session's hold lies at or before t. The
session sees /clock reach t, carries out its actions, waits for each to be
acknowledged (the parameter service's answer; the controller's
/hexapole/controller/active_setpoint echo of a setpoint), then moves its hold
to its next action time, which releases the tick. Every action lands at its
planned tick on any machine at any load, so a seeded run is the same
message for message. The simulator drops a hold that stops the loop for
longer than its hold_timeout_s (a session that died) and counts it.

Typical use (the node must be spun by an executor elsewhere):

    actions = LockstepActions(node)
    actions.hold(t1)                  # before the simulator starts, or while it is held
    actions.wait_until(t1, timeout)   # /clock == t1, the simulator waits
    ...carry out the actions due at t1, wait for their acknowledgements...
    actions.hold(t2)                  # releases t1; next stop at t2
    actions.done()                    # no more actions
"""

from __future__ import annotations

import threading
import time

from hexapole_msgs.msg import LockstepHold
from rclpy.duration import Duration
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from hexapole_common.ros_conventions import CONTROL_QOS, LATCHED_QOS, TOPIC_CLOCK, TOPIC_LOCKSTEP_HOLD, msg_to_time, time_to_msg

TICK_TOLERANCE_S = 1e-7
"""Clock values within this of an action time count as that tick (stamps are integer nanoseconds)."""


class Stalled(RuntimeError):
    """The simulator's clock did not move for the allowed wall time."""


class LockstepActions:
    """Hold a lock-step simulator at chosen simulated times (s) and follow its /clock reliably."""

    def __init__(self, node: Node, session: str | None = None) -> None:
        self.session = session or node.get_fully_qualified_name()
        self.time_s: float | None = None  # newest /clock, s
        self.ticks_seen = 0
        self._changed = threading.Condition()
        self._publisher = node.create_publisher(LockstepHold, TOPIC_LOCKSTEP_HOLD, LATCHED_QOS)
        # Reliable, unlike the best-effort clock subscription of rclpy's time source: no tick is skipped.
        node.create_subscription(Clock, TOPIC_CLOCK, self._on_clock, CONTROL_QOS)

    def _on_clock(self, msg: Clock) -> None:
        with self._changed:
            self.time_s = msg_to_time(msg.clock)
            self.ticks_seen += 1
            self._changed.notify_all()

    def hold(self, until_s: float) -> None:
        """Ask the simulator not to publish the frame of the tick at until_s (s) before the next hold or done()."""
        self._publisher.publish(LockstepHold(session=self.session, until=time_to_msg(until_s), done=False))

    def hold_delivered(self, until_s: float, timeout_s: float) -> bool:
        """hold(until_s), then wait until every matched reader (the simulator) has acknowledged it (about a heartbeat, ~1 s).

        For a session that joins a running loop: once delivered, a hold still ahead of /clock is sure to stop the loop there."""
        self.hold(until_s)
        return self._publisher.wait_for_all_acked(Duration(seconds=timeout_s))

    def done(self, delivery_timeout_s: float = 0.0) -> bool:
        """No more actions: the simulator forgets this session's hold.

        A session about to exit passes delivery_timeout_s (s) to wait until the simulator has the message
        (else the loop would wait out its hold_timeout_s); returns whether it was acknowledged.
        """
        self._publisher.publish(LockstepHold(session=self.session, done=True))
        return delivery_timeout_s <= 0 or self._publisher.wait_for_all_acked(Duration(seconds=delivery_timeout_s))

    def simulator_matched(self) -> bool:
        """The simulator has discovered this session's hold publisher."""
        return self._publisher.get_subscription_count() >= 1

    def wait_until(self, t_s: float, stall_timeout_s: float) -> float:
        """Block until /clock reaches t_s (s); Stalled after stall_timeout_s of wall time with no new tick. Returns the clock."""
        with self._changed:
            while self.time_s is None or self.time_s < t_s - TICK_TOLERANCE_S:
                seen = self.ticks_seen
                if not self._changed.wait_for(lambda: self.ticks_seen != seen, stall_timeout_s):
                    now = "no /clock yet" if self.time_s is None else f"/clock at {self.time_s:.3f} s"
                    raise Stalled(f"the lock-step simulator did not advance for {stall_timeout_s} s ({now}, waiting for {t_s:.3f} s)")
            return self.time_s

    def wait_for_match(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not self.simulator_matched():
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True
