"""Bags in rosbag2's own layouts (not ours), written by the tests: metadata.yaml versions 4-9, MCAP and sqlite3.

The layouts follow rosbag2's public sources and docs (rosbag2_storage's
metadata yaml per version, rosbag2_storage_mcap's channel metadata, the
sqlite3 plugin's tables per schema version), with the quirks older
releases wrote: QoS as a YAML string with integer enums, "infinite"
durations as 2147483647 s / 4294967295 ns, an empty QoS string in an MCAP
channel. Only public APIs: mcap's Writer, sqlite3, PyYAML.
"""

from __future__ import annotations

import sqlite3
from dataclasses import dataclass, field
from pathlib import Path

import yaml
import zstandard
from mcap.writer import CompressionType, Writer
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2.metadata import dump_qos_v8, dump_qos_v9

OLD_INFINITE = QosTime(2147483647, 4294967295)  # what Foxy-Humble wrote for an infinite duration
ZERO = QosTime(0, 0)


def qos(reliability=QosReliability.RELIABLE, durability=QosDurability.VOLATILE, infinite=OLD_INFINITE) -> Qos:
    return Qos(QosHistory.UNKNOWN, 0, reliability, durability, infinite, infinite, QosLiveliness.AUTOMATIC, infinite, False)


@dataclass
class Topic:
    name: str
    msgtype: str
    definition: str
    metadata_qos: list[Qos] = field(default_factory=list)  # what metadata.yaml says
    channel_qos: str | None = None  # the MCAP channel's offered_qos_profiles string (None: as metadata_qos, v8 format)
    type_hash: str = ""


def qos_string(profiles: list[Qos]) -> str:
    """offered_qos_profiles as rosbag2 before Jazzy serialized it: a YAML string, enums as integers."""
    return dump_qos_v8(profiles)


def write_mcap(path: Path, topics: list[Topic], messages: list[tuple[str, int, bytes]], compression: str = "",
               chunk_size: int = 4096, jazzy_metadata: bool = False) -> None:
    """One .mcap as rosbag2_storage_mcap writes it: profile ros2, ros2msg schemas, cdr channels with QoS metadata."""
    kind = {"": CompressionType.NONE, "zstd": CompressionType.ZSTD}[compression]
    with path.open("wb") as stream:
        writer = Writer(stream, chunk_size=chunk_size, compression=kind)
        writer.start(profile="ros2", library="rosbag2 (test layout)")
        ids = {}
        for t in topics:
            schema = writer.register_schema(t.msgtype, "ros2msg", t.definition.encode())
            metadata = {"offered_qos_profiles": t.channel_qos if t.channel_qos is not None else qos_string(t.metadata_qos)}
            if jazzy_metadata:
                metadata["topic_type_hash"] = t.type_hash
            ids[t.name] = writer.register_channel(t.name, "cdr", schema, metadata)
        for topic, timestamp, data in messages:
            writer.add_message(ids[topic], timestamp, data, timestamp)
        writer.finish()


def write_db3(path: Path, schema_version: int, topics: list[Topic], messages: list[tuple[str, int, bytes]]) -> None:
    """One .db3 as rosbag2_storage_default_plugins writes it, schema 2 (Foxy/Galactic), 3 (Humble) or 4 (Jazzy)."""
    db = sqlite3.connect(path)
    columns = "id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL, serialization_format TEXT NOT NULL"
    columns += ", offered_qos_profiles TEXT NOT NULL"
    if schema_version >= 4:
        columns += ", type_description_hash TEXT NOT NULL"
    db.execute(f"CREATE TABLE topics({columns})")
    db.execute("CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, timestamp INTEGER NOT NULL, data BLOB NOT NULL)")
    db.execute("CREATE INDEX timestamp_idx ON messages (timestamp ASC)")
    if schema_version >= 3:
        db.execute("CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL)")
        db.execute("INSERT INTO schema VALUES (?, ?)", (schema_version, "humble" if schema_version == 3 else "jazzy"))
        db.execute("CREATE TABLE metadata(id INTEGER PRIMARY KEY, metadata_version INTEGER NOT NULL, metadata TEXT NOT NULL)")
    if schema_version >= 4:
        db.execute("CREATE TABLE message_definitions(id INTEGER PRIMARY KEY, topic_type TEXT NOT NULL, encoding TEXT NOT NULL, "
                   "encoded_message_definition TEXT NOT NULL, type_description_hash TEXT NOT NULL)")
    ids = {}
    for i, t in enumerate(topics, 1):
        row = [i, t.name, t.msgtype, "cdr", t.channel_qos if t.channel_qos is not None else qos_string(t.metadata_qos)]
        if schema_version >= 4:
            row.append(t.type_hash)
            db.execute("INSERT INTO message_definitions VALUES (?, ?, ?, ?, ?)", (i, t.msgtype, "ros2msg", t.definition, t.type_hash))
        db.execute(f"INSERT INTO topics VALUES ({','.join('?' * len(row))})", row)
        ids[t.name] = i
    db.executemany("INSERT INTO messages(topic_id, timestamp, data) VALUES (?, ?, ?)",
                   [(ids[topic], timestamp, data) for topic, timestamp, data in messages])
    db.commit()
    db.close()


def metadata_yaml(version: int, storage: str, files: list[tuple[str, list[tuple[str, int, bytes]]]], topics: list[Topic],
                  compression_mode: str = "") -> str:
    """metadata.yaml of `version` (4-9) with the fields that version had, and no others."""
    everything = [m for _, messages in files for m in messages]
    times = [t for _, t, _ in everything] or [0]

    def span(messages):
        ts = [t for _, t, _ in messages] or [0]
        return {"starting_time": {"nanoseconds_since_epoch": min(ts)}, "duration": {"nanoseconds": max(ts) - min(ts)}}

    entries = []
    for t in topics:
        meta = {"name": t.name, "type": t.msgtype, "serialization_format": "cdr",
                "offered_qos_profiles": dump_qos_v9(t.metadata_qos) if version >= 9 else qos_string(t.metadata_qos)}
        if version >= 7:
            meta["type_description_hash"] = t.type_hash
        entries.append({"topic_metadata": meta, "message_count": sum(1 for m in everything if m[0] == t.name)})
    info = {"version": version, "storage_identifier": storage, "relative_file_paths": [name for name, _ in files],
            **span(everything), "message_count": len(everything), "topics_with_message_count": entries,
            "compression_format": "zstd" if compression_mode else "", "compression_mode": compression_mode.upper()}
    info["starting_time"]["nanoseconds_since_epoch"] = min(times)
    if version >= 5:
        info["files"] = [{"path": name, **span(messages), "message_count": len(messages)} for name, messages in files]
    if version >= 6:
        info["custom_data"] = {"written_by": "test"}
    if version >= 8:
        info["ros_distro"] = "humble" if version == 8 else "jazzy"
    return yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False)


def compress_file(path: Path) -> Path:
    """rosbag2's file compression: <file>.zstd replaces <file>."""
    target = path.with_name(path.name + ".zstd")
    target.write_bytes(zstandard.ZstdCompressor().compress(path.read_bytes()))
    path.unlink()
    return target
