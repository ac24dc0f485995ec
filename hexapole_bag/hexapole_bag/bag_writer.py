"""Write a rosbag2 bag (MCAP storage, metadata version 9) from serialized CDR messages. No rclpy.

The container is rosbags' `rosbag2.Writer(path, version=9, storage_plugin=MCAP)`:
a directory with `<name>.mcap` and, on close, `metadata.yaml`. On top of it:

- every closed chunk is flushed to the OS at once, and a chunk is closed when
  it holds `chunk_bytes` or is `chunk_interval_s` old, so a killed process
  leaves a file whose complete chunks `bag_reader.recover` reads back;
- `max_bytes` bounds the .mcap file, summary included: a message that would
  overflow it is refused with SizeLimitReached and the bag stays closable;
- `min_free_bytes` stops (DiskFull) while the file system still has room for
  the summary; an OSError while writing (ENOSPC) rolls the file back to the
  last complete chunk and closes it there;
- metadata.yaml gets `ros_distro: jazzy` (rosbags writes `rosbags`).

Uses McapWriter internals of rosbags 0.11.9 (chunk, chunks, bio, close_chunk,
channel_stats); tests/bag/test_bag_writer.py pins that behaviour.
"""

from __future__ import annotations

import os
import shutil
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path

from rosbags.interfaces import Connection, Qos
from rosbags.rosbag2 import StoragePlugin, Writer

from .msg_types import MessageTypes

METADATA_VERSION = 9  # rosbag2 Jazzy
ROS_DISTRO = "jazzy"
CHUNK_BYTES = 2**20  # rosbags closes a chunk above 1 MiB by itself; we never let it get larger
CHUNK_INTERVAL_S = 1.0
FREE_SPACE_CHECK_S = 0.5
_RECORD = 9  # opcode + length of every MCAP record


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
    """What an OSError while writing cost: the file was rolled back to the last complete chunk."""
    error: str
    lost_messages: int


@dataclass
class _Committed:
    offset: int
    chunks: int
    channel_stats: dict[int, int]
    start: int
    end: int
    counts: dict[int, int]
    min_ts: int
    max_ts: int


@dataclass
class BagSummary:
    path: Path
    mcap_path: Path
    counts: dict[str, int]
    size_bytes: int
    stop_reason: str = ""
    failure: WriteFailure | None = None
    complete: bool = True  # False: no summary could be written (see bag_reader.recover)


