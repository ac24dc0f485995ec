"""In-process stand-in for a publisher's publish(): keeps a copy of each message as published, as a real publisher
does (publish serialises the message at once), so a node that refills one message per topic is seen message by
message. Usage: `node.position_pub.publish = keep_published(published)`."""

from __future__ import annotations


def keep_published(store: list):
    from rclpy.serialization import deserialize_message, serialize_message  # optional: the callers skip without rclpy

    return lambda msg: store.append(deserialize_message(serialize_message(msg), type(msg)))
