"""QoS of recorded topics, as rosbag2 adapts it (no rclpy: rosbags' Qos records).

Recorder: subscribe reliable only if every publisher offers reliable, and
transient-local only if every publisher does (otherwise a subscription would
miss publishers it is incompatible with). Player (playback_policies): the
recorded offer when all recorded publishers agreed, reliable and volatile
otherwise (also when the bag has no QoS), as rosbag2's player; per-topic
overrides in rosbag2's --qos-profile-overrides-path format (parse_qos_overrides).
"""

from __future__ import annotations

from collections.abc import Sequence

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

INFINITE = QosTime(9223372036, 854775807)
"""RMW_DURATION_INFINITE (2^63 - 1 ns) as rosbag2 writes it."""


def adapted_policies(offers: Sequence[Qos]) -> tuple[QosReliability, QosDurability]:
    """(reliability, durability) that is compatible with every offer (rosbag2's adapt_request_to_offers)."""
    reliable = bool(offers) and all(q.reliability == QosReliability.RELIABLE for q in offers)
    transient = bool(offers) and all(q.durability == QosDurability.TRANSIENT_LOCAL for q in offers)
    return (QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
            QosDurability.TRANSIENT_LOCAL if transient else QosDurability.VOLATILE)


def incompatible(offer: Qos, reliability: QosReliability, durability: QosDurability) -> list[str]:
    """Why a publisher's offer does not match a subscription with these policies (empty: it matches)."""
    reasons = []
    if reliability == QosReliability.RELIABLE and offer.reliability != QosReliability.RELIABLE:
        reasons.append(f"offers {offer.reliability.name.lower()}, subscribed reliable")
    if durability == QosDurability.TRANSIENT_LOCAL and offer.durability != QosDurability.TRANSIENT_LOCAL:
        reasons.append(f"offers {offer.durability.name.lower()}, subscribed transient_local")
    return reasons


def make_qos(reliability: QosReliability = QosReliability.RELIABLE, durability: QosDurability = QosDurability.VOLATILE,
             history: QosHistory = QosHistory.KEEP_LAST, depth: int = 10) -> Qos:
    """A Qos record with infinite deadline, lifespan and lease, automatic liveliness (the ROS defaults)."""
    return Qos(history, depth, reliability, durability, INFINITE, INFINITE, QosLiveliness.AUTOMATIC, INFINITE, False)


def playback_policies(offers: Sequence[Qos]) -> tuple[QosReliability, QosDurability, str]:
    """(reliability, durability, warning) a player offers, as rosbag2's player chooses it.

    The recorded offer when every recorded publisher offered the same
    reliability and durability; otherwise (no QoS recorded, or mixed offers)
    rosbag2's default publisher offer: reliable, volatile. A best-effort
    subscriber matches a reliable publisher, so reliable is the safe default.
    """
    kinds = {(q.reliability, q.durability) for q in offers
             if q.reliability in (QosReliability.RELIABLE, QosReliability.BEST_EFFORT)
             and q.durability in (QosDurability.VOLATILE, QosDurability.TRANSIENT_LOCAL)}
    if len(kinds) == 1 and len(kinds) == len({(q.reliability, q.durability) for q in offers}):
        reliability, durability = kinds.pop()
        return reliability, durability, ""
    warning = "" if not offers else "the recorded publishers offered different QoS; playing reliable, volatile (rosbag2's default)"
    return QosReliability.RELIABLE, QosDurability.VOLATILE, warning


_OVERRIDE_KEYS = {"history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
                  "liveliness_lease_duration", "avoid_ros_namespace_conventions"}


def _enum(enum, value, key: str, topic: str):
    if isinstance(value, int) and not isinstance(value, bool):
        try:
            return enum(value)
        except ValueError:
            pass
    elif isinstance(value, str) and value.upper() in enum.__members__:
        return enum.__members__[value.upper()]
    names = ", ".join(m.lower() for m in enum.__members__)
    raise ValueError(f"{topic}: {key} {value!r} is not one of {names}")


def _duration(value, key: str, topic: str) -> QosTime:
    if not isinstance(value, dict) or set(value) - {"sec", "nsec"}:
        raise ValueError(f"{topic}: {key} must be a mapping with sec and nsec, got {value!r}")
    try:
        return QosTime(int(value.get("sec", 0)), int(value.get("nsec", 0)))
    except (TypeError, ValueError):
        raise ValueError(f"{topic}: {key} sec and nsec must be integers, got {value!r}") from None


def parse_qos_overrides(document) -> dict[str, Qos]:
    """rosbag2's --qos-profile-overrides-path YAML (already loaded): {topic: {policy: value}} -> {topic: Qos}.

    Policies not given take rclcpp's defaults (keep_last 10, reliable,
    volatile, durations 0 = unspecified, automatic liveliness), as rosbag2
    does when it reads the same file. ValueError names the topic and key.
    """
    if document is None:
        return {}
    if not isinstance(document, dict):
        raise ValueError("the overrides file must map topic names to QoS policies")
    overrides = {}
    for topic, policies in document.items():
        if not isinstance(policies, dict):
            raise ValueError(f"{topic}: expected a mapping of QoS policies, got {policies!r}")
        unknown = set(policies) - _OVERRIDE_KEYS
        if unknown:
            raise ValueError(f"{topic}: unknown QoS policies {', '.join(sorted(unknown))} (known: {', '.join(sorted(_OVERRIDE_KEYS))})")
        depth = policies.get("depth", 10)
        if not isinstance(depth, int) or depth < 0:
            raise ValueError(f"{topic}: depth must be a non-negative integer, got {depth!r}")
        overrides[str(topic)] = Qos(
            _enum(QosHistory, policies.get("history", "keep_last"), "history", topic), depth,
            _enum(QosReliability, policies.get("reliability", "reliable"), "reliability", topic),
            _enum(QosDurability, policies.get("durability", "volatile"), "durability", topic),
            _duration(policies.get("deadline", {}), "deadline", topic), _duration(policies.get("lifespan", {}), "lifespan", topic),
            _enum(QosLiveliness, policies.get("liveliness", "automatic"), "liveliness", topic),
            _duration(policies.get("liveliness_lease_duration", {}), "liveliness_lease_duration", topic),
            bool(policies.get("avoid_ros_namespace_conventions", False)))
    return overrides
