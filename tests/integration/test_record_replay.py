"""Record a lock-step closed-loop run with scripts/record's node, read it back, replay it at rate 1 and 2.

The recorder runs as its own process, next to a probe that sees the same
topics. The controller and coil output start first and the simulator only
once the recorder has subscribed to their topics (it subscribes when it
discovers a publisher); the simulator then waits for the recorder and the
probe itself (min_position_subscribers 4: controller, coil output, probe,
recorder; min_applied_subscribers 3: simulator, probe, recorder), so neither
misses a frame.

Replay timing, what is checked and why (receipt times at a probe, against
the recorded timestamps divided by the rate):
- the overall rate, as the median over i of the slope between message i and
  message i + n/2, equals 1/rate within 1 %: a stall moves a few of those
  slopes, not their median; a player that ignores the rate is off by 100 %;
- the median |interval error| is at most 1.5 ms, and at least 75 % of the
  intervals are within 5 ms. Python's sleep wakes 0.1 ms late and DDS adds
  0.1-0.3 ms, so an idle machine gives medians of 0.05-0.2 ms. This shared
  2-core machine also stalls a process for 10-150 ms now and then under load
  (docs/benchmarks.md); a stall of S ms spoils about S / 2.3 ms of the 2.3 ms
  intervals of a lock-step recording plus the catch-up burst after it, so
  two 100 ms stalls in the 1.1 s replay cost about 20 % of the intervals.
  Measured: medians up to 0.94 ms at load 5, and 82.5-99.5 % of the
  intervals within 5 ms, the lowest with the whole test suite and other jobs
  running. A player that ignores the timing fails the rate check, one that
  sleeps in coarse steps the median.
"""

from __future__ import annotations

import json
import os
import signal
import re
import subprocess
import threading
import time
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from rclpy.duration import Duration
from hexapole_msgs.msg import BeadPosition, CoilCurrents, ControllerStatus
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader
from rosbags.typesys import get_types_from_msg
from rosgraph_msgs.msg import Clock

from hexapole_bag.bag_reader import open_info, read_messages
from hexapole_bag.bag_writer import BagWriter
from hexapole_bag.msg_types import MessageTypes, find_msg_file
from hexapole_bag.qos import make_qos
from hexapole_common.parameters_file import write_with_overrides
from hexapole_common.ros_conventions import (
    CONTROL_QOS, TOPIC_APPLIED, TOPIC_BEAD_POSITION, TOPIC_COMMAND, TOPIC_CONTROLLER_STATUS, msg_to_time, point_to_array,
)
from hexapole_bringup.graph import COIL_OUTPUT, CONTROLLER, SIMULATOR, Graph, graph_params_file
from hexapole_bringup.topic_collector import TopicCollector

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests" / "bag"))
from mcap_checks import check_mcap  # noqa: E402
TICKS = 400
TYPES = {TOPIC_BEAD_POSITION: BeadPosition, TOPIC_APPLIED: CoilCurrents, TOPIC_COMMAND: CoilCurrents,
         TOPIC_CONTROLLER_STATUS: ControllerStatus, "/clock": Clock}
SIZE_LIMIT = 40_000


@dataclass
class Run:
    bag: Path
    received: dict[str, list]  # probe: messages per topic
    received_at: dict[str, list]  # probe: time.time() of receipt
    type_hashes: dict[str, str]  # as ROS reports them for the publishers
    exit_code: int
    window: tuple[float, float]  # wall time from before the recorder started to after it stopped


def _subscribed(probe: TopicCollector, node_name: str, topic: str) -> bool:
    return any(info.node_name == node_name for info in probe.node.get_subscriptions_info_by_topic(topic))


