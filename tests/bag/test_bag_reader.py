"""bag_reader: clear errors for truncated, corrupt and unclosed bags; unknown types skipped with a warning."""

from __future__ import annotations

import shutil

import pytest
from bag_samples import BEAD, write_bead_bag

from hexapole_bag.bag_reader import BagReadError, decode_messages, open_info, read_messages
from hexapole_bag.bag_recovery import recover, scan
from hexapole_bag.bag_writer import BagWriter
from hexapole_bag.qos import make_qos

N = 2000


@pytest.fixture
def bag(tmp_path, messages):
    """A closed bag of N bead positions in chunks of about 16 kB."""
    return write_bead_bag(tmp_path / "bag", messages, N, chunk_bytes=16384)


def frames(pairs, types):
    return [types.deserialize(d, BEAD).frame_index for *_, d in pairs]


def test_truncated_bag_error_names_the_file_and_what_is_readable(bag, tmp_path, types):
    damaged = tmp_path / "truncated"
    shutil.copytree(bag, damaged)
    mcap = damaged / "truncated_0.mcap"
    (damaged / "bag_0.mcap").rename(mcap)
    (damaged / "metadata.yaml").unlink()
    with mcap.open("r+b") as f:
        f.truncate(mcap.stat().st_size // 2)
    with pytest.raises(BagReadError) as caught:
        open_info(damaged)
    message = str(caught.value)
    readable = caught.value.scan
    assert str(mcap) in message and "not a readable MCAP file" in message
    assert 0 < len(readable.messages) < N and f"{len(readable.messages)} messages in {readable.complete_chunks} intact chunks" in message
    assert "/bead" in message and "--recover" in message
    assert frames(readable.messages, types) == list(range(len(readable.messages)))  # a prefix, in order, undamaged
    report, summary = recover(damaged, tmp_path / "recovered")
    assert summary.counts == {"/bead": report.kept} and report.kept == len(readable.messages)
    assert frames(read_messages(tmp_path / "recovered"), types) == list(range(report.kept))


def test_corrupt_bag_error_says_what_was_dropped(bag, tmp_path):
    damaged = tmp_path / "corrupt"
    shutil.copytree(bag, damaged)
    mcap = damaged / "bag_0.mcap"
    data = bytearray(mcap.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 200] = b"\xff" * 200  # a chunk (or its index) overwritten
    mcap.write_bytes(bytes(data))
    with pytest.raises(BagReadError) as caught:
        list(read_messages(damaged))
    assert str(mcap) in str(caught.value) and "read failed after" in str(caught.value)
    scanned = caught.value.scan
    assert scanned.error and 0 < len(scanned.messages) < N and scanned.summary == "intact"
    assert any(d.start <= middle + 200 and d.end >= middle for d in scanned.dropped)
    assert len(scanned.messages) + scanned.dropped_messages == N  # the summary's statistics count what was lost
    assert len(set(frames(scanned.messages, decoder_types()))) == len(scanned.messages)


def decoder_types():
    from bag_samples import make_types
    return make_types()


def test_closed_bag_without_metadata_reads_and_unclosed_one_is_named_as_such(bag, tmp_path, types):
    (bag / "metadata.yaml").unlink()
    assert frames(read_messages(bag), types) == list(range(N))  # the .mcap has its summary: readable without metadata
    mcap = bag / "bag_0.mcap"
    with mcap.open("r+b") as f:
        f.truncate(mcap.stat().st_size - 1000)  # the summary gone: a recording that was killed
    with pytest.raises(BagReadError, match="not a readable MCAP file|not closed"):
        open_info(bag)
    assert len(scan(mcap).messages) == N  # every chunk is before the summary


def test_not_a_bag(tmp_path):
    with pytest.raises(BagReadError, match="not a bag"):
        open_info(tmp_path)
    (tmp_path / "x.mcap").write_bytes(b"garbage, not mcap")
    with pytest.raises(BagReadError, match="x.mcap"):
        open_info(tmp_path / "x.mcap")
    with pytest.raises(BagReadError, match="no such file"):
        open_info(tmp_path / "missing")


def test_a_type_unknown_here_is_decoded_from_the_bag_schema(tmp_path, types, messages):
    """A reader with no hexapole_msgs installed decodes them from the ros2msg schemas in the bag."""
    with BagWriter(tmp_path / "bag", types) as writer:
        connection = writer.add_topic("/bead", BEAD, [make_qos()])
        for i in range(3):
            writer.write(connection, i, messages.cdr(messages.bead(i), BEAD))
    from hexapole_bag.msg_types import MessageTypes
    bare = MessageTypes(prefixes=[])  # the Jazzy store only: no hexapole_msgs
    assert BEAD not in bare.store.fielddefs
    decoded, skipped = decode_messages(tmp_path / "bag", types=bare)
    assert skipped == {} and [m.frame_index for *_, m in decoded] == [0, 1, 2]
