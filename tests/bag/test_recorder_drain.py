"""The recorder's final drain (hexapole_bag.recorder_node.Recorder.finish): after the stop it takes every message sent
before the stop, also when other callbacks (the lock-step /clock, the time source, timers) come between them, and it
ends soon when what still comes was sent after the stop (a live graph). The node is built in process and its executor
replaced by scripted ones (no DDS traffic)."""

from __future__ import annotations

import itertools
import threading
import time

import pytest


class ScriptedExecutor:
    """spin_once runs the next scripted callback: a message sent before the stop ('message') or another callback ('other')."""

    def __init__(self, recorder, script) -> None:
        self.recorder, self.script = recorder, iter(script)

    def spin_once(self, timeout_sec: float) -> None:
        if next(self.script, "other") == "message":
            self.recorder._count(sent_ns=1)  # as _on_message counts a message with this source timestamp


class LiveExecutor:
    """Every spin takes a message sent now (after the stop): a graph that goes on publishing."""

    def __init__(self, recorder) -> None:
        self.recorder = recorder

    def spin_once(self, timeout_sec: float) -> None:
        self.recorder._count(sent_ns=time.time_ns())


@pytest.fixture
def recorder(tmp_path):
    rclpy = pytest.importorskip("rclpy")
    from hexapole_bag.bag_writer import BagWriter
    from hexapole_bag.recorder_node import Recorder, RecorderOptions

    rclpy.init()
    writer = BagWriter(tmp_path / "bag")
    writer.open()
    node = Recorder(RecorderOptions(tmp_path / "bag", topics=("/t",), drain_quiet_s=0.0, drain_s=1000.0), writer, threading.Event())
    yield node
    writer.close()
    node.destroy_node()
    rclpy.try_shutdown()


def test_the_drain_takes_a_backlog_behind_other_callbacks(recorder):
    script = ["message", "other", "message", "other", "other", "message"] * 20  # a backlog with /clock and timers between
    recorder.finish(ScriptedExecutor(recorder, script))
    assert recorder.received == recorder.backlog_taken == 60


def test_messages_sent_after_the_stop_do_not_prolong_the_drain(recorder):
    recorder.finish(LiveExecutor(recorder))  # drain_s 1000 s: it ends by the quiet rule, 10 spins without a backlog message
    assert recorder.received == 10 and recorder.backlog_taken == 0


def test_a_backlog_that_never_ends_is_bounded_by_drain_s(recorder):
    recorder.options.drain_s = 0.2
    recorder.finish(ScriptedExecutor(recorder, itertools.repeat("message")))
    assert recorder.backlog_taken > 0
