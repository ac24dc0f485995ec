"""Start a node, spin it, and shut down quietly on Ctrl-C or SIGTERM (used by every node's main)."""

from __future__ import annotations

import signal
import sys

import rclpy
from rclpy.executors import ExternalShutdownException


def run_node(node_class, args=None) -> None:
    rclpy.init(args=args)
    signal.signal(signal.SIGTERM, lambda *_: rclpy.try_shutdown())
    node = None
    try:
        node = node_class()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as error:  # a refused configuration: say why and exit non-zero
        print(f"{node_class.__name__}: {error}", file=sys.stderr)
        sys.exit(2)
    finally:
        if node is not None:
            stop = getattr(node, "stop", None)
            if stop:
                stop()
            node.destroy_node()
        rclpy.try_shutdown()
