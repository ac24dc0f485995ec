"""bag_reader: clear errors for truncated, corrupt and unclosed bags; unknown types skipped with a warning."""

from __future__ import annotations

import logging
import shutil

import pytest
from bag_samples import BEAD, CURRENTS
from rosbags.rosbag2 import StoragePlugin, Writer

from hexapole_bag.bag_reader import BagReadError, decode_messages, open_info, read_messages, recover, scan
from hexapole_bag.bag_writer import BagWriter
from hexapole_bag.qos import make_qos

N = 2000


@pytest.fixture
def bag(tmp_path, types, messages):
    """A closed bag of N bead positions in chunks of about 16 kB."""
    with BagWriter(tmp_path / "bag", types, chunk_bytes=16384) as writer:
        connection = writer.add_topic("/bead", BEAD, [make_qos()])
        for i in range(N):
            writer.write(connection, i * 5_000_000, messages.cdr(messages.bead(i), BEAD))
    return tmp_path / "bag"


def frames(pairs, types):
    return [types.deserialize(d, BEAD).frame_index for *_, d in pairs]


def test_truncated_bag_error_names_the_file_and_what_is_readable(bag, tmp_path, types):
    damaged = tmp_path / "truncated"
    shutil.copytree(bag, damaged)
    mcap = damaged / "bag.mcap"
    with mcap.open("r+b") as f:
        f.truncate(mcap.stat().st_size // 2)
    with pytest.raises(BagReadError) as caught:
        open_info(damaged)
    message = str(caught.value)
    readable = caught.value.scan
    assert str(damaged) in message and "not a readable bag" in message
    assert 0 < len(readable.messages) < N and f"{len(readable.messages)} messages in {readable.complete_chunks} complete chunks" in message
    assert "/bead" in message and "--recover" in message
    assert frames(readable.messages, types) == list(range(len(readable.messages)))  # a prefix, in order, undamaged
    result, summary = recover(damaged, tmp_path / "recovered")
    assert summary.counts == {"/bead": len(result.messages)}
    assert frames(read_messages(tmp_path / "recovered"), types) == list(range(len(result.messages)))


def test_corrupt_bag_error_says_where_reading_stopped(bag, tmp_path):
    damaged = tmp_path / "corrupt"
    shutil.copytree(bag, damaged)
    mcap = damaged / "bag.mcap"
    data = bytearray(mcap.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 200] = b"\xff" * 200  # a chunk (or its index) overwritten
    mcap.write_bytes(bytes(data))
    with pytest.raises(BagReadError) as caught:
        list(read_messages(damaged))
    assert str(damaged) in str(caught.value)
    scanned = caught.value.scan
    assert scanned.error and 0 < len(scanned.messages) < N and scanned.stopped_at_byte <= middle + 200


def test_unclosed_recording_is_named_as_such(bag, tmp_path):
    (bag / "metadata.yaml").unlink()
    with pytest.raises(BagReadError, match="no metadata.yaml: the recording was not closed"):
        open_info(bag)
    assert len(scan(bag / "bag.mcap").messages) == N  # the .mcap itself is complete


def test_not_a_bag(tmp_path):
    with pytest.raises(BagReadError, match="not a bag"):
        open_info(tmp_path)
    (tmp_path / "x.mcap").write_bytes(b"garbage, not mcap")
    with pytest.raises(BagReadError, match="x.mcap"):
        open_info(tmp_path / "x.mcap")
    with pytest.raises(BagReadError, match="no such file"):
        open_info(tmp_path / "missing")


def test_unknown_types_are_skipped_with_a_warning_listing_them(tmp_path, types, messages, caplog):
    with Writer(tmp_path / "bag", version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        known = writer.add_connection("/currents", CURRENTS, typestore=types.store)
        unknown = writer.add_connection("/thing", "fake_msgs/msg/Thing", msgdef="", rihs01="RIHS01_" + "0" * 64)
        other = writer.add_connection("/other", "fake_msgs/msg/Other", msgdef="", rihs01="RIHS01_" + "1" * 64)
        for i in range(5):
            writer.write(known, i, messages.cdr(messages.currents(i), CURRENTS))
            writer.write(unknown, i, b"\x00\x01\x00\x00")
            writer.write(other, i, b"\x00\x01\x00\x00")
    with caplog.at_level(logging.WARNING, logger="hexapole_bag"):
        decoded, skipped = decode_messages(tmp_path / "bag")
        got = list(decoded)
    assert skipped == {"/thing": "fake_msgs/msg/Thing", "/other": "fake_msgs/msg/Other"}
    assert [topic for topic, *_ in got] == ["/currents"] * 5 and got[3][3].measurement_stamp.nanosec == 15_000_000
    warning = " ".join(r.getMessage() for r in caplog.records)
    assert "/thing (fake_msgs/msg/Thing)" in warning and "/other (fake_msgs/msg/Other)" in warning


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
