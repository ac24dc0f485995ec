"""The rclpy side shared by the recorder and the player: QoS conversion, message classes, signals."""

from __future__ import annotations

import importlib
import signal
import threading
from collections.abc import Iterable

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

from .qos import adapted_policies, playback_policies


def _bag_time(duration: Duration) -> QosTime:
    ns = duration.nanoseconds
    return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)


def qos_to_bag(profile: QoSProfile) -> Qos:
    """An rclpy QoS (as get_publishers_info_by_topic reports it) as a rosbags Qos record (same enum values)."""
    return Qos(QosHistory(int(profile.history)), profile.depth, QosReliability(int(profile.reliability)),
               QosDurability(int(profile.durability)), _bag_time(profile.deadline), _bag_time(profile.lifespan),
               QosLiveliness(int(profile.liveliness)), _bag_time(profile.liveliness_lease_duration),
               profile.avoid_ros_namespace_conventions)


def adapted_profile(offers: Iterable[Qos], depth: int) -> QoSProfile:
    """Keep-last `depth` with the reliability and durability that every offer is compatible with."""
    reliability, durability = adapted_policies(list(offers))
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy(reliability.value),
                      durability=DurabilityPolicy(durability.value), liveliness=LivelinessPolicy.AUTOMATIC)


def playback_profile(offers: Iterable[Qos], depth: int) -> tuple[QoSProfile, str]:
    """Keep-last `depth` with the recorded offer, or reliable / volatile (rosbag2's player); and a warning or ''."""
    reliability, durability, warning = playback_policies(list(offers))
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy(reliability.value),
                      durability=DurabilityPolicy(durability.value), liveliness=LivelinessPolicy.AUTOMATIC), warning


def _duration(time: QosTime) -> Duration:
    return Duration(seconds=time.sec, nanoseconds=time.nsec)


def profile_from_bag(qos: Qos) -> QoSProfile:
    """A rosbags Qos record (e.g. from a --qos-profile-overrides-path file) as an rclpy QoSProfile; zero durations stay unset."""
    profile = QoSProfile(history=HistoryPolicy(qos.history.value), depth=qos.depth,
                         reliability=ReliabilityPolicy(qos.reliability.value), durability=DurabilityPolicy(qos.durability.value),
                         liveliness=LivelinessPolicy(qos.liveliness.value),
                         avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions)
    for name in ("deadline", "lifespan", "liveliness_lease_duration"):
        value = getattr(qos, name)
        if value.sec or value.nsec:
            setattr(profile, name, _duration(value))
    return profile


def message_class(msgtype: str):
    """`pkg/msg/Name` -> the generated Python class, or None when the package is not installed here."""
    package, _, name = msgtype.partition("/msg/")
    if not package or not name or "/" in name:
        return None
    try:
        return getattr(importlib.import_module(f"{package}.msg"), name)
    except (ImportError, AttributeError):
        return None


def stop_on_signals(stop: threading.Event) -> None:
    """SIGINT and SIGTERM set `stop` (rclpy's own handler is off, so the node can still drain and close)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())


def split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """(our arguments, the `--ros-args ... [--]` blocks for rclpy.init), so that OLD:=NEW of ours never reaches rcl."""
    ours, ros, inside = [], [], False
    for arg in argv:
        if arg == "--ros-args":
            inside = True
            ros.append(arg)
        elif inside and arg == "--":
            inside = False
        else:
            (ros if inside else ours).append(arg)
    return ours, ros