def recorder(bag: Path, log: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "hexapole_bag.recorder_node", "-o", str(bag), *args],
                            stdout=open(log, "w"), stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Run:
    import time
    work = tmp_path_factory.mktemp("record")
    params = write_with_overrides(graph_params_file(), {SIMULATOR: {
        "seed": 11, "max_ticks": TICKS, "min_position_subscribers": 4, "min_applied_subscribers": 3}}, work / "graph.yaml")
    rclpy.init()
    probe = TopicCollector("record_probe")
    received = {topic: probe.collect(cls, topic, CONTROL_QOS) for topic, cls in TYPES.items()}
    started = time.time()
    main = recorder(work / "bag", work / "recorder.log", "--chunk-interval", "0.2")
    # Controller and coil output first; the simulator only once the recorder has subscribed to their topics (it
    # subscribes on discovering a publisher, which can take up to ~3 s): the simulator waits for its own readers.
    loop = Graph(params, work / "logs", nodes=(CONTROLLER, COIL_OUTPUT))
    simulator = Graph(params, work / "logs", nodes=(SIMULATOR,))
    loop.start()
    try:
        probe.wait_for(lambda: all(_subscribed(probe, "hexapole_recorder", t) for t in (TOPIC_COMMAND, TOPIC_CONTROLLER_STATUS, TOPIC_APPLIED)),
                       30, "the recorder subscribed to the controller's and the coil output's topics")
        # and this probe matched with their publishers (discovery of a reader is not yet its match with the writer:
        # on a loaded machine the first second of applied currents was lost to the probe)
        probe.wait_for(lambda: all(probe.matched_publishers(t) >= 1 for t in (TOPIC_COMMAND, TOPIC_CONTROLLER_STATUS, TOPIC_APPLIED)),
                       30, "the probe matched with the controller's and the coil output's publishers")
        simulator.start()
        try:
            probe.wait_for(lambda: all(len(received[t]) >= TICKS for t in TYPES) and len(received["/clock"]) > TICKS, 120,
                           f"{TICKS} messages on every recorded topic at the probe")
        except AssertionError as error:
            logs = "\n".join(f"--- {p.name}\n{p.read_text()[-1500:]}" for p in sorted(work.glob("**/*.log")))
            raise AssertionError(f"{error}; probe counts {({t: len(v) for t, v in received.items()})}\n{logs}") from None
        hashes = {t: str(probe.node.get_publishers_info_by_topic(t)[0].topic_type_hash) for t in TYPES}
        main.send_signal(signal.SIGINT)
        code = main.wait(timeout=30)
    finally:
        simulator.stop()
        loop.stop()
        if main.poll() is None:
            main.kill()
        probe.close()
        rclpy.try_shutdown()
    # The coil output's final message (zero currents, "shutdown (SIGINT): ..."), sent when the graph stops after the
    # recorder did, may reach this probe; it cannot be in the bag.
    kept = {t: [(m, at) for m, at in zip(v, probe.receive_times[t])
                if not (t == TOPIC_APPLIED and m.safe_state and m.reason.startswith("shutdown ("))] for t, v in received.items()}
    return Run(work / "bag", {t: [m for m, _ in v] for t, v in kept.items()}, {t: [at for _, at in v] for t, v in kept.items()},
               hashes, code, (started, time.time()))


def test_recorded_run_reads_back_with_rosbags(run):
    assert run.exit_code == 0
    types = MessageTypes()
    with Reader(run.bag) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {t: f"{c.__module__.split('.')[0]}/msg/{c.__name__}"
                                                                       for t, c in TYPES.items()}
        bag: dict[str, list] = {}
        for connection, timestamp, data in reader.messages():
            bag.setdefault(connection.topic, []).append((timestamp, types.deserialize(data, connection.msgtype)))
        assert {c.topic: c.msgcount for c in reader.connections} == {t: len(v) for t, v in bag.items()}
    # The coil output publishes its safe state once at start-up, before the recorder has discovered it (a
    # recorder subscribes when it sees a publisher, as ros2 bag record does); the probe, subscribed before the
    # graph started, has it. Everything of the loop itself is in the bag:
    startup = [m for m in run.received[TOPIC_APPLIED] if m.measurement_stamp.sec == 0 and m.measurement_stamp.nanosec == 0]
    assert len(startup) <= 1
    run.received[TOPIC_APPLIED] = [m for m in run.received[TOPIC_APPLIED] if m not in startup]
    bag[TOPIC_APPLIED] = [(t, m) for t, m in bag[TOPIC_APPLIED] if (m.measurement_stamp.sec, m.measurement_stamp.nanosec) != (0, 0)]
    assert {t: len(v) for t, v in bag.items()} == {t: len(v) for t, v in run.received.items()}
    assert {t: len(v) for t, v in bag.items()} == {**dict.fromkeys(TYPES, TICKS), "/clock": TICKS + 1}  # the final /clock too

    # decoded values equal what the probe received, message by message
    got, sent = [m for _, m in bag[TOPIC_BEAD_POSITION]], run.received[TOPIC_BEAD_POSITION]
    assert [m.frame_index for m in got] == [m.frame_index for m in sent]
    np.testing.assert_array_equal([[m.position.x, m.position.y, m.position.z] for m in got], [point_to_array(m.position) for m in sent])
    assert [(m.header.stamp.sec, m.header.stamp.nanosec) for m in got] == [(m.header.stamp.sec, m.header.stamp.nanosec) for m in sent]
    for topic in (TOPIC_APPLIED, TOPIC_COMMAND):
        np.testing.assert_array_equal([m.currents_a for _, m in bag[topic]], [list(m.currents_a) for m in run.received[topic]])
        assert [m.reason for _, m in bag[topic]] == [m.reason for m in run.received[topic]]
    status = [m for _, m in bag[TOPIC_CONTROLLER_STATUS]]
    assert [m.mode for m in status] == [m.mode for m in run.received[TOPIC_CONTROLLER_STATUS]]
    np.testing.assert_array_equal([m.error_m.z for m in status], [m.error_m.z for m in run.received[TOPIC_CONTROLLER_STATUS]])
    assert [msg_to_time(m.clock) for m in run.received["/clock"]] == [m.clock.sec + m.clock.nanosec * 1e-9 for _, m in bag["/clock"]]

    # timestamps: when the recorder's callback took each message (wall clock, as rosbag2): in order, inside the run, and
    # close to the probe's receipt of the same message. Both receivers lag when the machine is loaded (medians
    # up to 0.16 s were seen at load 5 on 2 cores, either one later), so "close" is a median within 0.5 s.
    for topic, entries in bag.items():
        stamps = np.array([t for t, _ in entries]) * 1e-9
        probe_lag = np.array(run.received_at[topic][-len(stamps):]) - stamps  # [-n:]: without the start-up message
        assert np.all(np.diff(stamps) >= 0) and run.window[0] <= stamps[0] and stamps[-1] <= run.window[1]
        assert abs(np.median(probe_lag)) < 0.5, (topic, np.percentile(probe_lag, [1, 50, 99]))


