"""BagWriter: a rosbag2 Jazzy bag (MCAP, metadata version 9) that rosbags and the mcap reader read back.

Also the limits: a size limit and a free-space reserve stop cleanly, a write
error (ENOSPC) rolls the file back to its last complete chunk, a killed
writer leaves every complete chunk readable.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader
from rosbags.typesys import get_types_from_msg

from hexapole_bag.bag_reader import open_info
from hexapole_bag.bag_recovery import recover, scan
from hexapole_bag.bag_writer import BagWriter, DiskFull, SizeLimitReached, UnknownType
from hexapole_bag.msg_types import find_msg_file
from hexapole_bag.qos import make_qos
from rosbags.interfaces import QosDurability, QosReliability

from bag_samples import BEAD, CLOCK, CURRENTS, IMAGE
from mcap_checks import check_mcap

REPO = Path(__file__).resolve().parents[2]

# What rosbag2 Jazzy's metadata.yaml holds (rosbag2_storage yaml.hpp, version 9: QoS profiles as YAML lists
# with enum names, ros2/rosbag2 PR 1476).
JAZZY_KEYS = {"version", "storage_identifier", "duration", "starting_time", "message_count", "topics_with_message_count",
              "compression_format", "compression_mode", "relative_file_paths", "files", "custom_data", "ros_distro"}
TOPIC_KEYS = {"name", "type", "serialization_format", "offered_qos_profiles", "type_description_hash"}
QOS_KEYS = {"history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
            "liveliness_lease_duration", "avoid_ros_namespace_conventions"}
FILE_KEYS = {"path", "starting_time", "duration", "message_count"}


def write_sample_bag(path: Path, types, messages, n: int = 300, **options) -> dict:
    """Bead positions, currents, clock and images; returns {topic: [(timestamp, msgtype, cdr)]} as written."""
    written: dict[str, list] = {}
    offered = {"/bead": [make_qos(depth=1000)], "/currents": [make_qos(), make_qos()],
               "/clock": [make_qos()], "/image": [make_qos(QosReliability.BEST_EFFORT)]}
    with BagWriter(path, types, **options) as writer:
        connections = {"/bead": writer.add_topic("/bead", BEAD, offered["/bead"]),
                       "/currents": writer.add_topic("/currents", CURRENTS, offered["/currents"]),
                       "/clock": writer.add_topic("/clock", CLOCK, offered["/clock"]),
                       "/image": writer.add_topic("/image", IMAGE, offered["/image"])}
        for i in range(n):
            t = 1_700_000_000_000_000_000 + i * 5_000_000
            batch = [("/clock", CLOCK, messages.Clock(clock=messages.time(t))), ("/bead", BEAD, messages.bead(i)),
                     ("/currents", CURRENTS, messages.currents(i))]
            if i % 3 == 0:
                batch.append(("/image", IMAGE, messages.image(i)))
            for k, (topic, msgtype, message) in enumerate(batch):
                data = messages.cdr(message, msgtype)
                writer.write(connections[topic], t + k * 1000, data)
                written.setdefault(topic, []).append((t + k * 1000, msgtype, data))
    return written


def test_round_trip_with_rosbags(tmp_path, types, messages):
    written = write_sample_bag(tmp_path / "bag", types, messages)
    with Reader(tmp_path / "bag") as reader:
        assert {c.topic: (c.msgtype, c.msgcount) for c in reader.connections} == {
            t: (w[0][1], len(w)) for t, w in written.items()}
        got: dict[str, list] = {}
        for connection, timestamp, data in reader.messages():
            got.setdefault(connection.topic, []).append((timestamp, connection.msgtype, bytes(data)))
        all_times = [t for w in written.values() for t, _, _ in w]
        assert reader.start_time == min(all_times) and reader.end_time == max(all_times) + 1
    assert got == written  # types, counts, timestamps and bytes
    decoded = [types.deserialize(d, BEAD) for _, _, d in got["/bead"]]
    assert [m.frame_index for m in decoded] == list(range(300))
    assert decoded[17].position.y == -34e-9 and decoded[17].header.frame_id == "hexapole_measurement"
    currents = types.deserialize(got["/currents"][9][2], CURRENTS)
    np.testing.assert_array_equal(currents.currents_a, np.arange(6) * 0.01 * 9)
    image = types.deserialize(got["/image"][2][2], IMAGE)
    assert (image.width, image.height, image.encoding, int(image.data[5])) == (32, 24, "mono8", 11)


def test_mcap_reader_finds_ros2msg_schemas_and_cdr(tmp_path, types, messages):
    write_sample_bag(tmp_path / "bag", types, messages, n=30)
    with open(tmp_path / "bag" / "bag_0.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {BEAD, CURRENTS, CLOCK, IMAGE}
        assert all(s.encoding == "ros2msg" for s in schemas.values())
        assert {c.topic: c.message_encoding for c in summary.channels.values()} == dict.fromkeys(
            ["/bead", "/currents", "/clock", "/image"], "cdr")
        assert summary.statistics.message_count == 30 * 3 + 10
        assert [m.name for m in reader.iter_metadata()] == ["rosbag2"]
        qos = yaml.safe_load(next(c for c in summary.channels.values() if c.topic == "/image").metadata["offered_qos_profiles"])
        assert qos[0]["reliability"] == "best_effort"
    # The hexapole definition in the schema is the installed .msg (same fields, constants and nested types).
    installed = get_types_from_msg(find_msg_file(BEAD, types.prefixes).read_text(), BEAD)[BEAD]
    from_bag = get_types_from_msg(schemas[BEAD].data.decode(), BEAD)
    assert from_bag[BEAD] == installed
    assert {"std_msgs/msg/Header", "geometry_msgs/msg/Point", "builtin_interfaces/msg/Time"} <= set(from_bag)


def test_metadata_has_the_fields_rosbag2_jazzy_writes(tmp_path, types, messages):
    written = write_sample_bag(tmp_path / "bag", types, messages, n=20)
    info = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert set(info) == JAZZY_KEYS
    assert (info["version"], info["storage_identifier"], info["ros_distro"]) == (9, "mcap", "jazzy")
    assert info["relative_file_paths"] == ["bag_0.mcap"] and (tmp_path / "bag" / "bag_0.mcap").exists()
    assert (info["compression_format"], info["compression_mode"]) == ("", "")
    times = sorted(t for w in written.values() for t, _, _ in w)
    assert info["starting_time"]["nanoseconds_since_epoch"] == times[0]
    assert info["duration"]["nanoseconds"] == times[-1] - times[0]
    assert info["message_count"] == len(times)
    assert set(info["files"][0]) == FILE_KEYS and info["files"][0]["message_count"] == len(times)
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert {n: t["message_count"] for n, t in topics.items()} == {n: len(w) for n, w in written.items()}
    for entry in topics.values():
        meta = entry["topic_metadata"]
        assert set(meta) == TOPIC_KEYS and meta["serialization_format"] == "cdr"
        assert isinstance(meta["offered_qos_profiles"], list) and all(set(q) == QOS_KEYS for q in meta["offered_qos_profiles"])
    assert len(topics["/currents"]["topic_metadata"]["offered_qos_profiles"]) == 2
    bead_qos = topics["/bead"]["topic_metadata"]["offered_qos_profiles"][0]
    assert {k: bead_qos[k] for k in ("history", "depth", "reliability", "durability", "deadline")} == {
        "history": "keep_last", "depth": 1000, "reliability": "reliable", "durability": "volatile",
        "deadline": {"sec": 9223372036, "nsec": 854775807}}
    # RIHS01 hashes equal the ones rosidl generated for the installed interfaces
    for topic, msgtype in (("/bead", BEAD), ("/image", IMAGE)):
        generated = json.loads(find_msg_file(msgtype, types.prefixes).with_suffix(".json").read_text())
        expected = next(h["hash_string"] for h in generated["type_hashes"] if h["type_name"] == msgtype)
        assert topics[topic]["topic_metadata"]["type_description_hash"] == expected


def test_unknown_type_is_refused(tmp_path, types):
    with BagWriter(tmp_path / "bag", types) as writer:
        with pytest.raises(UnknownType):
            writer.add_topic("/thing", "no_such_msgs/msg/Thing")
    assert open_info(tmp_path / "bag").topics == {}


def test_size_limit_stops_cleanly_and_the_bag_stays_readable(tmp_path, types, messages):
    limit = 60_000
    writer = BagWriter(tmp_path / "bag", types, max_bytes=limit, chunk_bytes=8192).open()
    connection = writer.add_topic("/bead", BEAD, [make_qos()])
    written = 0
    with pytest.raises(SizeLimitReached):
        for i in range(100_000):
            writer.write(connection, i * 5_000_000, messages.cdr(messages.bead(i), BEAD))
            written += 1
    summary = writer.close()
    size = (tmp_path / "bag" / "bag_0.mcap").stat().st_size
    message_bytes = len(messages.cdr(messages.bead(0), BEAD))
    # Never above the limit; and not stopped early: the size estimate is an upper bound a few kB above the truth.
    assert size <= limit and size > limit - 8192 - 30 * message_bytes
    assert summary.counts == {"/bead": written} and "size limit" in summary.stop_reason
    info = open_info(tmp_path / "bag")
    assert info.topics["/bead"].count == written and "size limit" in info.custom_data["hexapole.stop_reason"]


class QuotaFile:
    """A file that fails with ENOSPC once `quota` bytes would be exceeded, like a full disk."""

    def __init__(self, inner, quota: int) -> None:
        self.inner, self.quota = inner, quota

    def write(self, data) -> int:
        if self.inner.tell() + len(data) > self.quota:
            room = max(0, self.quota - self.inner.tell())
            self.inner.write(bytes(data)[:room])  # a partial write, as a full disk gives
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self.inner.write(data)

    def flush(self) -> None:
        self.inner.flush()

    def close(self) -> None:
        self.inner.close()

    def tell(self) -> int:
        return self.inner.tell()

    @property
    def closed(self) -> bool:
        return self.inner.closed


def test_disk_full_rolls_back_to_the_last_chunk_and_closes(tmp_path, types, messages):
    writer = BagWriter(tmp_path / "bag", types, chunk_bytes=16384,
                       open_stream=lambda path: QuotaFile(open(path, "wb"), quota=100_000)).open()
    connection = writer.add_topic("/bead", BEAD, [make_qos()])
    committed = 0
    with pytest.raises(DiskFull):
        for i in range(10_000):
            committed = writer.committed_messages()
            writer.write(connection, i * 5_000_000, messages.cdr(messages.bead(i), BEAD))
    summary = writer.close()  # the rolled-back file has room for the summary again
    assert summary.complete and summary.failure is not None and summary.failure.lost_messages > 0
    assert summary.counts == {"/bead": committed} and committed > 100
    frames = [types.deserialize(d, BEAD).frame_index for _, _, _, d in _read(tmp_path / "bag")]
    assert frames == list(range(committed))  # every message up to the last complete chunk, nothing after
    assert "cut back to its last complete chunk" in open_info(tmp_path / "bag").custom_data["hexapole.stop_reason"]
    assert scan(tmp_path / "bag" / "bag_0.mcap").error == ""  # no partial chunk left behind the footer
    assert not list((tmp_path / "bag").glob("*.partial"))


def test_free_space_reserve_stops_before_the_disk_is_full(tmp_path, types, messages):
    free = [10_000_000]
    clock = [0.0]
    writer = BagWriter(tmp_path / "bag", types, min_free_bytes=1_000_000, free_bytes=lambda _: free[0],
                       clock=lambda: clock[0]).open()
    connection = writer.add_topic("/bead", BEAD, [make_qos()])
    for i in range(10):
        writer.write(connection, i, messages.cdr(messages.bead(i), BEAD))
    free[0] = 999_999
    clock[0] = 0.4  # checked every 0.5 s only
    writer.write(connection, 10, messages.cdr(messages.bead(10), BEAD))
    clock[0] = 0.6
    with pytest.raises(DiskFull, match="below the reserve"):
        writer.write(connection, 11, messages.cdr(messages.bead(11), BEAD))
    assert writer.close().counts == {"/bead": 11}
    assert open_info(tmp_path / "bag").message_count == 11


KILLED_WRITER = textwrap.dedent("""
    import sys, time
    from hexapole_bag.bag_writer import BagWriter
    from hexapole_bag.qos import make_qos
    sys.path.insert(0, {tests!r})
    from bag_samples import BEAD, Messages, make_types
    messages = Messages(make_types())
    writer = BagWriter({path!r}, messages.types, chunk_interval_s=0.02).open()
    connection = writer.add_topic("/bead", BEAD, [make_qos()])
    for i in range(600):
        writer.write(connection, i * 5_000_000, messages.cdr(messages.bead(i), BEAD))
        if i % 20 == 0:
            time.sleep(0.03)  # chunks close on age; small ones (2.5 kB) that only a flush gets out of Python's buffer
    print(writer.committed_messages(), flush=True)
    time.sleep(60)  # killed here, with a chunk pending
