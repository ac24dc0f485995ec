"""An `mcap doctor`-like check of .mcap files with the mcap package's own readers (CRCs, ordering, summary)."""

from __future__ import annotations

import zlib
from pathlib import Path

from mcap.reader import make_reader
from mcap.records import Chunk, DataEnd, Footer, Message
from mcap.stream_reader import StreamReader, breakup_chunk


def check_mcap(path: Path) -> dict:
    """Assert that a file is sound; returns {"messages", "chunks", "log_times"}.

    - every chunk's CRC and the data section CRC match (StreamReader with validate_crcs),
    - log times never go backwards in file order (what rosbag2 writes: receive times),
    - the summary CRC in the footer matches, and the summary's statistics equal what the data holds.
    """
    data = Path(path).read_bytes()
    log_times, chunks, data_end = [], 0, None
    with open(path, "rb") as f:
        for record in StreamReader(f, validate_crcs=True, emit_chunks=True).records:
            if isinstance(record, Chunk):
                chunks += 1
                assert record.uncompressed_crc != 0, f"{path}: chunk without CRC"
                log_times += [r.log_time for r in breakup_chunk(record, validate_crc=True) if isinstance(r, Message)]
            elif isinstance(record, Message):
                log_times.append(record.log_time)
            elif isinstance(record, DataEnd):
                data_end = record
            elif isinstance(record, Footer):
                footer = record
    assert data_end is not None and data_end.data_section_crc != 0, f"{path}: no data section CRC"
    assert footer.summary_crc != 0 and zlib.crc32(data[footer.summary_start:len(data) - 8 - 4]) == footer.summary_crc, \
        f"{path}: summary CRC"
    assert all(a <= b for a, b in zip(log_times, log_times[1:])), f"{path}: log times go backwards"
    with open(path, "rb") as f:
        summary = make_reader(f, validate_crcs=True).get_summary()
    assert summary.statistics.message_count == len(log_times) and summary.statistics.chunk_count == chunks
    assert len(summary.chunk_indexes) == chunks
    if log_times:
        assert (summary.statistics.message_start_time, summary.statistics.message_end_time) == (log_times[0], log_times[-1])
    return {"messages": len(log_times), "chunks": chunks, "log_times": log_times}
