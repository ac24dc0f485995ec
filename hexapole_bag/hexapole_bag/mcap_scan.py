"""Scan damaged or unclosed MCAP files record by record, CRCs checked, and rewrite the intact part. No rclpy.

The scan walks the MCAP framing (opcode, 8-byte length, body; the MCAP
specification) from the magic to the data end:
- a chunk counts only if it is complete, decompresses and matches its CRC
  (the uncompressed_crc the writer stored); otherwise it is dropped whole,
  and the message index records that follow it say how many messages it held;
- bytes that are not a record (a damaged length or opcode) are skipped up to
  the next chunk that parses and matches its CRC (resynchronisation);
- a file that ends inside a record (a killed recording) loses that record.
If the footer and summary are intact (summary CRC checked) their schemas and
channels are used, so messages whose channel was defined in a dropped chunk
are still kept, and their statistics give the exact number of messages the
file held. Every drop is reported as a byte range with its message count.

bag_recovery writes the kept messages as a new, complete bag (bag_writer).
"""

from __future__ import annotations

import logging
import mmap
import zlib
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Message, MessageIndex, Schema, Statistics
from mcap.stream_reader import breakup_chunk

from .bag_metadata import TopicInfo, format_time, parse_offered_qos

log = logging.getLogger("hexapole_bag")

MAGIC = b"\x89MCAP0\r\n"
_KNOWN_OPCODES = {int(o) for o in Opcode}
_FOOTER_BYTES = 9 + 20 + len(MAGIC)


@dataclass
class DroppedRange:
    """Bytes [start, end) of the file that were not used, and the messages they held (None: unknown)."""
    start: int
    end: int
    what: str
    messages: int | None


@dataclass
class ScanResult:
    """What a scan of one .mcap found; `error` is empty when the file is complete and nothing was dropped."""
    path: Path
    size_bytes: int
    topics: dict[str, TopicInfo]
    messages: list[tuple[str, int, bytes]]  # (topic, log time ns, CDR bytes), file order
    stopped_at_byte: int
    error: str = ""
    complete_chunks: int = 0
    dropped: list[DroppedRange] = field(default_factory=list)
    summary: str = "none"  # "intact", "none" (not closed), or what is wrong with it
    expected_messages: int | None = None  # from an intact summary's statistics
    data_crc: str = "not checked"  # "ok", "mismatch", "not stored", "not checked"

    @property
    def dropped_messages(self) -> int | None:
        """Messages lost: exact when every dropped range's count is known, or the summary says how many there were."""
        if self.expected_messages is not None:
            return self.expected_messages - len(self.messages)
        if any(d.messages is None for d in self.dropped):
            return None
        return sum(d.messages for d in self.dropped)

    def describe(self) -> str:
        counts = ", ".join(f"{t} {i.count}" for t, i in sorted(self.topics.items()) if i.count) or "none"
        span = ""
        if self.messages:
            first, last = min(m[1] for m in self.messages), max(m[1] for m in self.messages)
            span = f" from t = {format_time(first)} s to {format_time(last)} s"
        lost = self.dropped_messages
        dropped = ""
        if self.dropped:
            dropped = (f"; dropped {len(self.dropped)} range(s), {lost if lost is not None else 'an unknown number of'} messages: "
                       + "; ".join(f"bytes {d.start}-{d.end} ({d.what}, "
                                   f"{d.messages if d.messages is not None else 'unknown'} messages)" for d in self.dropped))
        return (f"{len(self.messages)} messages in {self.complete_chunks} intact chunks can be read{span} "
                f"(scanned to byte {self.stopped_at_byte} of {self.size_bytes}; summary {self.summary}; "
                f"data CRC {self.data_crc}){dropped}; per topic: {counts}")


def _records(data, start: int, end: int):
    """(offset, opcode, body) of the records in data[start:end]; stops at the first one that does not fit."""
    pos = start
    while pos + 9 <= end:
        opcode = data[pos]
        length = int.from_bytes(data[pos + 1:pos + 9], "little")
        if pos + 9 + length > end:
            return
        yield pos, opcode, data[pos + 9:pos + 9 + length]
        pos += 9 + length