""")


def test_a_killed_recording_keeps_every_complete_chunk(tmp_path):
    script = KILLED_WRITER.format(tests=str(Path(__file__).parent), path=str(tmp_path / "bag"))
    process = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        committed = int(process.stdout.readline())
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=10)
    assert 0 < committed < 600
    assert not (tmp_path / "bag" / "metadata.yaml").exists()
    report, summary = recover(tmp_path / "bag", tmp_path / "recovered")
    assert report.scans[0].error and report.kept == committed
    assert summary.counts == {"/bead": committed}
    info = open_info(tmp_path / "recovered")
    assert info.message_count == committed and info.topics["/bead"].offered_qos[0].durability == QosDurability.VOLATILE
    assert [t for _, _, t, _ in _read(tmp_path / "recovered")] == [i * 5_000_000 for i in range(committed)]


def _read(path):
    from hexapole_bag.bag_reader import read_messages
    return list(read_messages(path))


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_split_files_pass_the_mcap_checks_and_read_back_message_for_message(tmp_path, types, messages, compression):
    written = write_sample_bag(tmp_path / "bag", types, messages, n=600, chunk_bytes=8192, max_file_bytes=120_000,
                               compression=compression)
    files = sorted((tmp_path / "bag").glob("*.mcap"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
    assert len(files) >= 2 and [f.name for f in files] == [f"bag_{i}.mcap" for i in range(len(files))]
    info = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["relative_file_paths"] == [f.name for f in files]
    assert [f["message_count"] for f in info["files"]] == [check_mcap(f)["messages"] for f in files]
    assert all(f.stat().st_size <= 120_000 for f in files)
    hashes = {t["topic_metadata"]["name"]: t["topic_metadata"]["type_description_hash"] for t in info["topics_with_message_count"]}
    for f in files:
        with open(f, "rb") as stream:
            reader = make_reader(stream)
            summary = reader.get_summary()
            assert {c.topic: c.metadata["topic_type_hash"] for c in summary.channels.values()} == hashes
            assert {i.compression for i in summary.chunk_indexes} == {"" if compression == "none" else "zstd"}
            metadata = next(reader.iter_metadata())
            assert metadata.name == "rosbag2" and "serialized_metadata" in metadata.metadata
    got = {}
    for topic, msgtype, timestamp, data in _read(tmp_path / "bag"):
        got.setdefault(topic, []).append((timestamp, msgtype, data))
    assert got == written


def test_split_by_duration(tmp_path, types, messages):
    write_sample_bag(tmp_path / "bag", types, messages, n=400, max_file_duration_s=0.5)  # 400 x 5 ms = 2 s
    info = open_info(tmp_path / "bag")
    assert len(info.files) == 4 and info.message_count == 400 * 3 + 134
    for f in info.files:
        times = check_mcap(f)["log_times"]
        assert times[-1] - times[0] <= 0.5e9


def test_log_time_is_monotonic_per_file_and_the_stamp_stays_in_publish_time(tmp_path, types, messages):
    stamps = [100, 300, 200, 400, 250, 500]  # receive times of two DDS readers, interleaved by the executor
    with BagWriter(tmp_path / "bag", types) as writer:
        connection = writer.add_topic("/bead", BEAD, [make_qos()])
        for i, t in enumerate(stamps):
            writer.write(connection, t, messages.cdr(messages.bead(i), BEAD))
    with open(tmp_path / "bag" / "bag_0.mcap", "rb") as f:
        pairs = [(m.log_time, m.publish_time) for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert pairs == [(100, 100), (300, 300), (300, 200), (400, 400), (400, 250), (500, 500)]
    assert check_mcap(tmp_path / "bag" / "bag_0.mcap")["messages"] == 6
