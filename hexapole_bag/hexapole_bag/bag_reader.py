"""Read rosbag2 bags, ours or rosbag2's own, with clear errors. No rclpy.

What opens:
- a bag directory with metadata.yaml of version 1 to 9 (bag_metadata), MCAP
  or sqlite3 storage, one or several files (`<name>_0.mcap`, `_1`, ...),
  whole files compressed with zstd (`compression_mode: file`, `.mcap.zstd`)
  or single messages (`compression_mode: message`); MCAP chunks compressed
  with zstd or lz4 are decompressed by the mcap package;
- a directory without metadata.yaml (its `.mcap` / `.db3` files, in the
  order of their `_N` index), or one `.mcap` / `.db3` file.

Topics are taken from the storage (MCAP channels and schemas, sqlite3's
topics table) and matched to metadata.yaml's by name and type; the QoS in
metadata.yaml wins where both have it (rosbag2 replays from metadata), and a
QoS that differs between the two, or cannot be parsed, is a note on the
topic, never a reason to read nothing. Message counts of metadata.yaml that
the files do not hold are warnings.

MCAP files are read with the mcap package's SeekingReader, chunk CRCs
validated. Anything that cannot be read raises BagReadError naming the file
and saying what a linear scan can still read (bag_recovery.scan).

    python -m hexapole_bag.bag_reader info BAG
    python -m hexapole_bag.bag_reader recover BROKEN_BAG NEW_BAG
"""

from __future__ import annotations

import heapq
import logging
import re
import sqlite3
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import zstandard
from mcap.reader import make_reader
from rosbags.interfaces import Qos

from .bag_metadata import METADATA_FILE, BagMetadata, MetadataError, TopicInfo, format_time, load_metadata, parse_offered_qos
from .mcap_scan import scan
from .msg_types import MessageTypes

log = logging.getLogger("hexapole_bag")

RECOVER_HINT = "scripts/record --recover {path} NEW_BAG writes what is readable as a complete bag"
STORAGE_SUFFIXES = {".mcap": "mcap", ".db3": "sqlite3"}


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
    storage_id: str = "mcap"
    metadata_version: int | None = None  # None: no metadata.yaml
    compression: str = ""  # e.g. "zstd file", "zstd message", chunk compression is per chunk
    warnings: list[str] = field(default_factory=list)


class BagReadError(Exception):
    """A bag that cannot be read as it stands; names the file and says what a scan could read."""

    def __init__(self, path: Path, reason: str, scan=None) -> None:
        self.path, self.reason, self.scan = Path(path), reason, scan
        readable = f"; {scan.describe()}" if scan is not None else ""
        hint = f"; {RECOVER_HINT.format(path=path)}" if scan is not None and scan.messages else ""
        super().__init__(f"{path}: {reason}{readable}{hint}")


def _scan_or_none(path: Path):
    try:
        return scan(path) if path.suffix == ".mcap" and path.is_file() and path.stat().st_size else None
    except OSError:
        return None


# --- storage files ------------------------------------------------------------------

@dataclass
class _FileTopic:
    name: str
    msgtype: str
    count: int
    offered_qos: list[Qos]
    type_hash: str
    definition: str | None
    qos_problem: str = ""


