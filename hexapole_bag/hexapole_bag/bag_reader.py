"""Read rosbag2 MCAP bags, with clear errors for truncated or corrupt files, and recover killed recordings. No rclpy.

A complete bag is read with rosbags (`rosbags.rosbag2.Reader`, which uses
metadata.yaml and the MCAP summary). When that fails, or when there is no
metadata.yaml because the recording was killed, the .mcap is scanned from
the start with the mcap package's StreamReader: every complete chunk is
readable, the scan stops at the first incomplete or damaged record.
`recover` writes what the scan finds as a new, complete bag.

    python -m hexapole_bag.bag_reader info BAG
    python -m hexapole_bag.bag_reader recover BROKEN_BAG NEW_BAG
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from rosbags.interfaces import Qos
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.metadata import parse_qos
from ruamel.yaml import YAML

from .bag_writer import BagSummary, BagWriter, UnknownType
from .msg_types import MessageTypes

log = logging.getLogger("hexapole_bag")

RECOVER_HINT = "scripts/record --recover {path} NEW_BAG writes what is readable as a complete bag"


@dataclass
class TopicInfo:
    name: str
    msgtype: str
    count: int
    offered_qos: list[Qos]
    type_hash: str = ""
    definition: str = ""  # ros2msg schema text (empty when the bag has none)


@dataclass
class BagInfo:
    path: Path
    files: list[Path]
    topics: dict[str, TopicInfo]
    start_ns: int
    end_ns: int  # timestamp of the last message
    message_count: int
    ros_distro: str | None = None
    custom_data: dict[str, str] = field(default_factory=dict)


@dataclass
class ScanResult:
    """What a linear scan of one .mcap found; `error` is empty when the file ended properly."""
    path: Path
    size_bytes: int
    topics: dict[str, TopicInfo]
    messages: list[tuple[str, int, bytes]]  # (topic, log time ns, CDR bytes), file order
    stopped_at_byte: int
    error: str = ""
    complete_chunks: int = 0

    def describe(self) -> str:
        counts = ", ".join(f"{t} {i.count}" for t, i in sorted(self.topics.items()) if i.count) or "none"
        span = ""
        if self.messages:
            first, last = min(m[1] for m in self.messages), max(m[1] for m in self.messages)
            span = f" from t = {first * 1e-9:.9f} s to {last * 1e-9:.9f} s"
        return (f"{len(self.messages)} messages in {self.complete_chunks} complete chunks can be read{span} "
                f"(byte {self.stopped_at_byte} of {self.size_bytes}); per topic: {counts}")


class BagReadError(Exception):
    """A bag that cannot be read as it stands; names the file and says what a scan could read."""

    def __init__(self, path: Path, reason: str, scan: ScanResult | None = None) -> None:
        self.path, self.reason, self.scan = Path(path), reason, scan
        readable = f"; {scan.describe()}" if scan is not None else ""
        hint = f"; {RECOVER_HINT.format(path=path)}" if scan is not None and scan.messages else ""
        super().__init__(f"{path}: {reason}{readable}{hint}")


# --- complete bags (rosbags) ----------------------------------------------------

def mcap_files(path: Path) -> list[Path]:
    path = Path(path)
    return [path] if path.is_file() else sorted(path.glob("*.mcap"))


def open_info(path: str | Path) -> BagInfo:
    """Topics, types, counts, QoS and time span of a bag (directory with metadata.yaml, or a .mcap); BagReadError."""
    path = Path(path)
    with _reader(path) as reader:
        metadata = _metadata(path)
        topics = {}
        for c in reader.connections:
            info = topics.get(c.topic)
            if info is None:
                topics[c.topic] = TopicInfo(c.topic, c.msgtype, c.msgcount, list(c.ext.offered_qos_profiles), c.digest, c.msgdef.data)
            else:
                info.count += c.msgcount
        count = reader.message_count
        return BagInfo(path, mcap_files(path), topics, reader.start_time if count else 0, reader.end_time - 1 if count else 0,
                       count, reader.ros_distro, dict(metadata.get("custom_data") or {}))


def read_messages(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[tuple[str, str, int, bytes]]:
    """(topic, msgtype, timestamp ns, CDR bytes) in time order; BagReadError names the file and what could be read."""
    path = Path(path)
    wanted = None if topics is None else set(topics)
    with _reader(path) as reader:
        connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
        if not connections:
            return
        yielded = 0
        try:
            for connection, timestamp, data in reader.messages(connections):
                yield connection.topic, connection.msgtype, timestamp, data
                yielded += 1
        except Exception as error:  # noqa: BLE001 - damaged bytes raise anything (OverflowError, struct.error, ...)
            raise BagReadError(path, f"read failed after {yielded} messages ({type(error).__name__}: {error})",
                               _scan_any(path)) from error


def decode_messages(path: str | Path, topics: Iterable[str] | None = None, types: MessageTypes | None = None
                    ) -> tuple[Iterator[tuple[str, str, int, object]], dict[str, str]]:
    """Decoded messages (rosbags dataclasses) and {topic: type} skipped because no definition is known.

    Definitions come from the bag's own schemas first, then the Jazzy store and
    .msg files; unknown types are skipped with one warning that lists them.
    """
    info = open_info(path)
    types = types or MessageTypes()
    skipped = {}
    for topic, t in info.topics.items():
        if topics is not None and topic not in topics:
            continue
        known = t.msgtype in types.store.fielddefs or types.register_definition(t.msgtype, t.definition) or types.ensure(t.msgtype)
        if not known:
            skipped[topic] = t.msgtype
    if skipped:
        log.warning("%s: skipping topics of unknown message types (no definition in the bag or on AMENT_PREFIX_PATH): %s",
                    path, ", ".join(f"{topic} ({msgtype})" for topic, msgtype in sorted(skipped.items())))
    chosen = [t for t in info.topics if (topics is None or t in topics) and t not in skipped]

    def generate():
        for topic, msgtype, timestamp, data in read_messages(path, chosen):
            yield topic, msgtype, timestamp, types.deserialize(data, msgtype)

    return generate(), skipped


class _reader:
    """rosbags Reader as a context manager whose failures become BagReadError (with a scan of the file)."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __enter__(self) -> Reader:
        path = self.path
        if not path.exists():
            raise BagReadError(path, "no such file or directory")
        if path.is_dir() and not (path / "metadata.yaml").exists():
            files = mcap_files(path)
            if not files:
                raise BagReadError(path, "neither metadata.yaml nor a .mcap file: not a bag")
            raise BagReadError(path, "no metadata.yaml: the recording was not closed (killed, or the disk was full)", _scan_any(path))
        try:
            self.reader = Reader(path)
            self.reader.open()
        except Exception as error:  # noqa: BLE001 - as above
            raise BagReadError(path, f"not a readable bag ({error})", _scan_any(path)) from error
        return self.reader

    def __exit__(self, *exc) -> None:
        self.reader.close()


