"""`scripts/watch`: what the loop is doing, one line per interval, without ros2cli (like `ros2 topic echo`, summarised).

Subscribes /hexapole/controller/status and /hexapole/coil_currents/applied and
prints, every --interval seconds of wall time: the mode and gain, the
reference (um), the mean measured position and its std over the interval (nm),
the share of ticks whose force was scaled to capacity, the largest applied
current (A), whether the output is in its safe state, and the refusal
counters. The statistics are plain numpy over the interval's ticks.
"""

from __future__ import annotations

import argparse
import signal
import threading
import time

import numpy as np
import rclpy
from hexapole_msgs.msg import CoilCurrents, ControllerStatus
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from hexapole_common.ros_conventions import CONTROL_QOS, TOPIC_APPLIED, TOPIC_CONTROLLER_STATUS, point_to_array


def summary_line(statuses: list, applied: list) -> str:
    """One line for the ticks received in an interval (pure: messages in, text out)."""
    if not statuses:
        return "no controller status (is the graph running, same ROS_DOMAIN_ID?)"
    last = statuses[-1]
    measured = np.array([point_to_array(s.setpoint_m) - point_to_array(s.error_m) for s in statuses])
    saturated = np.mean([s.saturated for s in statuses])
    currents = np.array([list(m.currents_a) for m in applied]) if applied else np.zeros((1, 6))
    safe = any(m.safe_state for m in applied)
    return (f"{last.mode} {last.gain_n_per_m * 1e6:.3g} uN/m | reference {np.round(point_to_array(last.setpoint_m) * 1e6, 3).tolist()} um | "
            f"measured mean {np.round(measured.mean(axis=0) * 1e6, 3).tolist()} um, std {np.round(measured.std(axis=0) * 1e9, 1).tolist()} nm "
            f"({len(statuses)} ticks) | saturated {saturated:.0%} | max |I| {np.abs(currents).max():.3f} A{' | SAFE STATE' if safe else ''} | "
            f"refused: {last.rejected_setpoints} setpoints, {last.rejected_measurements} measurements")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="scripts/watch", description=__doc__.split("\n\n")[0])
    parser.add_argument("--interval", type=float, default=1.0, help="seconds between lines (default 1)")
    parser.add_argument("--count", type=int, default=0, help="stop after this many lines (default: until Ctrl-C)")
    args = parser.parse_args(argv)
    # Ctrl-C and SIGTERM end the loop (no traceback); a closed pipe (`scripts/watch | head`) ends the process quietly.
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = Node("hexapole_watch")
    lock = threading.Lock()
    statuses, applied = [], []

    def keep(store):
        def callback(msg):
            with lock:
                store.append(msg)
        return callback

    status_sub = node.create_subscription(ControllerStatus, TOPIC_CONTROLLER_STATUS, keep(statuses), CONTROL_QOS)
    node.create_subscription(CoilCurrents, TOPIC_APPLIED, keep(applied), CONTROL_QOS)
    lines = 0
    try:
        next_line = time.monotonic() + args.interval
        while rclpy.ok() and not stop.is_set() and (not args.count or lines < args.count):
            rclpy.spin_once(node, timeout_sec=0.05)
            if time.monotonic() >= next_line:
                with lock:
                    taken_s, taken_a = statuses[:], applied[:]
                    statuses.clear()
                    applied.clear()
                if not taken_s and status_sub.get_publisher_count() == 0:
                    print(f"waiting for a publisher of {TOPIC_CONTROLLER_STATUS} (is the graph running, same ROS_DOMAIN_ID?)",
                          flush=True)
                else:
                    print(summary_line(taken_s, taken_a), flush=True)
                lines += 1
                next_line += args.interval
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