class _McapFile:
    """One closed .mcap file (or .mcap.zstd, decompressed to a temporary file)."""

    def __init__(self, path: Path, whole_file_zstd: bool = False) -> None:
        self.path = path
        _check_nonempty(path)
        try:
            if whole_file_zstd:
                self.stream = tempfile.TemporaryFile()
                with path.open("rb") as source:
                    zstandard.ZstdDecompressor().copy_stream(source, self.stream)
                self.stream.seek(0)
            else:
                self.stream = path.open("rb")
        except (OSError, zstandard.ZstdError) as error:
            raise BagReadError(path, f"cannot be read ({type(error).__name__}: {error})") from None
        try:
            self.reader = make_reader(self.stream, validate_crcs=True)
            summary = self.reader.get_summary()
        except Exception as error:  # noqa: BLE001 - a damaged file raises anything (McapError, struct.error, ...)
            self.stream.close()
            raise BagReadError(path, f"not a readable MCAP file ({type(error).__name__}: {error})",
                               None if whole_file_zstd else _scan_or_none(path)) from None
        if summary is None:
            self.stream.close()
            raise BagReadError(path, "the MCAP file has no summary: the recording was not closed (killed, or the disk was full)",
                               None if whole_file_zstd else _scan_or_none(path))
        self.summary = summary
        counts = dict(summary.statistics.channel_message_counts) if summary.statistics else None
        if counts is None:  # no statistics record: count through the message indexes' chunks
            counts = {}
            for _, channel, _ in self.reader.iter_messages(log_time_order=False):
                counts[channel.id] = counts.get(channel.id, 0) + 1
        self.topics: list[_FileTopic] = []
        for channel in summary.channels.values():
            schema = summary.schemas.get(channel.schema_id)
            qos, problem = parse_offered_qos(channel.metadata.get("offered_qos_profiles", ""))
            # rosbag2 writes encoding "ros2msg" (or "ros2idl"); "" or "unknown" with no data means it had no definition
            definition = schema.data.decode(errors="replace") if schema is not None and schema.encoding == "ros2msg" else None
            self.topics.append(_FileTopic(channel.topic, schema.name if schema else "", counts.get(channel.id, 0), qos,
                                          channel.metadata.get("topic_type_hash", ""), definition, problem))
        stats = summary.statistics
        self.count = sum(counts.values())
        self.start_ns = stats.message_start_time if stats and self.count else 0
        self.end_ns = stats.message_end_time if stats and self.count else 0

    def messages(self, names: set[str] | None) -> Iterator[tuple[str, str, int, bytes]]:
        for schema, channel, message in self.reader.iter_messages(topics=None if names is None else sorted(names),
                                                                  log_time_order=True):
            yield channel.topic, schema.name if schema else "", message.log_time, message.data

    def close(self) -> None:
        self.stream.close()