def _metadata(path: Path) -> dict:
    file = path / "metadata.yaml"
    if not file.exists():
        return {}
    return (YAML(typ="safe").load(file.read_text()) or {}).get("rosbag2_bagfile_information", {})


# --- damaged bags (linear scan) ---------------------------------------------------

def _scan_any(path: Path) -> ScanResult | None:
    files = mcap_files(path)
    return scan(files[0]) if files else None


def scan(mcap_path: str | Path) -> ScanResult:
    """Read an .mcap from the start, chunk by chunk, until its end or the first incomplete or damaged record."""
    mcap_path = Path(mcap_path)
    size = mcap_path.stat().st_size
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    topics: dict[str, TopicInfo] = {}
    messages: list[tuple[str, int, bytes]] = []
    complete_chunks, error, position = 0, "", 0

    def take(records) -> None:
        for record in records:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
                schema = schemas.get(record.schema_id)
                if record.topic not in topics:
                    qos = _channel_qos(record)
                    topics[record.topic] = TopicInfo(record.topic, schema.name if schema else "", 0, qos, "",
                                                     schema.data.decode() if schema else "")
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    raise McapError(f"message on unknown channel {record.channel_id}")
                topics[channel.topic].count += 1
                messages.append((channel.topic, record.log_time, bytes(record.data)))

    with mcap_path.open("rb") as f:
        try:
            for record in StreamReader(f, emit_chunks=True, record_size_limit=size).records:
                if isinstance(record, Chunk):
                    if record.compression == "" and len(record.data) != record.uncompressed_size:
                        raise McapError(f"incomplete chunk ({len(record.data)} of {record.uncompressed_size} bytes)")
                    take(breakup_chunk(record))
                    complete_chunks += 1
                else:
                    take([record])
                position = f.tell()
            position = f.tell()  # after the closing magic
        except EndOfFile:
            error = "the file ends early, without its footer (not closed, or truncated)"
        except Exception as caught:  # noqa: BLE001 - the scan stops at whatever a damaged record raises
            error = f"{type(caught).__name__}: {caught}" if str(caught) else type(caught).__name__
    if not error and position < size:
        error = f"data after the footer ({size - position} bytes)"
    return ScanResult(mcap_path, size, topics, messages, position, error, complete_chunks)


