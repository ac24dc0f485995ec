"""Sample messages for the bag tests, built with rosbags' type store (no rclpy, no DDS)."""

from __future__ import annotations

from hexapole_bag.msg_types import MessageTypes

BEAD = "hexapole_msgs/msg/BeadPosition"
CURRENTS = "hexapole_msgs/msg/CoilCurrents"
CLOCK = "rosgraph_msgs/msg/Clock"
IMAGE = "sensor_msgs/msg/Image"


def make_types() -> MessageTypes:
    store = MessageTypes()
    for msgtype in (BEAD, CURRENTS, CLOCK, IMAGE):
        assert store.ensure(msgtype), msgtype
    return store


class Messages:
    """Builders of rosbags message objects and their CDR bytes."""

    def __init__(self, types: MessageTypes) -> None:
        self.types = types
        t = types.store.types
        self.Time, self.Header = t["builtin_interfaces/msg/Time"], t["std_msgs/msg/Header"]
        self.Point, self.Vector3 = t["geometry_msgs/msg/Point"], t["geometry_msgs/msg/Vector3"]
        self.Bead, self.Currents, self.Clock, self.Image = t[BEAD], t[CURRENTS], t[CLOCK], t[IMAGE]

    def time(self, ns: int):
        return self.Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def bead(self, i: int):
        import numpy as np
        header = self.Header(stamp=self.time(i * 5_000_000), frame_id="hexapole_measurement")
        return self.Bead(header=header, position=self.Point(x=i * 1e-9, y=-i * 2e-9, z=0.5e-6),
                         position_std_m=self.Vector3(x=3e-9, y=3e-9, z=8e-9), status=0, fit_residual=0.25,
                         frame_index=np.uint64(i))

    def currents(self, i: int):
        import numpy as np
        header = self.Header(stamp=self.time(i * 5_000_000 + 1000), frame_id="")
        return self.Currents(header=header, measurement_stamp=self.time(i * 5_000_000),
                             currents_a=np.arange(6, dtype=np.float64) * 0.01 * i, clamped=i % 7 == 0,
                             safe_state=False, reason="clamped" if i % 7 == 0 else "")

    def image(self, i: int, width: int = 32, height: int = 24):
        import numpy as np
        header = self.Header(stamp=self.time(i * 5_000_000), frame_id="camera")
        data = (np.arange(width * height, dtype=np.uint32) + i).astype(np.uint8)
        return self.Image(header=header, height=height, width=width, encoding="mono8", is_bigendian=0, step=width, data=data)

    def cdr(self, message, msgtype: str) -> bytes:
        return self.types.serialize(message, msgtype)


def write_bead_bag(path, messages: Messages, n: int, chunk_bytes: int, t0_ns: int = 0, period_ns: int = 5_000_000):
    """A closed bag of n bead positions (frame_index i at t0 + i period) in chunks of about chunk_bytes."""
    from hexapole_bag.bag_writer import BagWriter
    from hexapole_bag.qos import make_qos
    with BagWriter(path, messages.types, chunk_bytes=chunk_bytes) as writer:
        connection = writer.add_topic("/bead", BEAD, [make_qos()])
        for i in range(n):
            writer.write(connection, t0_ns + i * period_ns, messages.cdr(messages.bead(i), BEAD))
    return path