class BagWriter:
    """A rosbag2 MCAP bag being recorded; thread-safe (one lock around every operation)."""

    def __init__(self, path: str | Path, types: MessageTypes | None = None, *, max_bytes: int | None = None,
                 min_free_bytes: int = 0, chunk_bytes: int = CHUNK_BYTES, chunk_interval_s: float = CHUNK_INTERVAL_S,
                 clock: Callable[[], float] = time.monotonic, free_bytes: Callable[[Path], int] | None = None) -> None:
        if not 0 < chunk_bytes <= CHUNK_BYTES:
            raise ValueError(f"chunk_bytes must be in (0, {CHUNK_BYTES}]")
        self.path = Path(path)
        self.types = types or MessageTypes()
        self.max_bytes, self.min_free_bytes = max_bytes, min_free_bytes
        self.chunk_bytes, self.chunk_interval_s, self.clock = chunk_bytes, chunk_interval_s, clock
        self.free_bytes = free_bytes or (lambda p: shutil.disk_usage(p).free)
        self._writer = Writer(self.path, version=METADATA_VERSION, storage_plugin=StoragePlugin.MCAP)
        self._lock = threading.Lock()
        self._connections: dict[str, Connection] = {}
        self._chunk_opened = 0.0
        self._free_checked = -float("inf")
        self._committed: _Committed | None = None
        self._static_bytes = 0  # schemas, channels, metadata record: recomputed when a topic is added
        self.failure: WriteFailure | None = None
        self.stop_reason = ""

    # --- life cycle ---------------------------------------------------------
    def open(self) -> "BagWriter":
        if self.max_bytes is not None and self.max_bytes < 4096:
            raise ValueError("max_bytes below 4096: not even the header and summary fit")
        self._writer.open()
        self._storage.bio.flush()
        self._snapshot()
        self._check_free_space(force=True)
        return self

    def __enter__(self) -> "BagWriter":
        return self.open()

    def __exit__(self, *exc) -> None:
        if self._writer.storage is not None:
            self.close()

    @property
    def _storage(self):
        return self._writer.storage

    @property
    def mcap_path(self) -> Path:
        return self.path / f"{self.path.name}.mcap"

    def set_custom_data(self, key: str, value: str) -> None:
        """An entry of metadata.yaml's custom_data (strings only, as rosbag2)."""
        self._writer.set_custom_data(key, value)

    # --- topics and messages --------------------------------------------------
    def add_topic(self, topic: str, msgtype: str, offered_qos: Sequence[Qos] = ()) -> Connection:
        """Register a topic (once); UnknownType when no definition of msgtype can be found."""
        with self._lock:
            if topic in self._connections:
                return self._connections[topic]
            if not self.types.ensure(msgtype):
                raise UnknownType(msgtype)
            msgdef, rihs01 = self.types.definition(msgtype)
            if self.max_bytes is not None:
                extra = _RECORD + 4 * 3 + len(msgtype) * 2 + len(msgdef) + 1200 + 500 * len(offered_qos) + len(topic) * 3
                if self._estimate_size() + extra > self.max_bytes:
                    raise SizeLimitReached(f"size limit of {self.max_bytes} bytes reached adding {topic}")
            connection = self._guarded(lambda: self._writer.add_connection(
                topic, msgtype, msgdef=msgdef, rihs01=rihs01, offered_qos_profiles=list(offered_qos)))
            self._connections[topic] = connection
            self._static_bytes = self._static_size()
            return connection

    def write(self, connection: Connection, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized message; BagFull (message not written) when a limit would be crossed."""
        with self._lock:
            if self.failure is not None:
                raise BagFull(self.stop_reason)
            self._check_free_space()
            pending = self._storage.chunk.bio.tell()
            if pending and pending + len(data) + 64 > self.chunk_bytes:
                self._commit()
            if self.max_bytes is not None and self._estimate_size(len(data), connection.id) > self.max_bytes:
                self.stop_reason = f"size limit of {self.max_bytes} bytes reached"
                raise SizeLimitReached(self.stop_reason)
            if not self._storage.chunk.bio.tell():
                self._chunk_opened = self.clock()
            self._guarded(lambda: self._writer.write(connection, timestamp_ns, data))
            if self._storage.chunk.bio.tell() == 0:  # rosbags closed the chunk itself (one message > 1 MiB)
                self._flush_committed()
            elif self.clock() - self._chunk_opened >= self.chunk_interval_s:
                self._commit()

    def flush(self) -> None:
        """Close the pending chunk if it is older than chunk_interval_s (call when idle)."""
        with self._lock:
            if self.failure is None and self._storage.chunk.bio.tell() and self.clock() - self._chunk_opened >= self.chunk_interval_s:
                self._commit()

    def counts(self) -> dict[str, int]:
        with self._lock:
            return {topic: self._writer.counts[c.id] for topic, c in self._connections.items()}

    def committed_messages(self) -> int:
        """Messages in complete, flushed chunks: what a kill at this moment leaves readable."""
        with self._lock:
            return sum(self._committed.counts.values())

    def size_bytes(self) -> int:
        """The size the .mcap file would have if closed now (an upper bound)."""
        with self._lock:
            return self._estimate_size()

    def close(self) -> BagSummary:
        """Write the summary, the indexes and metadata.yaml (after a write failure: up to the last chunk)."""
        with self._lock:
            if self.stop_reason:
                self._writer.set_custom_data("hexapole.stop_reason", self.stop_reason)
            complete = True
            try:
                self._writer.close()
            except OSError as error:
                if self._storage is None:  # the .mcap is complete, metadata.yaml could not be written
                    complete = False
                    self.stop_reason = f"{self.stop_reason}; metadata.yaml not written ({error})".lstrip("; ")
                else:
                    self._roll_back(error)
                    try:
                        self._writer.close()
                    except OSError:
                        if self._storage is not None:
                            self._abort_at_committed()
                        complete = False
            if complete:
                _set_ros_distro(self.path / "metadata.yaml")
            counts = {topic: self._writer.counts[c.id] for topic, c in self._connections.items()}
            return BagSummary(self.path, self.mcap_path, counts, self.mcap_path.stat().st_size, self.stop_reason, self.failure, complete)

    def abort(self) -> None:
        """Close the file without summary or metadata.yaml (what a crash leaves)."""
        with self._lock:
            self._writer.abort()

    # --- internals ------------------------------------------------------------
    def _guarded(self, operation):
        """Run a file-writing operation; an OSError rolls back to the last chunk and raises DiskFull."""
        try:
            return operation()
        except OSError as error:
            self._roll_back(error)
            raise DiskFull(self.stop_reason) from error

    def _commit(self) -> None:
        self._guarded(self._storage.close_chunk)
        self._flush_committed()

    def _flush_committed(self) -> None:
        self._guarded(self._storage.bio.flush)
        self._snapshot()

    def _snapshot(self) -> None:
        s, w = self._storage, self._writer
        self._committed = _Committed(s.bio.tell(), len(s.chunks), dict(s.channel_stats), s.message_start_time,
                                     s.message_end_time, dict(w.counts), w.min_timestamp, w.max_timestamp)

    def _roll_back(self, error: OSError) -> None:
        """Forget everything after the last complete chunk: truncate the file there, restore the counters."""
        s, w, c = self._storage, self._writer, self._committed
        lost = sum(w.counts.values()) - sum(c.counts.values())
        self.failure = WriteFailure(f"{type(error).__name__}: {error}", lost)
        self.stop_reason = f"write failed ({error.strerror or error}); rolled back to the last complete chunk, {lost} messages lost"
        try:
            s.bio.close()  # the failed flush is retried and fails again; the descriptor is closed all the same
        except OSError:
            pass
        s.bio = open(s.path, "r+b")
        s.bio.truncate(c.offset)
        s.bio.seek(c.offset)
        del s.chunks[c.chunks:]
        s.channel_stats = {k: c.channel_stats.get(k, 0) for k in s.channel_stats}
        s.message_start_time, s.message_end_time = c.start, c.end
        s.chunk = type(s.chunk)(2**63 - 1, 0, BytesIO(), defaultdict(list))
        w.counts = {k: c.counts.get(k, 0) for k in w.counts}
        w.min_timestamp, w.max_timestamp = c.min_ts, c.max_ts

    def _abort_at_committed(self) -> None:
        """The summary did not fit either: leave the data section up to the last chunk, no footer."""
        storage = self._storage
        try:
            self._writer.abort()
        except OSError:
            pass
        with open(storage.path, "r+b") as f:
            f.truncate(self._committed.offset)

    def _check_free_space(self, force: bool = False) -> None:
        if self.min_free_bytes <= 0 or (not force and self.clock() - self._free_checked < FREE_SPACE_CHECK_S):
            return
        self._free_checked = self.clock()
        free = self.free_bytes(self.path)
        if free < self.min_free_bytes:
            self.stop_reason = f"free disk space {free} bytes below the reserve of {self.min_free_bytes} bytes"
            raise DiskFull(self.stop_reason)

    def _static_size(self) -> int:
        """Summary bytes that only change with the topics: schemas, channels, the rosbag2 metadata record."""
        s, w = self._storage, self._writer
        schemas = sum(_RECORD + 14 + len(x.name) + len(x.encoding) + len(x.data.encode()) for x in s.schemas)
        channels = sum(_RECORD + 16 + len(x.topic) + len(x.message_encoding) + len(x.metadata) for x in s.channels)
        metadata = 2048 + sum(900 + 3 * len(c.topic) + 450 * len(c.ext.offered_qos_profiles) for c in w.connections)
        return schemas + channels + metadata

    def _estimate_size(self, extra_data: int = 0, connection_id: int | None = None) -> int:
        """Upper bound of the file size if closed now, with one more message of extra_data bytes."""
        s = self._storage
        channels = len(s.channels)
        pending = s.chunk.bio.tell()
        in_chunk = len(s.chunk.msgs)
        pending_messages = sum(len(v) for v in s.chunk.msgs.values())
        if extra_data:
            pending += _RECORD + 22 + extra_data
            in_chunk += connection_id not in s.chunk.msgs
            pending_messages += 1
        chunk_record = _RECORD + 36 + pending if pending else 0
        message_index = in_chunk * (_RECORD + 6) + 16 * pending_messages
        chunk_indexes = (len(s.chunks) + (1 if pending else 0)) * (_RECORD + 56 + 10 * channels)
        # data end, metadata index, statistics, 5 summary offsets, footer, magic
        fixed = (_RECORD + 4) + (_RECORD + 40) + (_RECORD + 46 + 10 * channels) + 5 * (_RECORD + 17) + (_RECORD + 20) + 8
        return s.bio.tell() + chunk_record + message_index + chunk_indexes + self._static_bytes + fixed

def _set_ros_distro(metadata_path: Path) -> None:
    """rosbags writes `ros_distro: rosbags`; rosbag2 Jazzy writes the distribution (ROS_DISTRO, else jazzy)."""
    distro = os.environ.get("ROS_DISTRO") or ROS_DISTRO
    text = metadata_path.read_text()
    old = "\n  ros_distro: rosbags\n"
    if text.count(old) == 1:
        tmp = metadata_path.with_suffix(".yaml.tmp")
        tmp.write_text(text.replace(old, f"\n  ros_distro: {distro}\n"))
        tmp.replace(metadata_path)