def _channel_qos(channel: Channel) -> list[Qos]:
    text = channel.metadata.get("offered_qos_profiles", "")
    try:
        return parse_qos(text)
    except Exception:  # noqa: BLE001 - a damaged QoS string only loses the QoS
        return []


def recover(source: str | Path, destination: str | Path, types: MessageTypes | None = None) -> tuple[ScanResult, BagSummary]:
    """Rewrite every message a scan of `source` can read as a complete bag at `destination`."""
    files = mcap_files(Path(source))
    if not files:
        raise BagReadError(Path(source), "no .mcap file to recover")
    result = scan(files[0])
    types = types or MessageTypes()
    with BagWriter(destination, types) as writer:
        writer.set_custom_data("hexapole.recovered_from", str(files[0]))
        writer.set_custom_data("hexapole.recovery_scan", result.error or "the file ended properly")
        connections, skipped = {}, {}
        for topic, info in result.topics.items():
            if info.msgtype not in types.store.fielddefs:
                types.register_definition(info.msgtype, info.definition)
            try:
                connections[topic] = writer.add_topic(topic, info.msgtype, info.offered_qos)
            except UnknownType:
                skipped[topic] = info.msgtype
        if skipped:
            log.warning("%s: not recovered, unknown message types: %s", source,
                        ", ".join(f"{t} ({m})" for t, m in sorted(skipped.items())))
        for topic, timestamp, data in result.messages:
            if topic in connections:
                writer.write(connections[topic], timestamp, data)
        summary = writer.close()
    return result, summary


# --- command line -------------------------------------------------------------------

def format_info(info: BagInfo) -> str:
    lines = [f"bag: {info.path}", f"files: {', '.join(str(f) for f in info.files)}",
             f"messages: {info.message_count}, from {info.start_ns * 1e-9:.9f} s to {info.end_ns * 1e-9:.9f} s "
             f"({(info.end_ns - info.start_ns) * 1e-9:.3f} s)", f"ros_distro: {info.ros_distro}"]
    if info.custom_data:
        lines.append("custom_data: " + ", ".join(f"{k}={v}" for k, v in info.custom_data.items()))
    for topic in sorted(info.topics.values(), key=lambda t: t.name):
        qos = ", ".join(f"{q.reliability.name.lower()}/{q.durability.name.lower()}" for q in topic.offered_qos) or "-"
        lines.append(f"  {topic.name}  {topic.msgtype}  {topic.count} messages  (offered: {qos})")
    return "\n".join(lines)


def main(argv=None) -> int:
    import argparse
    import sys

    parser = argparse.ArgumentParser(description="Inspect a rosbag2 MCAP bag, or recover a killed recording.")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("info", help="topics, types, counts, QoS, time span").add_argument("bag")
    rec = sub.add_parser("recover", help="rewrite the readable part of a damaged or unclosed bag as a new bag")
    rec.add_argument("bag")
    rec.add_argument("output")
    args = parser.parse_args(argv)
    try:
        if args.command == "info":
            print(format_info(open_info(args.bag)))
        else:
            result, summary = recover(args.bag, args.output)
            print(f"scanned {result.path}: {result.describe()}" + (f"; stopped: {result.error}" if result.error else ""))
            print(f"wrote {summary.path}: {sum(summary.counts.values())} messages")
    except BagReadError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
