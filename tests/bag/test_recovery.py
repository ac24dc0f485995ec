"""Recovery of damaged bags: CRCs checked, the intact chunks kept, exactly what was dropped reported."""

from __future__ import annotations

import shutil

import pytest
from bag_samples import BEAD, write_bead_bag
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from hexapole_bag.bag_reader import BagReadError, decode_messages, read_messages
from hexapole_bag.bag_recovery import main as reader_main, recover

N = 1500


@pytest.fixture
def bag(tmp_path, messages):
    return write_bead_bag(tmp_path / "bag", messages, N, chunk_bytes=8192, t0_ns=1_000_000_000)


def chunk_contents(mcap):
    """[(start, end, frame indexes)] of every chunk, read with the mcap package alone (independent of the scan)."""
    with open(mcap, "rb") as f:
        indexes = make_reader(f).get_summary().chunk_indexes
        result = []
        for index in indexes:
            f.seek(index.chunk_start_offset)
            chunk = next(iter(StreamReader(f, skip_magic=True, emit_chunks=True).records))
            assert isinstance(chunk, Chunk)
            times = [r.log_time for r in breakup_chunk(chunk) if isinstance(r, Message)]
            result.append((index.chunk_start_offset, index.chunk_start_offset + index.chunk_length,
                           [(t - 1_000_000_000) // 5_000_000 for t in times]))
    return result


def flip(mcap, offsets):
    data = bytearray(mcap.read_bytes())
    for offset in offsets:
        data[offset] ^= 0xFF
    mcap.write_bytes(bytes(data))


def frames(path, types):
    return [types.deserialize(d, BEAD).frame_index for *_, d in read_messages(path)]


@pytest.mark.parametrize("without_summary", [False, True])
def test_flipped_bytes_drop_exactly_the_damaged_chunks(bag, tmp_path, types, without_summary, capsys):
    mcap = bag / "bag_0.mcap"
    chunks = chunk_contents(mcap)
    assert len(chunks) > 10
    damaged = [chunks[3], chunks[len(chunks) // 2]]
    flip(mcap, [start + (end - start) // 2 for start, end, _ in damaged] + [damaged[1][0] + 40])
    if without_summary:  # also killed: no summary, counts come from the message indexes after each chunk
        with mcap.open("r+b") as f:
            f.truncate(chunks[-1][1])
        (bag / "metadata.yaml").unlink()
    lost = {i for *_, indexes in damaged for i in indexes}
    with pytest.raises(BagReadError):
        list(decode_messages(bag, types=types)[0])  # never a SerdeError, never a damaged message
    report, summary = recover(bag, tmp_path / "fixed", types=types)
    scan = report.scans[0]
    assert report.dropped_messages == len(lost) and report.kept == N - len(lost)
    assert [(d.start, d.end, d.messages) for d in scan.dropped] == [(s, e, len(i)) for s, e, i in damaged]
    assert all("CRC" in d.what or "Error" in d.what for d in scan.dropped)
    assert frames(tmp_path / "fixed", types) == [i for i in range(N) if i not in lost]
    assert summary.complete and summary.counts == {"/bead": N - len(lost)}
    # the command line says the same
    assert reader_main(["recover", str(bag), str(tmp_path / "fixed-cli")]) == 0
    out = capsys.readouterr().out
    assert f"kept {N - len(lost)} messages; dropped {len(lost)} messages in 2 byte range(s)" in out
    assert f"bytes {damaged[0][0]}-{damaged[0][1]}" in out


def test_damaged_record_length_resynchronises_at_the_next_intact_chunk(bag, tmp_path, types):
    mcap = bag / "bag_0.mcap"
    chunks = chunk_contents(mcap)
    start, end, indexes = chunks[5]
    data = bytearray(mcap.read_bytes())
    data[start + 1:start + 9] = (2**40).to_bytes(8, "little")  # the chunk's length field destroyed
    mcap.write_bytes(bytes(data))
    report, _ = recover(bag, tmp_path / "fixed", types=types)
    scan = report.scans[0]
    assert scan.summary == "intact" and report.dropped_messages == len(indexes)  # exact: the summary's statistics
    assert scan.dropped[0].start == start and scan.dropped[0].end == chunks[6][0]
    assert frames(tmp_path / "fixed", types) == [i for i in range(N) if i not in set(indexes)]


def test_intact_bag_recovers_whole(bag, tmp_path, types):
    report, summary = recover(bag, tmp_path / "copy", types=types)
    assert report.dropped_messages == 0 and report.scans[0].error == "" and report.kept == N
    shutil.rmtree(tmp_path / "copy")
