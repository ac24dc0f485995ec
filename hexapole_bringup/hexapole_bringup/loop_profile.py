"""Where a loop node's CPU time per frame goes: run a node module with its executor, DDS and core calls timed.

`python -m hexapole_bringup.loop_profile OUT.json MODULE [node arguments]` runs MODULE (for example
hexapole_control.controller_node) as `python -m MODULE` would, with these calls wrapped, and at exit writes
the CPU time (time.thread_time: this thread's CPU, not wall time, so waiting for a core or for a message costs
nothing) spent in each, exclusive of the wrapped calls inside it, per thread:

- `executor`: SingleThreadedExecutor.spin_once (its Python bookkeeping: the wait set rebuilt on every call) or
  EventsExecutor.spin_once (C++: wait, take, deserialise and dispatch);
- `rcl wait`: the wait inside the SingleThreadedExecutor (rcl and DDS);
- `take`: the SingleThreadedExecutor's take of a message (rcl, DDS, the conversion to a Python message);
- `publish`: Publisher.publish (the conversion from Python, serialisation, DDS delivery to the readers);
- `callback TOPIC` / `timer NAME`: the node's own Python in that callback (message building, bookkeeping);
- `core: ...`: the pure cores of CORE_CALLS (render, plant, servo, tracker, output safety).

`scripts/benchmark-loop --only profile` runs the lock-step graph with every node so wrapped and prints the
table (docs/benchmarks.md, "Where a frame's time goes"). Each wrapped call costs about 1-2 us of clock reads.
"""

from __future__ import annotations

import atexit
import importlib
import json
import runpy
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import rclpy.executors
import rclpy.node
import rclpy.publisher
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

CORE_CALLS = {
    "hexapole_sim.image_backend:CameraBackend.frame": "core: render",
    "hexapole_sim.plant:BeadPlant.step": "core: plant step",
    "hexapole_control.servo:VisualServo.update": "core: servo update",
    "hexapole_tracker.tracker:Tracker.track": "core: tracker",
    "hexapole_control.output_safety:CoilOutputSafety.on_command": "core: output safety",
}
EXECUTOR_CALLS = {
    "rclpy.executors:SingleThreadedExecutor.spin_once": "executor",
    "rclpy.impl.implementation_singleton:rclpy_implementation.EventsExecutor.spin_once": "executor",
    "rclpy.impl.implementation_singleton:rclpy_implementation.WaitSet.wait": "rcl wait",
    "rclpy.executors:Executor._take_subscription": "take",
    "rclpy.publisher:Publisher.publish": "publish",
}


class CpuAccounts:
    """CPU seconds and calls per (thread name, category), each call's time exclusive of the timed calls inside it."""

    def __init__(self) -> None:
        self.totals: dict[tuple[str, str], list] = defaultdict(lambda: [0.0, 0])
        self._local = threading.local()

    def timed(self, category: str, function):
        def wrapper(*args, **kwargs):
            stack = self._local.__dict__.setdefault("stack", [])
            now = time.thread_time()
            if stack:
                stack[-1][1] += now - stack[-1][2]  # the caller's own time up to here
            frame = [category, 0.0, now]
            stack.append(frame)
            try:
                return function(*args, **kwargs)
            finally:
                end = time.thread_time()
                stack.pop()
                entry = self.totals[(threading.current_thread().name, category)]
                entry[0] += frame[1] + end - frame[2]
                entry[1] += 1
                if stack:
                    stack[-1][2] = end  # the caller's clock restarts
        return wrapper

    def wrap(self, path: str, category: str) -> None:
        """Replace module:Class.method (or module:function) by its timed version."""
        module_name, attribute = path.split(":")
        owner = importlib.import_module(module_name)
        *owners, name = attribute.split(".")
        for part in owners:
            owner = getattr(owner, part)
        setattr(owner, name, self.timed(category, getattr(owner, name)))

    def as_json(self) -> dict:
        return {f"{thread}|{category}": value for (thread, category), value in self.totals.items()}


def instrument(accounts: CpuAccounts) -> None:
    """Wrap the executor, DDS and core calls, and every subscription and timer callback the node creates from now on."""
    _rclpy.EventsExecutor  # noqa: B018 - loaded with rclpy; named here so a missing one fails loudly
    for path, category in {**EXECUTOR_CALLS, **CORE_CALLS}.items():
        accounts.wrap(path, category)
    create_subscription, create_timer = rclpy.node.Node.create_subscription, rclpy.node.Node.create_timer

    def timed_subscription(self, msg_type, topic, callback, *args, **kwargs):
        timed = accounts.timed(f"callback {topic}", callback)
        return create_subscription(self, msg_type, topic, lambda msg: timed(msg), *args, **kwargs)  # one argument, as rclpy inspects

    def timed_timer(self, period, callback, *args, **kwargs):
        timed = accounts.timed(f"timer {getattr(callback, '__qualname__', 'callback')}", callback)
        return create_timer(self, period, lambda: timed(), *args, **kwargs)

    rclpy.node.Node.create_subscription, rclpy.node.Node.create_timer = timed_subscription, timed_timer


def summary(accounts_json: dict, frames: int) -> dict[str, float]:
    """CPU ms per frame per category (all threads summed) from one node's written accounts."""
    per_frame: dict[str, float] = defaultdict(float)
    for key, (seconds, _calls) in accounts_json.items():
        category = key.split("|", 1)[1]
        if category.startswith("callback ") or category.startswith("timer "):
            category = "node's own Python (callbacks, messages)"
        per_frame[category] += seconds / frames * 1e3
    return dict(per_frame)


def main(argv=None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) < 2:
        raise SystemExit("usage: python -m hexapole_bringup.loop_profile OUT.json MODULE [node arguments]")
    out, module = Path(argv[0]), argv[1]
    accounts = CpuAccounts()
    instrument(accounts)
    atexit.register(lambda: out.write_text(json.dumps(accounts.as_json(), indent=1)))
    sys.argv = [module, *argv[2:]]
    runpy.run_module(module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
