"""Message definitions for bags: rosbags' Jazzy type store, extended from .msg files on disk.

A type missing from the store (hexapole_msgs, or any package of the
workspace) is looked up as `<prefix>/share/<pkg>/msg/<Name>.msg` in the
AMENT_PREFIX_PATH prefixes, parsed with rosbags' `get_types_from_msg` and
registered together with whatever it references. No rclpy here.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype
from rosbags.typesys.store import Typestore


def ament_prefixes() -> list[Path]:
    """The prefixes of AMENT_PREFIX_PATH (set by scripts/env.sh: the venv and the workspace packages)."""
    return [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]


def find_msg_file(msgtype: str, prefixes: Iterable[Path]) -> Path | None:
    """`pkg/msg/Name` -> the first `<prefix>/share/pkg/msg/Name.msg` that exists, else None."""
    parts = msgtype.split("/")
    if len(parts) != 3 or parts[1] != "msg":
        return None
    for prefix in prefixes:
        path = Path(prefix) / "share" / parts[0] / "msg" / f"{parts[2]}.msg"
        if path.is_file():
            return path
    return None


def _referenced(desc) -> Iterable[str]:
    """Message type names a rosbags field description refers to (nested arrays and sequences included)."""
    kind, value = desc
    if kind == Nodetype.NAME:
        yield value
    elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        yield from _referenced(value[0])


class MessageTypes:
    """A rosbags Typestore that learns missing types from .msg files (see module docstring)."""

    def __init__(self, prefixes: Iterable[Path] | None = None, base: Stores = Stores.ROS2_JAZZY) -> None:
        self.store: Typestore = get_typestore(base)
        self.prefixes = list(ament_prefixes() if prefixes is None else prefixes)

    def ensure(self, msgtype: str) -> bool:
        """Make `msgtype` and everything it references known; False when some .msg cannot be found or parsed."""
        pending, seen = [msgtype], set()
        while pending:
            name = pending.pop()
            if name in seen:
                continue
            seen.add(name)
            if name not in self.store.fielddefs:
                path = find_msg_file(name, self.prefixes)
                if path is None:
                    return False
                try:
                    self.store.register(get_types_from_msg(path.read_text(), name))
                except (TypesysError, OSError):
                    return False
            for _, desc in self.store.fielddefs[name][1]:
                pending.extend(_referenced(desc))
        return True

    def register_definition(self, msgtype: str, definition: str) -> bool:
        """Register a type from a ros2msg definition text (an MCAP schema: the type, then its dependencies).

        An empty text is a valid definition: a message without fields (std_msgs/Empty-like).
        """
        try:
            self.store.register(get_types_from_msg(definition, msgtype))
        except TypesysError:
            return False
        return self.ensure(msgtype)

    def definition(self, msgtype: str) -> tuple[str, str]:
        """(ros2msg definition text with dependencies, RIHS01 type hash) of a known type."""
        text, _ = self.store.generate_msgdef(msgtype, ros_version=2)
        return text, self.store.hash_rihs01(msgtype)

    def deserialize(self, data: bytes | memoryview, msgtype: str):
        """CDR bytes -> a rosbags message object (the type learnt from .msg files if need be)."""
        self._known(msgtype)
        return self.store.deserialize_cdr(data, msgtype)

    def serialize(self, message, msgtype: str) -> bytes:
        self._known(msgtype)
        return bytes(self.store.serialize_cdr(message, msgtype))

    def _known(self, msgtype: str) -> None:
        if msgtype not in self.store.fielddefs and not self.ensure(msgtype):
            raise KeyError(f"no definition of {msgtype} (not in the Jazzy store, no .msg on AMENT_PREFIX_PATH)")

