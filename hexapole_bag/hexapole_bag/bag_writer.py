"""Write a rosbag2 bag (MCAP storage, metadata version 9) from serialized CDR messages. No rclpy.

The files are written with the public API of the mcap package's Writer
(profile `ros2`, one `ros2msg` schema per type, one `cdr` channel per topic
with `offered_qos_profiles` and `topic_type_hash` in its metadata, chunk CRCs,
data section CRC, summary CRC, a `rosbag2` metadata record), named as
rosbag2 names them: `<dir>/<dir>_0.mcap`, `_1`, ... On close, metadata.yaml.

On top of that:
- log time = receive time, made monotonic per file (a message stamped
  earlier than the one before it is logged at the earlier one's time; its
  own stamp stays in publish_time), as rosbag2, whose receive times never go
  backwards;
- every chunk is closed by `Writer.flush()` (which also flushes the file to
  the OS) when it holds `chunk_bytes` or is `chunk_interval_s` old, so a
  killed process leaves a file whose complete chunks bag_recovery reads back;
- splitting: a new file when the current one would exceed `max_file_bytes`
  or its messages would span more than `max_file_duration_s` (rosbag2's
  --max-bag-size, --max-bag-duration);
- `max_bytes` bounds the whole bag, summaries included: a message that would
  overflow it is refused with SizeLimitReached and the bag stays closable;
  the bound is computed from the MCAP record layout of what is pending;
- `min_free_bytes` stops (DiskFull) while the file system still has room for
  the summary; an OSError while writing truncates the file to its last
  complete chunk and leaves it without a summary, for bag_recovery.
"""

from __future__ import annotations

import os
import shutil
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from mcap import __version__ as MCAP_VERSION
from mcap.writer import CompressionType, Writer
from rosbags.interfaces import Qos
from rosbags.rosbag2.metadata import dump_qos_v9
from ruamel.yaml import YAML

from .bag_metadata import BagMetadata, FileMetadata, TopicMetadata, dump_metadata, write_metadata
from .mcap_scan import scan
from .msg_types import MessageTypes
from io import StringIO

ROS_DISTRO = "jazzy"
CHUNK_BYTES = 2**20
CHUNK_INTERVAL_S = 1.0
FREE_SPACE_CHECK_S = 0.5
COMPRESSIONS = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD}
_R = 9  # opcode + length of every MCAP record
_MAX_INT_DIGITS = 20


class BagFull(Exception):
    """The bag cannot take more messages; it is still open and can be closed normally."""


class SizeLimitReached(BagFull):
    pass


class DiskFull(BagFull):
    pass


class UnknownType(Exception):
    """No message definition for a type (not in the Jazzy store, no .msg file on AMENT_PREFIX_PATH)."""


@dataclass
class WriteFailure:
    """What an OSError while writing cost: the file was cut back to its last complete chunk."""
    error: str
    lost_messages: int


@dataclass
class Topic:
    """A recorded topic (what add_topic returns and write takes)."""
    id: int
    topic: str
    msgtype: str
    msgdef: str
    digest: str  # RIHS01 type hash
    offered_qos: list[Qos]
    qos_text: str


@dataclass
class BagSummary:
    path: Path
    mcap_path: Path  # the first file
    counts: dict[str, int]
    size_bytes: int  # all files
    stop_reason: str = ""
    failure: WriteFailure | None = None
    complete: bool = True  # False: the last file has no summary (see bag_recovery.recover)
    files: list[Path] = field(default_factory=list)


def _zstd_bound(n: int) -> int:
    """ZSTD_compressBound: the largest zstd frame for n input bytes."""
    return n + (n >> 8) + ((131072 - n) >> 11 if n < 131072 else 0) + 64


def _string(s: str) -> int:
    return 4 + len(s.encode())


@dataclass
class _File:
    """One .mcap being written, and what a kill or rollback leaves of it."""
    path: Path
    stream: object
    writer: Writer
    channel_ids: dict[int, int] = field(default_factory=dict)  # topic id -> channel id in this file
    pending_bytes: int = 0  # uncompressed records in the open chunk
    pending_per_channel: dict[int, int] = field(default_factory=dict)
    chunk_opened: float = 0.0
    chunks: int = 0
    chunk_channels: int = 0  # sum over closed chunks of their channel count (chunk index sizes)
    counts: dict[int, int] = field(default_factory=dict)  # topic id -> messages (all written)
    committed_counts: dict[int, int] = field(default_factory=dict)
    committed_offset: int = 0
    start_ns: int | None = None
    end_ns: int = 0
    last_log_ns: int = 0
    complete: bool = False
    size: int = 0  # once closed

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())


