"""bag_reader on bags in rosbag2's own layouts: metadata v4-v9, MCAP and sqlite3, split, zstd, QoS quirks, bad input.

Every bag is written here (rosbag2_layouts), and read back message for
message: the same (topic, type, timestamp, bytes) in time order.
"""

from __future__ import annotations

import logging

import pytest
import zstandard
from bag_samples import BEAD, CLOCK, CURRENTS
from rosbag2_layouts import ZERO, Topic, compress_file, metadata_yaml, qos, write_db3, write_mcap
from rosbags.interfaces import QosDurability, QosReliability

from hexapole_bag.bag_reader import BagReadError, decode_messages, format_info, open_info, read_messages

T0 = 1_600_000_000_000_000_000


@pytest.fixture(scope="module")
def sample(types, messages):
    """Topics (with definitions and hashes from the type store) and 3 x 40 messages, interleaved in time."""
    topics = []
    for name, msgtype in (("/bead", BEAD), ("/currents", CURRENTS), ("/clock", CLOCK)):
        definition, digest = types.definition(msgtype)
        topics.append(Topic(name, msgtype, definition, [qos()], type_hash=digest))
    topics[2].metadata_qos = [qos(QosReliability.BEST_EFFORT)]
    build = {"/bead": lambda i: messages.cdr(messages.bead(i), BEAD),
             "/currents": lambda i: messages.cdr(messages.currents(i), CURRENTS),
             "/clock": lambda i: messages.cdr(messages.Clock(clock=messages.time(T0 + i)), CLOCK)}
    written = [(t.name, T0 + i * 1_000_000 + k, build[t.name](i)) for i in range(40) for k, t in enumerate(topics)]
    return topics, written


def expected(topics, written):
    types = {t.name: t.msgtype for t in topics}
    return [(topic, types[topic], ts, data) for topic, ts, data in sorted(written, key=lambda m: m[1])]


