"""reader_links: a lock-step node takes its input only once its answers reach the named readers (real DDS)."""

from __future__ import annotations

import time

import rclpy
from hexapole_msgs.msg import CoilCurrents
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from hexapole_common.reader_links import SubscribeWhenReached, reaches_readers
from hexapole_common.ros_conventions import CONTROL_QOS

TOPIC = "/hexapole_test/reader_links"


def _spin(executor: SingleThreadedExecutor, seconds: float, until=lambda: False) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and not until():
        executor.spin_once(timeout_sec=0.02)


def test_the_input_waits_for_the_named_reader_then_comes_at_once():
    rclpy.init()
    nodes = []
    try:
        writer = Node("link_writer")
        nodes.append(writer)
        publisher = writer.create_publisher(CoilCurrents, TOPIC, CONTROL_QOS)
        subscribed = []
        SubscribeWhenReached(writer, publisher, TOPIC, ("link_reader",), lambda: subscribed.append(time.monotonic()), wait_s=60.0)
        executor = SingleThreadedExecutor()
        executor.add_node(writer)
        _spin(executor, 1.0)
        assert not subscribed  # no reader at all
        other = Node("other_reader")
        nodes.append(other)
        other.create_subscription(CoilCurrents, TOPIC, lambda msg: None, CONTROL_QOS)
        executor.add_node(other)
        _spin(executor, 1.5)
        assert not subscribed and not reaches_readers(writer, publisher, TOPIC, ("link_reader",))  # a reader, not the named one
        reader = Node("link_reader")
        nodes.append(reader)
        reader.create_subscription(CoilCurrents, TOPIC, lambda msg: None, CONTROL_QOS)
        executor.add_node(reader)
        _spin(executor, 20.0, until=lambda: bool(subscribed))
        assert len(subscribed) == 1
        assert publisher.get_subscription_count() >= 2  # matched with both readers when it subscribed
        _spin(executor, 0.3)
        assert len(subscribed) == 1  # once
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()


def test_a_reader_that_never_comes_does_not_keep_the_node_deaf():
    rclpy.init()
    try:
        writer = Node("link_writer_alone")
        publisher = writer.create_publisher(CoilCurrents, TOPIC + "_alone", CONTROL_QOS)
        subscribed = []
        started = time.monotonic()
        link = SubscribeWhenReached(writer, publisher, TOPIC + "_alone", ("nobody",), lambda: subscribed.append(time.monotonic()),
                                    wait_s=0.5)
        executor = SingleThreadedExecutor()
        executor.add_node(writer)
        _spin(executor, 10.0, until=lambda: bool(subscribed))
        assert subscribed and subscribed[0] - started >= 0.5 and link.done
        writer.destroy_node()
    finally:
        rclpy.try_shutdown()