def _read_summary(data, size: int):
    """(schemas, channels, statistics, summary_start, state) from an intact footer and summary, else ({}, {}, None, None, why)."""
    if size < len(MAGIC) * 2 + _FOOTER_BYTES or data[size - len(MAGIC):size] != MAGIC:
        return {}, {}, None, None, "none (the file does not end with the MCAP magic)"
    footer_at = size - _FOOTER_BYTES
    if data[footer_at] != Opcode.FOOTER:
        return {}, {}, None, None, "damaged (no footer record before the closing magic)"
    footer = Footer.read(ReadDataStream(BytesIO(data[footer_at + 9:footer_at + 29])))
    if footer.summary_start == 0:
        return {}, {}, None, None, "none (the footer says the file has no summary)"
    if not len(MAGIC) <= footer.summary_start < footer_at:
        return {}, {}, None, None, f"damaged (summary start {footer.summary_start} outside the file)"
    if footer.summary_crc and zlib.crc32(data[footer.summary_start:footer_at + 9 + 16]) != footer.summary_crc:
        return {}, {}, None, None, "damaged (summary CRC mismatch)"
    schemas, channels, statistics = {}, {}, None
    for _, opcode, body in _records(data, footer.summary_start, footer_at):
        stream = ReadDataStream(BytesIO(body))
        if opcode == Opcode.SCHEMA:
            s = Schema.read(stream)
            schemas[s.id] = s
        elif opcode == Opcode.CHANNEL:
            c = Channel.read(stream)
            channels[c.id] = c
        elif opcode == Opcode.STATISTICS:
            statistics = Statistics.read(stream)
    return schemas, channels, statistics, footer.summary_start, "intact"


def _parse_chunk(body) -> list:
    """The records of a chunk; raises when it is incomplete, does not decompress or fails its CRC."""
    chunk = Chunk.read(ReadDataStream(BytesIO(body)))
    if chunk.compression == "" and len(chunk.data) != chunk.uncompressed_size:
        raise ValueError(f"incomplete chunk ({len(chunk.data)} of {chunk.uncompressed_size} bytes)")
    return breakup_chunk(chunk, validate_crc=True)


def _resync(data, start: int, end: int) -> int | None:
    """The offset of the next chunk record after `start` that parses and matches its CRC, else None."""
    pos = start
    while True:
        pos = data.find(bytes([Opcode.CHUNK]), pos, end)
        if pos < 0:
            return None
        length = int.from_bytes(data[pos + 1:pos + 9], "little")
        if pos + 9 + length <= end:
            try:
                _parse_chunk(data[pos + 9:pos + 9 + length])
                return pos
            except Exception:  # noqa: BLE001 - not a chunk: keep looking
                pass
        pos += 1