def split(written, parts):
    size = -(-len(written) // parts)
    return [written[i:i + size] for i in range(0, len(written), size)]


@pytest.mark.parametrize("version", [4, 5, 6, 7, 8, 9])
@pytest.mark.parametrize("compression", ["", "zstd"])
def test_mcap_bags_of_every_metadata_version_read_message_for_message(tmp_path, sample, version, compression):
    topics, written = sample
    bag = tmp_path / "old"
    bag.mkdir()
    files = [(f"old_{i}.mcap", part) for i, part in enumerate(split(written, 3))]
    # The quirks: metadata QoS with deadline 0/0, channels with the old infinite (or no QoS at all).
    meta_topics = [Topic(t.name, t.msgtype, t.definition, [qos(t.metadata_qos[0].reliability, infinite=ZERO)], type_hash=t.type_hash)
                   for t in topics]
    channel_topics = [Topic(t.name, t.msgtype, t.definition, t.metadata_qos, None if t.name != "/clock" else "", t.type_hash)
                      for t in topics]
    for name, part in files:
        write_mcap(bag / name, channel_topics, part, compression=compression, jazzy_metadata=version >= 9)
    (bag / "metadata.yaml").write_text(metadata_yaml(version, "mcap", files, meta_topics))
    assert list(read_messages(bag)) == expected(topics, written)
    info = open_info(bag)
    assert info.metadata_version == version and info.message_count == len(written) and len(info.files) == 3
    assert {t: i.count for t, i in info.topics.items()} == {"/bead": 40, "/currents": 40, "/clock": 40}
    assert info.topics["/clock"].offered_qos[0].reliability == QosReliability.BEST_EFFORT  # from metadata.yaml
    assert (info.start_ns, info.end_ns) == (written[0][1], written[-1][1])
    assert not info.warnings


def test_split_bag_without_metadata_reads_every_file_in_index_order(tmp_path, sample):
    topics, written = sample
    bag = tmp_path / "nometa"
    bag.mkdir()
    parts = split(written, 11)  # _10 must come after _9, not after _1
    for i, part in enumerate(parts):
        write_mcap(bag / f"nometa_{i}.mcap", topics, part)
    assert list(read_messages(bag)) == expected(topics, written)
    info = open_info(bag)
    assert [f.name for f in info.files] == [f"nometa_{i}.mcap" for i in range(11)]
    assert info.metadata_version is None and "no metadata.yaml" in info.warnings[0]
    assert info.topics["/clock"].offered_qos[0].reliability == QosReliability.BEST_EFFORT  # from the channels


@pytest.mark.parametrize("schema_version", [2, 3, 4])
def test_sqlite3_bags_read_message_for_message(tmp_path, sample, schema_version, types):
    topics, written = sample
    bag = tmp_path / "db"
    bag.mkdir()
    files = [(f"db_{i}.db3", part) for i, part in enumerate(split(written, 2))]
    for name, part in files:
        write_db3(bag / name, schema_version, topics, list(reversed(part)))  # rows not in time order
    (bag / "metadata.yaml").write_text(metadata_yaml(4 if schema_version < 4 else 9, "sqlite3", files, topics))
    assert list(read_messages(bag)) == expected(topics, written)
    assert open_info(bag).storage_id == "sqlite3"
    decoded, skipped = decode_messages(bag, ["/bead"], types=types)
    assert skipped == {} and [m.frame_index for *_, m in decoded] == list(range(40))


def test_file_and_message_compression(tmp_path, sample):
    topics, written = sample
    for mode in ("file", "message"):
        bag = tmp_path / mode
        bag.mkdir()
        stored = written if mode == "file" else [(t, ts, zstandard.ZstdCompressor().compress(d)) for t, ts, d in written]
        write_mcap(bag / f"{mode}_0.mcap", topics, stored)
        names = [(f"{mode}_0.mcap", written)]
        if mode == "file":
            names = [(compress_file(bag / f"{mode}_0.mcap").name, written)]
        (bag / "metadata.yaml").write_text(metadata_yaml(5, "mcap", names, topics, compression_mode=mode))
        assert list(read_messages(bag)) == expected(topics, written), mode
        assert open_info(bag).compression == f"zstd {mode}"


def test_qos_differences_are_notes_not_a_reason_to_read_nothing(tmp_path, sample):
    topics, written = sample
    bag = tmp_path / "qos"
    bag.mkdir()
    channel = [Topic(t.name, t.msgtype, t.definition, [qos(QosReliability.BEST_EFFORT, QosDurability.TRANSIENT_LOCAL)],
                     type_hash=t.type_hash) for t in topics]
    channel[1].channel_qos = "- this: is\n  not: [qos"  # unparseable
    write_mcap(bag / "qos_0.mcap", channel, written)
    (bag / "metadata.yaml").write_text(metadata_yaml(8, "mcap", [("qos_0.mcap", written)], topics))
    assert list(read_messages(bag)) == expected(topics, written)
    info = open_info(bag)
    assert any("QoS differs" in n for n in info.topics["/bead"].notes)
    assert any("unreadable" in n for n in info.topics["/currents"].notes)
    assert info.topics["/bead"].offered_qos[0].reliability == QosReliability.RELIABLE  # metadata.yaml's
    assert "note: QoS differs" in format_info(info)


def test_empty_definition_decodes_and_unknown_schema_is_skipped(tmp_path, types, caplog):
    from mcap.writer import Writer
    path = tmp_path / "foreign.mcap"
    with path.open("wb") as stream:
        writer = Writer(stream)
        writer.start(profile="ros2")
        empty = writer.register_channel("/empty", "cdr", writer.register_schema("fake_msgs/msg/Nothing", "ros2msg", b""))
        unknown = writer.register_channel("/unknown", "cdr", writer.register_schema("fake_msgs/msg/Thing", "", b""))
        for i in range(4):
            writer.add_message(empty, i, b"\x00\x01\x00\x00\x00", i)
            writer.add_message(unknown, i, b"\x00\x01\x00\x00\x07", i)
        writer.finish()
    with caplog.at_level(logging.WARNING, logger="hexapole_bag"):
        decoded, skipped = decode_messages(path, types=types)
        got = list(decoded)
    assert skipped == {"/unknown": "fake_msgs/msg/Thing"} and [t for t, *_ in got] == ["/empty"] * 4
    assert str(path) in caplog.text and "/unknown (fake_msgs/msg/Thing)" in caplog.text


def _bag(tmp_path, sample, name="bad"):
    topics, written = sample
    bag = tmp_path / name
    bag.mkdir()
    write_mcap(bag / f"{name}_0.mcap", topics, written)
    (bag / "metadata.yaml").write_text(metadata_yaml(9, "mcap", [(f"{name}_0.mcap", written)], topics))
    return bag


@pytest.mark.parametrize("damage, match", [
    (lambda bag: (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed"), "metadata.yaml: not valid YAML"),
    (lambda bag: (bag / "metadata.yaml").write_text("just: text\n"), "metadata.yaml: no rosbag2_bagfile_information"),
    (lambda bag: (bag / "metadata.yaml").write_text((bag / "metadata.yaml").read_text().replace("bad_0.mcap", "gone_0.mcap")),
     "names 1 missing file.*gone_0.mcap"),
    (lambda bag: (bag / "metadata.yaml").write_text((bag / "metadata.yaml").read_text().replace(
        "storage_identifier: mcap", "storage_identifier: rosbag_v1")), "unknown storage_identifier 'rosbag_v1'"),
    (lambda bag: (bag / "bad_0.mcap").write_bytes(b""), "bad_0.mcap: zero-length file"),
    (lambda bag: (bag / "bad_0.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 50), "bad_0.mcap: not a readable MCAP file"),
])
def test_bad_input_is_a_clear_error_naming_the_file(tmp_path, sample, damage, match):
    bag = _bag(tmp_path, sample)
    damage(bag)
    with pytest.raises(BagReadError, match=match):
        open_info(bag)
    with pytest.raises(BagReadError, match=match):
        list(read_messages(bag))


def test_zero_length_file_without_metadata(tmp_path):
    (tmp_path / "empty_0.mcap").write_bytes(b"")
    with pytest.raises(BagReadError, match="empty_0.mcap: zero-length file"):
        open_info(tmp_path)