def test_recorded_run_reads_back_with_mcap(run):
    assert check_mcap(run.bag / "bag_0.mcap")["messages"] == 4 * TICKS + TICKS + 1  # CRCs, summary, log times in order
    with open(run.bag / "bag_0.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {"hexapole_msgs/msg/BeadPosition", "hexapole_msgs/msg/CoilCurrents",
                                "hexapole_msgs/msg/ControllerStatus", "rosgraph_msgs/msg/Clock"}
        assert {s.encoding for s in schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        assert sum(summary.statistics.channel_message_counts.values()) == 4 * TICKS + TICKS + 1
        counts = {}
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        assert counts == {t: len(v) for t, v in run.received.items()}
    prefixes = MessageTypes().prefixes
    for name in ("BeadPosition", "CoilCurrents", "ControllerStatus"):
        msgtype = f"hexapole_msgs/msg/{name}"
        installed = get_types_from_msg(find_msg_file(msgtype, prefixes).read_text(), msgtype)[msgtype]
        assert get_types_from_msg(schemas[msgtype].data.decode(), msgtype)[msgtype] == installed


def test_metadata_matches_rosbag2_jazzy_and_the_publishers(run):
    info = yaml.safe_load((run.bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert (info["version"], info["storage_identifier"], info["ros_distro"]) == (9, "mcap", "jazzy")
    assert info["message_count"] == 5 * TICKS + 1 and info["relative_file_paths"] == ["bag_0.mcap"]
    for entry in info["topics_with_message_count"]:
        meta = entry["topic_metadata"]
        assert meta["type_description_hash"] == run.type_hashes[meta["name"]]  # what ROS computed for the publisher
        (offer,) = meta["offered_qos_profiles"]  # one publisher each
        assert (offer["reliability"], offer["durability"]) == ("reliable", "volatile")  # CONTROL_QOS
    bag = open_info(run.bag)
    assert bag.end_ns - bag.start_ns == info["duration"]["nanoseconds"]


def test_size_limit_stops_the_recorder_with_an_error_and_a_readable_bag(probe, tmp_path):
    log = tmp_path / "recorder.log"
    process = recorder(tmp_path / "limited", log, "--max-bytes", str(SIZE_LIMIT), TOPIC_BEAD_POSITION)
    try:
        publisher = probe.node.create_publisher(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
        probe.wait_for(lambda: publisher.get_subscription_count() >= 1, 30, "the recorder subscribed")
        message = BeadPosition()
        for i in range(TICKS):  # 400 x 139 bytes (record and index): more than the limit
            message.frame_index = i
            publisher.publish(message)
        code = process.wait(timeout=30)  # stops by itself at the limit
    finally:
        if process.poll() is None:
            process.kill()
    output = log.read_text()
    assert code == 3, output
    assert "size limit of 40000 bytes reached" in output and "closed and readable" in output
    info = open_info(tmp_path / "limited")
    assert (tmp_path / "limited" / "limited_0.mcap").stat().st_size <= SIZE_LIMIT
    check_mcap(tmp_path / "limited" / "limited_0.mcap")
    assert 100 < info.message_count < TICKS and "size limit" in info.custom_data["hexapole.stop_reason"]
    frames = [m.frame_index for _, m in _decoded(tmp_path / "limited", TOPIC_BEAD_POSITION)]
    assert frames == list(range(info.message_count))  # the first ones, in order, none missing


def _decoded(bag, topic):
    types = MessageTypes()
    return [(t, types.deserialize(d, m)) for _, m, t, d in read_messages(bag, [topic])]


def robust_slope(recorded_s: np.ndarray, received_s: np.ndarray) -> float:
    half = len(recorded_s) // 2
    return float(np.median((received_s[half:2 * half] - received_s[:half]) / (recorded_s[half:2 * half] - recorded_s[:half])))


class SchedulingJitter:
    """The machine's scheduling delay, measured while a test runs: how late a thread wakes from 2.5 ms sleeps (s)."""

    def __init__(self, period_s: float = 2.5e-3) -> None:
        self.period_s, self.late_s = period_s, []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            start = time.perf_counter()
            time.sleep(self.period_s)
            self.late_s.append(time.perf_counter() - start - self.period_s)

    def __enter__(self) -> "SchedulingJitter":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


@pytest.mark.realtime
@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_replay_keeps_the_timing(run, probe, rate):
    """Replay at `rate`: every message once, in order; the timing judged against this machine's scheduling jitter.

    The bounds are 1 % in rate and 1.5 ms median interval error on a quiet machine, widened by what the
    machine's scheduler does meanwhile (SchedulingJitter) and by the player's own lateness against its schedule (its
    last line: a player starved of CPU publishes late): a wake-up late by w moves every later message by up to w, so
    the rate estimated over half the run may be off by w / (half its span).
    """
    replay = {TOPIC_BEAD_POSITION: "/replay/bead/position", TOPIC_APPLIED: "/replay/coil_currents/applied"}
    positions = probe.collect(BeadPosition, replay[TOPIC_BEAD_POSITION], CONTROL_QOS)
    applied = probe.collect(CoilCurrents, replay[TOPIC_APPLIED], CONTROL_QOS)
    clock = probe.collect(Clock, "/clock", CONTROL_QOS)
    with SchedulingJitter() as jitter:
        player = subprocess.run(
            [sys.executable, "-m", "hexapole_bag.player_node", str(run.bag), "--rate", str(rate), "--clock", "100",
             "--topics", TOPIC_BEAD_POSITION, TOPIC_APPLIED, "--wait-for-subscribers", "20", "--delay", "1",
             "--remap", *(f"{old}:={new}" for old, new in replay.items())], capture_output=True, text=True, timeout=60)
    assert player.returncode == 0, player.stderr
    probe.wait_for(lambda: len(positions) >= TICKS and len(applied) >= TICKS, 10, "the replayed messages")
    assert len(applied) == open_info(run.bag).topics[TOPIC_APPLIED].count

    recorded = _decoded(run.bag, TOPIC_BEAD_POSITION)
    assert [m.frame_index for m in positions] == [m.frame_index for _, m in recorded]  # all, once, in order
    recorded_applied = _decoded(run.bag, TOPIC_APPLIED)
    np.testing.assert_array_equal([list(m.currents_a) for m in applied], [list(m.currents_a) for _, m in recorded_applied])

    recorded_s = np.array([t for t, _ in recorded]) * 1e-9
    received_s = np.array(probe.receive_times[replay[TOPIC_BEAD_POSITION]])
    slope = robust_slope(recorded_s, received_s)
    late_s = np.array(jitter.late_s)
    # the player's own lateness against its schedule (its last line): a player that gets too little CPU on a busy machine
    # publishes late, which its schedule cannot undo; a wrong schedule (rate) publishes on time by it and fails the slope
    lateness = re.search(r"published after the due time: median ([-0-9.]+) ms, max ([-0-9.]+) ms", player.stdout)
    player_median_late_s, player_late_s = float(lateness.group(1)) * 1e-3, float(lateness.group(2)) * 1e-3
    half_span_s = (received_s[-1] - received_s[0]) / 2
    rate_bound = 0.01 + max(late_s.max(), player_late_s) / half_span_s
    assert abs(slope * rate - 1) < rate_bound, (f"replay rate {1 / slope:.3f}, wanted {rate} within {rate_bound:.2%} "
                                                f"(the machine woke up to {late_s.max() * 1e3:.1f} ms late meanwhile, "
                                                f"the player published up to {player_late_s * 1e3:.1f} ms late)")
    interval_error_s = np.abs(np.diff(received_s) - np.diff(recorded_s) / rate)
    median_bound_s = 1.5e-3 + np.median(late_s) + 2 * player_median_late_s  # an interval holds two publish lateness
    assert np.median(interval_error_s) <= median_bound_s, (f"median interval error {np.median(interval_error_s) * 1e3:.2f} ms "
                                                           f"(bound {median_bound_s * 1e3:.2f} ms)")
    within = np.mean(interval_error_s <= 5e-3 + np.quantile(late_s, 0.75))
    assert within >= 0.75, f"only {within:.1%} of the intervals within 5 ms plus the machine's upper-quartile wake-up delay"

    # --clock: the playback's bag time, within the bag's time span, never backwards
    times_ns = np.array([m.clock.sec * 1_000_000_000 + m.clock.nanosec for m in clock])
    assert len(times_ns) >= 0.3 * 100 * (recorded_s[-1] - recorded_s[0]) / rate
    bag = open_info(run.bag)
    assert np.all(np.diff(times_ns) >= 0) and bag.start_ns <= times_ns[0] and times_ns[-1] <= bag.end_ns


def test_player_skips_unknown_types_with_a_warning(tmp_path):
    types = MessageTypes()
    assert types.register_definition("fake_msgs/msg/Thing", "int32 a\nstring b")
    with BagWriter(tmp_path / "bag", types) as writer:
        known = writer.add_topic("/known", "std_msgs/msg/String")
        thing = writer.add_topic("/thing", "fake_msgs/msg/Thing")
        for i in range(3):
            writer.write(known, i * 1_000_000, types.serialize(types.store.types["std_msgs/msg/String"](data=f"s{i}"), "std_msgs/msg/String"))
            writer.write(thing, i * 1_000_000, types.serialize(types.store.types["fake_msgs/msg/Thing"](a=i, b="x"), "fake_msgs/msg/Thing"))
    player = subprocess.run([sys.executable, "-m", "hexapole_bag.player_node", str(tmp_path / "bag")],
                            capture_output=True, text=True, timeout=60)
    assert player.returncode == 0, player.stderr
    assert "unknown message types" in player.stderr and "/thing (fake_msgs/msg/Thing)" in player.stderr
    assert "published 3 messages" in player.stdout
    info = json.dumps(sorted(open_info(tmp_path / "bag").topics))
    assert "/thing" in info  # the bag itself keeps the topic: only this environment cannot publish it


def test_recorder_skips_unknown_types_with_a_warning(probe, tmp_path):
    """A recorder in an environment without hexapole_msgs (no Python package, no .msg) records the rest."""
    from std_msgs.msg import String

    env = dict(os.environ)
    for name in ("PYTHONPATH", "AMENT_PREFIX_PATH"):
        env[name] = os.pathsep.join(p for p in env.get(name, "").split(os.pathsep) if "hexapole_msgs" not in p)
    log = tmp_path / "recorder.log"
    process = subprocess.Popen([sys.executable, "-m", "hexapole_bag.recorder_node", "-o", str(tmp_path / "bag"),
                                "/unknown/bead", "/known/text"], env=env, stdout=open(log, "w"), stderr=subprocess.STDOUT)
    try:
        bead = probe.node.create_publisher(BeadPosition, "/unknown/bead", CONTROL_QOS)
        text = probe.node.create_publisher(String, "/known/text", CONTROL_QOS)
        probe.wait_for(lambda: text.get_subscription_count() >= 1 and "skipping topics" in log.read_text(), 30,
                       "the recorder subscribed to /known/text and reporting /unknown/bead")
        for i in range(5):
            text.publish(String(data=f"m{i}"))
            bead.publish(BeadPosition())
        assert text.wait_for_all_acked(Duration(seconds=10))
    finally:
        process.send_signal(signal.SIGINT)
        process.wait(timeout=30)
    output = log.read_text()
    assert process.returncode == 0, output
    assert "/unknown/bead (hexapole_msgs/msg/BeadPosition)" in output and "skipped (unknown types)" in output
    info = open_info(tmp_path / "bag")
    assert {t: i.count for t, i in info.topics.items()} == {"/known/text": 5}


def _string_bag(path: Path, offered: list, n: int = 20) -> list[str]:
    types = MessageTypes()
    String = types.store.types["std_msgs/msg/String"]
    texts = [f"m{i}" for i in range(n)]
    with BagWriter(path, types) as writer:
        topic = writer.add_topic("/qos/text", "std_msgs/msg/String", offered)
        for i, text in enumerate(texts):
            writer.write(topic, i * 2_000_000, types.serialize(String(data=text), "std_msgs/msg/String"))
    return texts


def test_a_bag_without_qos_replays_reliable_and_overrides_apply(probe, tmp_path):
    """rosbag2's player: no recorded QoS -> reliable; a reliable subscriber gets every message. An overrides file
    in rosbag2's format sets the publisher's QoS; a bad value in it is refused with the topic and key."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    texts = _string_bag(tmp_path / "noqos", offered=[])
    assert open_info(tmp_path / "noqos").topics["/qos/text"].offered_qos == []
    received = probe.collect(String, "/qos/text", QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    player = subprocess.run([sys.executable, "-m", "hexapole_bag.player_node", str(tmp_path / "noqos"),
                             "--wait-for-subscribers", "20"], capture_output=True, text=True, timeout=60)
    assert player.returncode == 0, player.stderr
    assert "/qos/text: reliable, volatile" in player.stdout
    probe.wait_for(lambda: len(received) >= len(texts), 10, "the replayed messages at the reliable subscriber")
    assert [m.data for m in received] == texts

    overrides = tmp_path / "overrides.yaml"
    overrides.write_text("/qos/text:\n  reliability: best_effort\n  durability: volatile\n  history: keep_last\n  depth: 5\n")
    played = subprocess.run([sys.executable, "-m", "hexapole_bag.player_node", str(tmp_path / "noqos"),
                             "--qos-profile-overrides-path", str(overrides)], capture_output=True, text=True, timeout=60)
    assert played.returncode == 0, played.stderr
    assert "/qos/text: best_effort, volatile, depth 5" in played.stdout
    bad = tmp_path / "bad.yaml"
    bad.write_text("/qos/text:\n  reliability: sometimes\n")
    refused = subprocess.run([sys.executable, "-m", "hexapole_bag.player_node", str(tmp_path / "noqos"),
                              "--qos-profile-overrides-path", str(bad)], capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2 and "reliability 'sometimes' is not one of" in refused.stderr
    assert "Traceback" not in refused.stderr


def test_play_info_into_a_closed_pipe_is_quiet(tmp_path):
    _string_bag(tmp_path / "bag", offered=[make_qos()], n=3)
    pipeline = subprocess.run(f"{sys.executable} -m hexapole_bag.player_node --info {tmp_path / 'bag'} | head -1",
                              shell=True, capture_output=True, text=True, timeout=60)
    assert pipeline.stdout.startswith("bag: ") and pipeline.stderr == ""


def test_play_of_a_bag_it_cannot_read_fails_with_the_file_named(tmp_path):
    _string_bag(tmp_path / "bag", offered=[make_qos()], n=50)
    mcap = tmp_path / "bag" / "bag_0.mcap"
    data = bytearray(mcap.read_bytes())
    data[len(data) // 3] ^= 0xFF  # inside the only chunk: its CRC fails
    mcap.write_bytes(bytes(data))
    played = subprocess.run([sys.executable, "-m", "hexapole_bag.player_node", str(tmp_path / "bag")],
                            capture_output=True, text=True, timeout=60)
    assert played.returncode == 2 and str(mcap) in played.stderr and "Traceback" not in played.stderr
    assert "read failed after 0 messages" in played.stderr and "published" not in played.stdout


def test_play_refuses_a_negative_delay(tmp_path):
    _string_bag(tmp_path / "bag", offered=[make_qos()], n=5)
    played = subprocess.run([sys.executable, "-m", "hexapole_bag.player_node", str(tmp_path / "bag"), "--delay", "-1"],
                            capture_output=True, text=True, timeout=60)
    assert played.returncode == 2 and "--delay must be >= 0" in played.stderr and "Traceback" not in played.stderr
