"""Start a node, spin it, and shut down quietly on Ctrl-C or SIGTERM (used by every node's main).

rclpy's own signal handler is off: SIGINT and SIGTERM only end the spin, so
the node's `stop(reason)` still runs with the ROS context alive (the coil
output publishes its final zero-current message there), then the node is
destroyed and rclpy shut down. A ValueError from the node's constructor is a
refused configuration (its message on stderr, exit status 2); an exception
raised while spinning is a bug and propagates with its traceback.

Real time (realtime_scheduling.py): with HEXAPOLE_REALTIME set (by the
launcher) the options are applied once the node is built, and a refusal ends
the node with its message (exit code 3). HEXAPOLE_EXECUTOR picks the executor:
'events' (rclpy's EventsExecutor, default) or 'single' (SingleThreadedExecutor).

Why events by default: the SingleThreadedExecutor rebuilds its wait set in
Python on every spin_once, about 0.2-0.4 ms of CPU per callback, which was
most of a loop node's time per frame; the EventsExecutor dispatches from C++
(docs/benchmarks.md, "Where a frame's time goes"). It gives the same lock-step
run message for message (tests/integration/test_lockstep_graph.py runs both)
and serves the parameter services, timers on the ROS and the steady clock,
and exceptions raised in callbacks (they propagate out of spin_once, as with
the SingleThreadedExecutor).
"""

from __future__ import annotations

import inspect
import os
import signal
import sys
import threading

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.signals import SignalHandlerOptions

from .realtime_scheduling import ENV_VARIABLE, RealtimeOptions, SchedulingRefused, apply, collect_between_ticks

SPIN_TIMEOUT_S = 0.1  # how soon a signal is noticed
EXECUTOR_VARIABLE = "HEXAPOLE_EXECUTOR"


def events_executor():
    """rclpy's EventsExecutor. Its factory calls faulthandler.enable(), which needs a stderr with a file descriptor; a
    replaced stderr without one (pytest's capture, an in-process run) gets the process's own stderr for that call."""
    try:
        sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation is both an OSError and a ValueError
        replaced, sys.stderr = sys.stderr, sys.__stderr__
        try:
            return EventsExecutor()
        finally:
            sys.stderr = replaced
    return EventsExecutor()


EXECUTORS = {"events": events_executor, "single": SingleThreadedExecutor}
DEFAULT_EXECUTOR = "events"


def make_executor():
    """The executor HEXAPOLE_EXECUTOR names: 'events' (default) or 'single'."""
    kind = os.environ.get(EXECUTOR_VARIABLE) or DEFAULT_EXECUTOR
    if kind not in EXECUTORS:
        raise ValueError(f"{EXECUTOR_VARIABLE}={kind!r}: use one of {', '.join(EXECUTORS)}")
    return EXECUTORS[kind]()


def run_node(node_class, args=None) -> None:
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stopping = threading.Event()
    reason = ["shutdown"]

    def on_signal(number, _frame) -> None:
        reason[0] = f"shutdown ({signal.Signals(number).name})"
        stopping.set()

    previous_handlers = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    node = executor = None
    try:
        try:
            node = node_class()
        except ValueError as error:  # a refused configuration at start-up: say why and exit non-zero
            print(f"{node_class.__name__}: {error}", file=sys.stderr)
            sys.exit(2)
        options = RealtimeOptions.from_env(os.environ.get(ENV_VARIABLE))
        if options.any:
            try:
                for line in apply(options):
                    node.get_logger().info(f"real time: {line}")
            except SchedulingRefused as error:
                print(f"{node_class.__name__}: {error}", file=sys.stderr, flush=True)
                sys.exit(3)
        executor = make_executor()
        executor.add_node(node)
        while not stopping.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)  # an error raised in a callback is a bug: it propagates
            collect_between_ticks(options)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            stop = getattr(node, "stop", None)
            if stop:
                stop(reason[0]) if inspect.signature(stop).parameters else stop()
            if executor is not None:
                executor.shutdown()  # the EventsExecutor lets go of the node's entities before they are destroyed
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous_handlers.items():
            signal.signal(sig, handler)