class BagWriter:
    """A rosbag2 MCAP bag being recorded; thread-safe (one lock around every operation)."""

    def __init__(self, path: str | Path, types: MessageTypes | None = None, *, max_bytes: int | None = None,
                 min_free_bytes: int = 0, chunk_bytes: int = CHUNK_BYTES, chunk_interval_s: float = CHUNK_INTERVAL_S,
                 clock: Callable[[], float] = time.monotonic, free_bytes: Callable[[Path], int] | None = None,
                 max_file_bytes: int | None = None, max_file_duration_s: float | None = None,
                 compression: str = "none", open_stream: Callable[[Path], object] | None = None) -> None:
        if not 0 < chunk_bytes <= CHUNK_BYTES:
            raise ValueError(f"chunk_bytes must be in (0, {CHUNK_BYTES}]")
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {', '.join(COMPRESSIONS)}, got {compression!r}")
        self.path = Path(path)
        self.types = types or MessageTypes()
        self.max_bytes, self.min_free_bytes = max_bytes, min_free_bytes
        self.max_file_bytes = max_file_bytes
        self.max_file_duration_ns = None if max_file_duration_s is None else int(max_file_duration_s * 1e9)
        self.chunk_bytes, self.chunk_interval_s, self.clock = chunk_bytes, chunk_interval_s, clock
        self.compression = compression
        self.free_bytes = free_bytes or (lambda p: shutil.disk_usage(p).free)
        self.open_stream = open_stream or (lambda p: open(p, "wb"))
        self._lock = threading.Lock()
        self._topics: dict[str, Topic] = {}
        self._files: list[_File] = []
        self._custom: dict[str, str] = {}
        self._free_checked = -float("inf")
        self._static_bytes = 0  # schemas, channels and the metadata record of one file (summary included)
        self.failure: WriteFailure | None = None
        self.stop_reason = ""
        self._closed = False

    # --- life cycle ---------------------------------------------------------
    def open(self) -> "BagWriter":
        if self.max_bytes is not None and self.max_bytes < 4096:
            raise ValueError("max_bytes below 4096: not even the header and summary fit")
        if self.path.exists():
            raise FileExistsError(f"{self.path} exists already")
        self.path.mkdir(parents=True)
        self._check_free_space(force=True)
        self._open_file()
        return self

    def __enter__(self) -> "BagWriter":
        return self.open()

    def __exit__(self, *exc) -> None:
        if not self._closed:
            self.close()

    @property
    def mcap_path(self) -> Path:
        return self.path / f"{self.path.name}_0.mcap"

    @property
    def files(self) -> list[Path]:
        return [f.path for f in self._files]

    def set_custom_data(self, key: str, value: str) -> None:
        """An entry of metadata.yaml's custom_data (strings only, as rosbag2)."""
        self._custom[str(key)] = str(value)

    # --- topics and messages --------------------------------------------------
    def add_topic(self, topic: str, msgtype: str, offered_qos: Sequence[Qos] = ()) -> Topic:
        """Register a topic (once); UnknownType when no definition of msgtype can be found."""
        with self._lock:
            if topic in self._topics:
                return self._topics[topic]
            if not self.types.ensure(msgtype):
                raise UnknownType(msgtype)
            msgdef, rihs01 = self.types.definition(msgtype)
            qos_text = _qos_yaml(offered_qos)
            entry = Topic(len(self._topics) + 1, topic, msgtype, msgdef, rihs01, list(offered_qos), qos_text)
            if self.max_bytes is not None:
                extra = 3 * (self._schema_bytes(entry) + self._channel_bytes(entry)) + 2 * len(qos_text) + 400 + 3 * len(topic)
                if self._estimate_total() + extra > self.max_bytes:
                    raise SizeLimitReached(f"size limit of {self.max_bytes} bytes reached adding {topic}")
            self._topics[topic] = entry
            self._static_bytes = self._static_size()
            self._guarded(lambda: self._register(self._files[-1], entry))
            return entry

    def write(self, topic: Topic, timestamp_ns: int, data: bytes | memoryview, publish_time_ns: int | None = None) -> None:
        """Append one serialized message; BagFull (message not written) when a limit would be crossed."""
        with self._lock:
            if self.failure is not None:
                raise BagFull(self.stop_reason)
            self._check_free_space()
            file = self._files[-1]
            size = _R + 22 + len(data)
            if file.pending_bytes and file.pending_bytes + size > self.chunk_bytes:
                self._commit(file)
            if self._should_split(file, size, timestamp_ns):
                file = self._split()
            if self.max_bytes is not None and self._estimate_total(size, topic.id) > self.max_bytes:
                self.stop_reason = f"size limit of {self.max_bytes} bytes reached"
                raise SizeLimitReached(self.stop_reason)
            if not file.pending_bytes:
                file.chunk_opened = self.clock()
            log_ns = max(int(timestamp_ns), file.last_log_ns)
            publish_ns = int(timestamp_ns if publish_time_ns is None else publish_time_ns)
            channel = file.channel_ids[topic.id]
            self._guarded(lambda: file.writer.add_message(channel, log_ns, bytes(data), publish_ns))
            file.last_log_ns = log_ns
            file.start_ns = log_ns if file.start_ns is None else file.start_ns
            file.end_ns = log_ns
            file.counts[topic.id] = file.counts.get(topic.id, 0) + 1
            file.pending_bytes += size
            file.pending_per_channel[channel] = file.pending_per_channel.get(channel, 0) + 1
            if file.pending_bytes >= self.chunk_bytes or self.clock() - file.chunk_opened >= self.chunk_interval_s:
                self._commit(file)

    def flush(self) -> None:
        """Close the pending chunk if it is older than chunk_interval_s (call when idle)."""
        with self._lock:
            file = self._files[-1] if self._files else None
            if (self.failure is None and file is not None and any(file.pending_per_channel.values())
                    and self.clock() - file.chunk_opened >= self.chunk_interval_s):
                self._commit(file)

    def counts(self) -> dict[str, int]:
        with self._lock:
            return {t.topic: sum(f.counts.get(t.id, 0) for f in self._files) for t in self._topics.values()}

    def committed_messages(self) -> int:
        """Messages in complete, flushed chunks: what a kill at this moment leaves readable."""
        with self._lock:
            return sum(sum(f.committed_counts.values()) for f in self._files)

    def size_bytes(self) -> int:
        """The size the bag's files would have if closed now (an upper bound)."""
        with self._lock:
            return self._estimate_total()

    def close(self) -> BagSummary:
        """Finish the last file (summary, indexes), then write metadata.yaml."""
        with self._lock:
            if self.stop_reason:
                self._custom["hexapole.stop_reason"] = self.stop_reason
            if self.failure is None and self._files and not self._files[-1].complete:
                try:
                    self._finish(self._files[-1])
                except OSError as error:
                    self._roll_back(error)
            if self.failure is not None and self._files and not self._files[-1].complete:
                self._rewrite_committed(self._files[-1])
            if self._files and self._files[-1].stream is not None and not self._files[-1].stream.closed:
                self._files[-1].stream.close()
            complete = all(f.complete for f in self._files)
            try:
                write_metadata(self.path, self._metadata())
            except OSError as error:
                complete = False
                self.stop_reason = f"{self.stop_reason}; metadata.yaml not written ({error})".lstrip("; ")
            self._closed = True
            counts = {t.topic: sum(f.counts.get(t.id, 0) for f in self._files) for t in self._topics.values()}
            size = sum(f.path.stat().st_size for f in self._files if f.path.exists())
            return BagSummary(self.path, self.mcap_path, counts, size, self.stop_reason, self.failure, complete, self.files)

    def abort(self) -> None:
        """Close the file without summary or metadata.yaml (what a crash leaves)."""
        with self._lock:
            for f in self._files:
                if not f.stream.closed:
                    f.stream.close()
            self._closed = True

    # --- files ------------------------------------------------------------------
    def _open_file(self) -> _File:
        file = self._new_file(self.path / f"{self.path.name}_{len(self._files)}.mcap")
        self._files.append(file)
        self._static_bytes = self._static_size()
        return file

    def _new_file(self, path: Path) -> _File:
        """A started .mcap with every known topic registered (in its first chunk)."""
        stream = self.open_stream(path)
        writer = Writer(stream, chunk_size=2**62, compression=COMPRESSIONS[self.compression], enable_crcs=True,
                        enable_data_crcs=True)
        file = _File(path, stream, writer)
        writer.start(profile="ros2", library=f"hexapole_bag (mcap {MCAP_VERSION})")
        for topic in self._topics.values():
            self._register(file, topic)
        stream.flush()
        file.committed_offset = stream.tell()
        return file

    def _register(self, file: _File, topic: Topic) -> None:
        schema = file.writer.register_schema(topic.msgtype, "ros2msg", topic.msgdef.encode())
        file.channel_ids[topic.id] = file.writer.register_channel(
            topic.topic, "cdr", schema, {"offered_qos_profiles": topic.qos_text, "topic_type_hash": topic.digest})
        file.pending_bytes += self._schema_bytes(topic) + self._channel_bytes(topic)
        if not file.pending_per_channel:
            file.chunk_opened = self.clock()
        file.pending_per_channel.setdefault(file.channel_ids[topic.id], 0)

    def _should_split(self, file: _File, size: int, timestamp_ns: int) -> bool:
        if not file.message_count:
            return False
        if self.max_file_duration_ns is not None and timestamp_ns - file.start_ns > self.max_file_duration_ns:
            return True
        return self.max_file_bytes is not None and self._estimate_file(file, size) > self.max_file_bytes

    def _split(self) -> _File:
        self._guarded(lambda: self._finish(self._files[-1]))
        return self._guarded(self._open_file)

    def _finish(self, file: _File) -> None:
        file.writer.add_metadata("rosbag2", {"serialized_metadata": dump_metadata(self._metadata())})
        file.writer.finish()
        file.stream.close()
        file.complete = True
        file.size = file.path.stat().st_size
        file.committed_counts = dict(file.counts)

    def _commit(self, file: _File) -> None:
        if not any(file.pending_per_channel.values()):
            return  # only schemas and channels pending: the mcap Writer writes no chunk without messages
        self._guarded(file.writer.flush)  # closes the chunk, writes its message indexes, flushes to the OS
        file.chunks += 1
        file.chunk_channels += len(file.pending_per_channel)
        file.pending_bytes = 0
        file.pending_per_channel = {}
        file.committed_offset = file.stream.tell()
        file.committed_counts = dict(file.counts)

    def _guarded(self, operation):
        """Run a file-writing operation; an OSError cuts the file back to its last chunk and raises DiskFull."""
        try:
            return operation()
        except OSError as error:
            self._roll_back(error)
            raise DiskFull(self.stop_reason) from error

    def _roll_back(self, error: OSError) -> None:
        """Forget everything after the last complete chunk: truncate the file there, without a summary."""
        if self.failure is not None:
            return
        file = self._files[-1]
        lost = file.message_count - sum(file.committed_counts.values())
        self.failure = WriteFailure(f"{type(error).__name__}: {error}", lost)
        self.stop_reason = (f"write failed ({error.strerror or error}); the file was cut back to its last complete chunk, "
                            f"{lost} messages lost")
        try:
            file.stream.close()  # the failed flush is retried and fails again; the descriptor is closed all the same
        except OSError:
            pass
        try:
            with open(file.path, "r+b") as f:
                f.truncate(file.committed_offset)
        except OSError:
            pass
        file.counts = dict(file.committed_counts)
        file.complete = False

    def _rewrite_committed(self, file: _File) -> None:
        """After a failed write: rewrite the file's complete chunks as a closed file (needs room for one more copy).

        The cut-back file is renamed `.partial`, scanned (bag_recovery.scan) and
        written again with a summary; if that fails too, the cut-back file is put
        back as it was, without a summary, for scripts/record --recover.
        """
        partial = file.path.with_name(file.path.name + ".partial")
        try:
            file.path.replace(partial)
            kept = scan(partial)
            new = self._new_file(file.path)
            by_name = {t.topic: t for t in self._topics.values()}
            for topic, log_ns, data in kept.messages:
                t = by_name[topic]
                new.writer.add_message(new.channel_ids[t.id], log_ns, data, log_ns)
                new.counts[t.id] = new.counts.get(t.id, 0) + 1
                new.start_ns = log_ns if new.start_ns is None else new.start_ns
                new.end_ns = log_ns
            self._files[self._files.index(file)] = new
            try:
                self._finish(new)
            except BaseException:
                self._files[self._files.index(new)] = file
                raise
            partial.unlink()
        except Exception:  # noqa: BLE001 - no room for the copy either: keep the cut-back file as it was
            if partial.exists():
                partial.replace(file.path)
            file.complete = False

    def _metadata(self) -> BagMetadata:
        files = [FileMetadata(f.path.name, f.start_ns or 0, (f.end_ns - f.start_ns) if f.start_ns is not None else 0,
                              f.message_count) for f in self._files]
        counted = [f for f in self._files if f.start_ns is not None]
        start = min((f.start_ns for f in counted), default=0)
        end = max((f.end_ns for f in counted), default=0)
        topics = [TopicMetadata(t.topic, t.msgtype, sum(f.counts.get(t.id, 0) for f in self._files), "cdr",
                                list(t.offered_qos), t.digest) for t in self._topics.values()]
        custom = {"hexapole.writer": f"hexapole_bag.bag_writer (mcap {MCAP_VERSION})", **self._custom}
        return BagMetadata(9, "mcap", [f.path.name for f in self._files], start, end - start,
                           sum(f.message_count for f in self._files), topics, "", "", files, custom,
                           os.environ.get("ROS_DISTRO") or ROS_DISTRO)

    def _check_free_space(self, force: bool = False) -> None:
        if self.min_free_bytes <= 0 or (not force and self.clock() - self._free_checked < FREE_SPACE_CHECK_S):
            return
        self._free_checked = self.clock()
        free = self.free_bytes(self.path)
        if free < self.min_free_bytes:
            self.stop_reason = f"free disk space {free} bytes below the reserve of {self.min_free_bytes} bytes"
            raise DiskFull(self.stop_reason)

    # --- size bound (MCAP record layout) ------------------------------------------------
    @staticmethod
    def _schema_bytes(t: Topic) -> int:
        return _R + 2 + _string(t.msgtype) + _string("ros2msg") + 4 + len(t.msgdef.encode())

    @staticmethod
    def _channel_bytes(t: Topic) -> int:
        metadata = _string("offered_qos_profiles") + _string(t.qos_text) + _string("topic_type_hash") + _string(t.digest)
        return _R + 2 + 2 + _string(t.topic) + _string("cdr") + 4 + metadata

    def _static_size(self) -> int:
        """Summary bytes that depend only on the topics: repeated schemas and channels, the rosbag2 metadata record."""
        topics = list(self._topics.values())
        repeated = sum(self._schema_bytes(t) + self._channel_bytes(t) for t in topics)
        # metadata.yaml text in the rosbag2 record, every number at its widest, plus one more file entry per split
        text = len(dump_metadata(self._metadata()).encode()) + (len(topics) * 3 + 16) * _MAX_INT_DIGITS
        text += (len(self._files) + 1) * (160 + len(self.path.name))
        record = _R + _string("rosbag2") + 4 + _string("serialized_metadata") + 4 + text
        metadata_index = _R + 8 + 8 + _string("rosbag2")
        return repeated + record + metadata_index

    def _estimate_file(self, file: _File, extra: int = 0, topic_id: int | None = None) -> int:
        """Upper bound of this file's size if it were closed now, with one more message of `extra` record bytes."""
        if file.complete:
            return file.size
        channels = len(file.channel_ids)
        pending = file.pending_bytes + extra
        pending_channels = dict(file.pending_per_channel)
        if extra and topic_id is not None and topic_id in file.channel_ids:
            channel = file.channel_ids[topic_id]
            pending_channels[channel] = pending_channels.get(channel, 0) + 1
        compressed = _zstd_bound(pending) if self.compression == "zstd" else pending
        chunk_record = _R + 8 + 8 + 8 + 4 + _string(self.compression if self.compression != "none" else "") + 8 + compressed
        message_indexes = sum(_R + 2 + 4 + 16 * n for n in pending_channels.values())
        open_chunk = chunk_record + message_indexes if pending else 0
        chunks = file.chunks + (1 if pending else 0)
        chunk_index = _R + 8 + 8 + 8 + 8 + 4 + 8 + _string("zstd") + 8 + 8
        chunk_indexes = chunks * chunk_index + 10 * (file.chunk_channels + len(pending_channels))
        statistics = _R + 8 + 2 + 4 + 4 + 4 + 4 + 8 + 8 + 4 + 10 * channels
        data_end = _R + 4
        summary_offsets = 6 * (_R + 1 + 8 + 8)
        footer = _R + 20 + 8
        return (file.stream.tell() + open_chunk + data_end + self._static_bytes + chunk_indexes + statistics
                + summary_offsets + footer)

    def _estimate_total(self, extra: int = 0, topic_id: int | None = None) -> int:
        if not self._files:
            return 0
        closed = sum(f.size for f in self._files[:-1])
        return closed + self._estimate_file(self._files[-1], extra, topic_id)


def _qos_yaml(profiles: Sequence[Qos]) -> str:
    """offered_qos_profiles as rosbag2 Jazzy writes it into an MCAP channel: the version-9 list as a YAML string."""
    if not profiles:
        return ""
    stream = StringIO()
    YAML(typ="safe").dump(dump_qos_v9(list(profiles)), stream)
    return stream.getvalue().strip()