def scan(mcap_path: str | Path) -> ScanResult:
    """Scan one .mcap (see module docstring): what is intact, what was dropped, and why."""
    mcap_path = Path(mcap_path)
    size = mcap_path.stat().st_size
    result = ScanResult(mcap_path, size, {}, [], 0)
    if size == 0:
        result.error = "zero-length file"
        return result
    with mcap_path.open("rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
        if data[:len(MAGIC)] != MAGIC:
            result.error = "not an MCAP file (no magic at the start)"
            return result
        try:
            schemas, channels, statistics, summary_start, result.summary = _read_summary(data, size)
        except Exception as error:  # noqa: BLE001 - a damaged summary is only not used
            schemas, channels, statistics, summary_start = {}, {}, None, None
            result.summary = f"damaged ({type(error).__name__}: {error})"
        if statistics is not None:
            result.expected_messages = statistics.message_count
        for channel in channels.values():
            _add_topic(result, channel, schemas)
        _scan_data(data, size, result, schemas, channels, summary_start)
    errors = [d.what for d in result.dropped]
    if result.summary != "intact":
        errors.insert(0, f"summary {result.summary}")
    result.error = "; ".join(errors) if result.dropped or result.summary != "intact" else ""
    return result


def _add_topic(result: ScanResult, channel: Channel, schemas: dict) -> None:
    if channel.topic in result.topics:
        return
    schema = schemas.get(channel.schema_id)
    qos, _ = parse_offered_qos(channel.metadata.get("offered_qos_profiles", ""))
    result.topics[channel.topic] = TopicInfo(channel.topic, schema.name if schema else "", 0, qos,
                                             channel.metadata.get("topic_type_hash", ""),
                                             schema.data.decode(errors="replace") if schema and schema.encoding == "ros2msg" else None)


def _scan_data(data, size: int, result: ScanResult, schemas: dict, channels: dict, summary_start: int | None) -> None:
    end = summary_start if summary_start is not None else size
    has_end_magic = data[size - len(MAGIC):size] == MAGIC
    pos, chunk_number, waiting = len(MAGIC), 0, None  # waiting: the dropped chunk whose message indexes follow
    data_end_at = None

    def take(records) -> None:
        for record in records:
            if isinstance(record, Schema):
                schemas.setdefault(record.id, record)
            elif isinstance(record, Channel):
                channels.setdefault(record.id, record)
                _add_topic(result, record, schemas)
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    raise ValueError(f"message on unknown channel {record.channel_id}")
                result.topics[channel.topic].count += 1
                result.messages.append((channel.topic, record.log_time, bytes(record.data)))

    while pos < end:
        if pos + 9 > end:
            result.dropped.append(DroppedRange(pos, end, "the file ends inside a record header", 0))
            pos = end
            break
        opcode = data[pos]
        length = int.from_bytes(data[pos + 1:pos + 9], "little")
        record_end = pos + 9 + length
        if opcode not in _KNOWN_OPCODES or record_end > end:
            if opcode in _KNOWN_OPCODES and not has_end_magic:  # a killed recording: the last record is incomplete
                what = f"incomplete {Opcode(opcode).name.lower()} record (the file ends early)"
                result.dropped.append(DroppedRange(pos, end, what, None if opcode == Opcode.CHUNK else 0))
                pos = end
                break
            resume = _resync(data, pos + 1, end)
            result.dropped.append(DroppedRange(pos, resume if resume is not None else end,
                                               f"damaged record framing (opcode {opcode:#04x}, length {length})", None))
            waiting = None
            if resume is None:
                pos = end
                break
            pos = resume
            continue
        body = data[pos + 9:record_end]
        if opcode == Opcode.CHUNK:
            try:
                records = _parse_chunk(body)
            except Exception as error:  # noqa: BLE001 - CRCValidationError, ZstdError, struct.error, ...
                waiting = DroppedRange(pos, record_end, f"chunk {chunk_number}: {type(error).__name__}: {error}", 0)
                result.dropped.append(waiting)
            else:
                waiting = None
                try:
                    take(records)
                    result.complete_chunks += 1
                except ValueError as error:
                    result.dropped.append(DroppedRange(pos, record_end, f"chunk {chunk_number}: {error}", None))
            chunk_number += 1
        elif opcode == Opcode.MESSAGE_INDEX:
            if waiting is not None and waiting.messages is not None:
                try:
                    waiting.messages += len(MessageIndex.read(ReadDataStream(BytesIO(body))).records)
                except Exception:  # noqa: BLE001 - a damaged index: the count is unknown
                    waiting.messages = None
        else:
            waiting = None
            try:
                if opcode == Opcode.SCHEMA:
                    take([Schema.read(ReadDataStream(BytesIO(body)))])
                elif opcode == Opcode.CHANNEL:
                    take([Channel.read(ReadDataStream(BytesIO(body)))])
                elif opcode == Opcode.MESSAGE:
                    take([Message.read(ReadDataStream(BytesIO(body)), length)])
                elif opcode == Opcode.DATA_END:
                    data_end_at = pos
                    stored = int.from_bytes(body[:4], "little") if length >= 4 else 0
                    result.data_crc = ("not stored" if stored == 0 else
                                       "ok" if zlib.crc32(data[:pos]) == stored else "mismatch")
                    pos = record_end
                    break
            except Exception as error:  # noqa: BLE001
                result.dropped.append(DroppedRange(pos, record_end, f"{Opcode(opcode).name.lower()} record: {error}",
                                                   1 if opcode == Opcode.MESSAGE else 0))
        pos = record_end
    if data_end_at is None and has_end_magic and summary_start is None and not result.dropped:
        result.dropped.append(DroppedRange(pos, size, "no data end record", 0))
    result.stopped_at_byte = pos if data_end_at is None else size
