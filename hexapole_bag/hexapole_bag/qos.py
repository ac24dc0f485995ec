"""QoS of recorded topics, as rosbag2 adapts it (no rclpy: rosbags' Qos records).

Recorder: subscribe reliable only if every publisher offers reliable, and
transient-local only if every publisher does (otherwise a subscription would
miss publishers it is incompatible with). Player: offer what all the
recorded publishers offered, by the same rule.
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
