"""Compare two recorded runs message for message (the determinism check of lock-step runs).

Two seeded lock-step runs of the same plan must record the same messages on
every loop topic, in the same order, field for field, stamps included. Two
things may differ and are not compared: the bags' log times (when the
recorder received each message) and ControllerStatus.compute_time_s, which
measures the controller's wall-clock time per tick. Only the loop's span is
compared: messages stamped zero were published before its first tick (the coil
output's start-up safe state) and messages stamped after the last tick's true
position after its end, and the coil output's final zero-current message on
shutdown (stamped with the last tick or the end, as its clock happens to be); whether a recorder still or already heard those is a matter of
discovery and of the order in which processes stop, not of the run.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from hexapole_bag.bag_reader import decode_messages
from hexapole_common.ros_conventions import TOPIC_TRUE_POSITION

WALL_CLOCK_FIELDS = {"hexapole_msgs/msg/ControllerStatus": ("compute_time_s",)}
"""Fields that measure wall time, so differ between any two runs."""


def _equal(a, b) -> bool:
    if dataclasses.is_dataclass(a):
        return getattr(a, "__msgtype__", None) == getattr(b, "__msgtype__", None) and all(_equal(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    return a == b


def _stamp_ns(msg) -> int | None:
    header = getattr(msg, "header", None)
    return None if header is None else header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def _is_shutdown(msg) -> bool:
    """The coil output's final zero-current message (CoilCurrents answering no frame, reason 'shutdown ...')."""
    return getattr(msg, "reason", "").startswith("shutdown") and getattr(msg, "safe_state", False)


def _by_topic(bag: Path, topics: tuple[str, ...]) -> dict[str, list]:
    messages: dict[str, list] = {topic: [] for topic in topics}
    generated, _skipped = decode_messages(bag, (*topics, TOPIC_TRUE_POSITION))
    decoded = [(topic, msgtype, msg) for topic, msgtype, _log_time_ns, msg in generated]
    ticks = [_stamp_ns(msg) for topic, _, msg in decoded if topic == TOPIC_TRUE_POSITION]  # one per tick
    last_tick_ns = max(ticks) if ticks else None
    for topic, msgtype, msg in decoded:
        if topic not in messages:
            continue
        stamp = _stamp_ns(msg)
        if stamp == 0 or (stamp is not None and last_tick_ns is not None and stamp > last_tick_ns) or _is_shutdown(msg):
            continue  # before the first tick, after the last, or the coil output's goodbye
        wall = WALL_CLOCK_FIELDS.get(msgtype)
        messages[topic].append(dataclasses.replace(msg, **{name: 0.0 for name in wall}) if wall else msg)
    return messages


def differences(bag_a: str | Path, bag_b: str | Path, topics: Iterable[str]) -> list[str]:
    """What differs between the two bags on `topics` (empty: identical message for message; a topic empty in both is equal)."""
    topics = tuple(topics)
    a, b = _by_topic(Path(bag_a), topics), _by_topic(Path(bag_b), topics)
    found = []
    for topic in topics:
        if len(a[topic]) != len(b[topic]):
            found.append(f"{topic}: {len(a[topic])} messages against {len(b[topic])}")
        unequal = [i for i, (x, y) in enumerate(zip(a[topic], b[topic])) if not _equal(x, y)]
        if unequal:
            found.append(f"{topic}: {len(unequal)} messages differ, the first at index {unequal[0]}")
    return found