class _Sqlite3File:
    """One .db3 file of rosbag2's sqlite3 storage (schema versions 1-4: topics, messages, message_definitions)."""

    def __init__(self, path: Path, whole_file_zstd: bool = False) -> None:
        self.path = path
        _check_nonempty(path)
        self._tmp = None
        source = path
        try:
            if whole_file_zstd:
                self._tmp = tempfile.NamedTemporaryFile(suffix=".db3")
                with path.open("rb") as compressed:
                    zstandard.ZstdDecompressor().copy_stream(compressed, self._tmp)
                self._tmp.flush()
                source = Path(self._tmp.name)
            self.db = sqlite3.connect(f"file:{source}?mode=ro", uri=True)
            tables = {row[0] for row in self.db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
            if not {"topics", "messages"} <= tables:
                raise BagReadError(path, f"not a rosbag2 sqlite3 file (tables: {', '.join(sorted(tables)) or 'none'})")
            columns = {row[1] for row in self.db.execute("PRAGMA table_info(topics)")}
            definitions = {}
            if "message_definitions" in tables:
                definitions = {t: d for t, d in self.db.execute(
                    "SELECT topic_type, encoded_message_definition FROM message_definitions")}
            select = ["topics.id", "name", "type", "COUNT(messages.id)",
                      "offered_qos_profiles" if "offered_qos_profiles" in columns else "''",
                      "type_description_hash" if "type_description_hash" in columns else "''"]
            rows = self.db.execute(f"SELECT {', '.join(select)} FROM topics LEFT JOIN messages ON topics.id = messages.topic_id "
                                   "GROUP BY topics.id ORDER BY topics.id").fetchall()
            span = self.db.execute("SELECT MIN(timestamp), MAX(timestamp), COUNT(*) FROM messages").fetchone()
        except sqlite3.Error as error:
            raise BagReadError(path, f"not a readable sqlite3 file ({error})") from None
        self.ids = {}
        self.topics = []
        for topic_id, name, msgtype, count, qos_text, type_hash in rows:
            qos, problem = parse_offered_qos(qos_text)
            self.ids[topic_id] = (name, msgtype)
            self.topics.append(_FileTopic(name, msgtype, count, qos, type_hash or "", definitions.get(msgtype), problem))
        self.start_ns, self.end_ns, self.count = (span[0] or 0), (span[1] or 0), span[2]

    def messages(self, names: set[str] | None) -> Iterator[tuple[str, str, int, bytes]]:
        ids = [i for i, (name, _) in self.ids.items() if names is None or name in names]
        if not ids:
            return
        query = (f"SELECT topic_id, timestamp, data FROM messages WHERE topic_id IN ({','.join('?' * len(ids))}) "
                 "ORDER BY timestamp, id")
        try:
            for topic_id, timestamp, data in self.db.execute(query, ids):
                name, msgtype = self.ids[topic_id]
                yield name, msgtype, timestamp, bytes(data)
        except sqlite3.Error as error:
            raise BagReadError(self.path, f"read failed ({error})") from None

    def close(self) -> None:
        self.db.close()
        if self._tmp is not None:
            self._tmp.close()


def _check_nonempty(path: Path) -> None:
    if not path.exists():
        raise BagReadError(path, "missing (named in metadata.yaml, not on disk)")
    if path.stat().st_size == 0:
        raise BagReadError(path, "zero-length file (nothing was ever written to it)")


def _file_index(path: Path) -> tuple:
    """Sort key: `<name>_<N>.<ext>` by N, so _10 comes after _9."""
    match = re.match(r"(.*)_(\d+)$", path.name.split(".")[0])
    return (match.group(1), int(match.group(2)), path.name) if match else (path.name, -1, path.name)


def storage_files(path: str | Path) -> list[Path]:
    """The storage files of a bag directory without metadata.yaml (or the file itself), in split order."""
    path = Path(path)
    if path.is_file():
        return [path]
    files = [p for p in path.iterdir() if p.is_file() and any(p.name.endswith(s) or p.name.endswith(s + ".zstd")
                                                             for s in STORAGE_SUFFIXES)]
    return sorted(files, key=_file_index)


def mcap_files(path: str | Path) -> list[Path]:
    """The .mcap files of a bag (directory or file), in split order."""
    return [p for p in storage_files(path) if p.suffix == ".mcap"]


def _storage_of(path: Path) -> tuple[str, bool]:
    name = path.name
    compressed = name.endswith(".zstd")
    suffix = Path(name.removesuffix(".zstd")).suffix
    if suffix not in STORAGE_SUFFIXES:
        raise BagReadError(path, f"unknown storage file type {suffix or name!r} (this reader knows .mcap and .db3)")
    return STORAGE_SUFFIXES[suffix], compressed


# --- a bag: metadata plus files ---------------------------------------------------------

class _Bag:
    """An opened bag: its metadata (if any), its storage files, and the merged topic table."""

    def __init__(self, path: Path) -> None:
        self.path = path
        if not path.exists():
            raise BagReadError(path, "no such file or directory")
        self.metadata: BagMetadata | None = None
        self.warnings: list[str] = []
        message_compression = False
        if path.is_dir() and (path / METADATA_FILE).exists():
            try:
                self.metadata = load_metadata(path)
            except MetadataError as error:
                raise BagReadError(path / METADATA_FILE, str(error).split(": ", 1)[-1]) from None
            m = self.metadata
            if m.compression_mode not in ("", "none", "file", "message"):
                raise BagReadError(path / METADATA_FILE, f"unknown compression_mode {m.compression_mode!r}")
            if m.compression_mode in ("file", "message") and m.compression_format != "zstd":
                raise BagReadError(path / METADATA_FILE, f"unknown compression_format {m.compression_format!r} (zstd is known)")
            message_compression = m.compression_mode == "message"
            if not m.relative_file_paths:
                raise BagReadError(path / METADATA_FILE, "relative_file_paths is empty: the bag names no file")
            files = [path / Path(p).name if not (path / p).exists() else path / p for p in m.relative_file_paths]
            missing = [f for f in files if not f.exists()]
            if missing:
                raise BagReadError(path / METADATA_FILE, f"names {len(missing)} missing file(s): "
                                   + ", ".join(str(f) for f in missing))
            kinds = [(m.storage_id, m.compression_mode == "file") for _ in files]
        elif path.is_dir():
            files = storage_files(path)
            if not files:
                raise BagReadError(path, "neither metadata.yaml nor a .mcap or .db3 file: not a bag")
            kinds = [_storage_of(f) for f in files]
            self.warnings.append("no metadata.yaml: topics, types and QoS come from the storage files")
        else:
            files = [path]
            kinds = [_storage_of(path)]
        self.message_compression = message_compression
        self.files = []
        try:
            for file, (storage, whole_file_zstd) in zip(files, kinds):
                opener = _McapFile if storage == "mcap" else _Sqlite3File
                self.files.append(opener(file, whole_file_zstd))
        except BagReadError:
            self.close()
            raise
        self.topics = self._merge_topics()

    def _merge_topics(self) -> dict[str, TopicInfo]:
        topics: dict[str, TopicInfo] = {}
        for file in self.files:
            for t in file.topics:
                info = topics.get(t.name)
                if info is None:
                    info = topics[t.name] = TopicInfo(t.name, t.msgtype, 0, list(t.offered_qos), t.type_hash, t.definition)
                elif info.msgtype != t.msgtype and t.msgtype:
                    info.notes.append(f"{file.path.name} holds type {t.msgtype}, not {info.msgtype}")
                info.count += t.count
                if t.qos_problem:
                    info.notes.append(f"{file.path.name}: {t.qos_problem}")
                if not info.offered_qos and t.offered_qos:
                    info.offered_qos = list(t.offered_qos)
                if info.definition is None and t.definition is not None:
                    info.definition = t.definition
                info.type_hash = info.type_hash or t.type_hash
        if self.metadata is None:
            return topics
        for meta in self.metadata.topics:
            info = topics.get(meta.name)
            if meta.qos_problem:
                (info.notes if info else self.warnings).append(f"metadata.yaml {meta.name}: {meta.qos_problem}")
            if info is None:
                if meta.message_count:
                    self.warnings.append(f"metadata.yaml lists {meta.message_count} messages on {meta.name} ({meta.msgtype}); "
                                         "the files hold none")
                topics[meta.name] = TopicInfo(meta.name, meta.msgtype, 0, list(meta.offered_qos), meta.type_hash, None)
                continue
            if info.msgtype and meta.msgtype != info.msgtype:
                info.notes.append(f"metadata.yaml says type {meta.msgtype}, the files {info.msgtype}; read as {info.msgtype}")
                continue
            info.msgtype = info.msgtype or meta.msgtype
            if meta.offered_qos:
                if info.offered_qos and _qos_key(info.offered_qos) != _qos_key(meta.offered_qos):
                    info.notes.append("QoS differs between metadata.yaml and the storage (played as in metadata.yaml): "
                                      f"{_describe_qos(meta.offered_qos)} vs {_describe_qos(info.offered_qos)}")
                info.offered_qos = list(meta.offered_qos)
            info.type_hash = meta.type_hash or info.type_hash
            if meta.message_count != info.count:
                self.warnings.append(f"{meta.name}: metadata.yaml says {meta.message_count} messages, the files hold {info.count}")
        return topics

    def info(self) -> BagInfo:
        counted = [f for f in self.files if f.count]
        start = min((f.start_ns for f in counted), default=0)
        end = max((f.end_ns for f in counted), default=0)
        m = self.metadata
        compression = f"{m.compression_format} {m.compression_mode}" if m and m.compression_mode in ("file", "message") else ""
        storage = m.storage_id if m else ("sqlite3" if all(isinstance(f, _Sqlite3File) for f in self.files) else "mcap")
        return BagInfo(self.path, [f.path for f in self.files], self.topics, start, end, sum(f.count for f in self.files),
                       (m.ros_distro or None) if m else None, dict(m.custom_data) if m else {}, storage,
                       m.version if m else None, compression, list(self.warnings))

    def messages(self, names: set[str] | None) -> Iterator[tuple[str, str, int, bytes]]:
        streams = [self._file_messages(f, names) for f in self.files]
        yield from heapq.merge(*streams, key=lambda m: m[2]) if len(streams) > 1 else streams[0]

    def _file_messages(self, file, names):
        decompressor = zstandard.ZstdDecompressor() if self.message_compression else None
        read = 0
        try:
            for topic, msgtype, timestamp, data in file.messages(names):
                if decompressor is not None:
                    data = decompressor.decompress(data)
                yield topic, msgtype or self.topics[topic].msgtype, timestamp, data
                read += 1
        except BagReadError:
            raise
        except Exception as error:  # noqa: BLE001 - damaged bytes raise anything (CRCValidationError, struct.error, ...)
            raise BagReadError(file.path, f"read failed after {read} messages of this file ({type(error).__name__}: {error})",
                               _scan_or_none(file.path)) from None

    def close(self) -> None:
        for f in getattr(self, "files", []):
            f.close()


def _qos_key(profiles: list[Qos]) -> list[tuple]:
    """What matters for matching and playback: reliability, durability, and deadline / lifespan only when finite."""
    return sorted((q.reliability.value, q.durability.value) for q in profiles)


def _describe_qos(profiles: list[Qos]) -> str:
    return ", ".join(f"{q.reliability.name.lower()}/{q.durability.name.lower()}" for q in profiles) or "none"


# --- the public functions ----------------------------------------------------------------

def open_info(path: str | Path) -> BagInfo:
    """Topics, types, counts, QoS and time span of a bag (directory, .mcap or .db3); BagReadError."""
    bag = _Bag(Path(path))
    try:
        return bag.info()
    finally:
        bag.close()


def read_messages(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[tuple[str, str, int, bytes]]:
    """(topic, msgtype, timestamp ns, CDR bytes) in time order over all files; BagReadError names the file."""
    bag = _Bag(Path(path))
    try:
        names = None if topics is None else set(topics)
        if names is not None and not names & set(bag.topics):
            return
        yield from bag.messages(names)
    finally:
        bag.close()


def decode_messages(path: str | Path, topics: Iterable[str] | None = None, types: MessageTypes | None = None
                    ) -> tuple[Iterator[tuple[str, str, int, object]], dict[str, str]]:
    """Decoded messages (rosbags dataclasses) and {topic: type} skipped because no definition is known.

    Definitions come from the bag's own schemas first, then the Jazzy store and
    .msg files; unknown types are skipped with one warning that names the bag
    and lists them.
    """
    info = open_info(path)
    types = types or MessageTypes()
    wanted = None if topics is None else set(topics)
    skipped = {}
    for topic, t in info.topics.items():
        if wanted is not None and topic not in wanted:
            continue
        known = (t.msgtype in types.store.fielddefs
                 or (t.definition is not None and types.register_definition(t.msgtype, t.definition))
                 or types.ensure(t.msgtype))
        if not known:
            skipped[topic] = t.msgtype
    if skipped:
        log.warning("%s: skipping topics of unknown message types (no definition in the bag or on AMENT_PREFIX_PATH): %s",
                    path, ", ".join(f"{topic} ({msgtype})" for topic, msgtype in sorted(skipped.items())))
    chosen = [t for t in info.topics if (wanted is None or t in wanted) and t not in skipped]

    def generate():
        if not chosen:
            return
        for topic, msgtype, timestamp, data in read_messages(path, chosen):
            try:
                message = types.deserialize(data, msgtype)
            except Exception as error:  # noqa: BLE001 - rosbags raises SerdeError, IndexError, struct.error, ...
                raise BagReadError(Path(path), f"message on {topic} at t = {timestamp} ns does not decode as {msgtype} "
                                   f"({type(error).__name__}: {error})") from None
            yield topic, msgtype, timestamp, message

    return generate(), skipped


# --- command line -------------------------------------------------------------------

def format_info(info: BagInfo) -> str:
    lines = [f"bag: {info.path}",
             f"storage: {info.storage_id}, metadata version {info.metadata_version if info.metadata_version is not None else '- (no metadata.yaml)'}"
             + (f", compression {info.compression}" if info.compression else ""),
             f"files: {', '.join(str(f) for f in info.files)}",
             f"messages: {info.message_count}, from {format_time(info.start_ns)} s to {format_time(info.end_ns)} s "
             f"({format_time(info.end_ns - info.start_ns)} s)", f"ros_distro: {info.ros_distro}"]
    if info.custom_data:
        lines.append("custom_data: " + ", ".join(f"{k}={v}" for k, v in info.custom_data.items()))
    for topic in sorted(info.topics.values(), key=lambda t: t.name):
        lines.append(f"  {topic.name}  {topic.msgtype}  {topic.count} messages  (offered: {_describe_qos(topic.offered_qos)})")
        lines.extend(f"    note: {note}" for note in topic.notes)
    lines.extend(f"warning: {w}" for w in info.warnings)
    return "\n".join(lines)
