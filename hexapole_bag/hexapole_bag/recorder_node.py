"""Recorder node (`scripts/record`): topics to a rosbag2 MCAP bag, subscribed as their publishers appear.

Every `poll_interval_s` the node looks up the publishers of the wanted topics;
a topic with a publisher is subscribed raw (CDR bytes, no deserialization)
with the QoS adapted to the offers (qos.adapted_policies), and each message
is queued with its receive time as rosbag2 takes it: the node clock when the
callback runs (wall clock, or /clock with --use-sim-time), and the
publisher's send time (the rmw's source_timestamp) as MCAP publish_time. A
writer thread appends the queue to the bag (bag_writer.BagWriter: log times
never go backwards within a file), so disk stalls do not block the DDS
callbacks. Files are split with --max-bag-size / --max-bag-duration.

Lock-step (--use-sim-time --lockstep-lead S): the recorder is a lock-step session
(hexapole_common.lockstep_actions): it holds the simulator's first tick until
every wanted topic is subscribed and matched with its publishers, then keeps
the simulator at most S of simulated time ahead of the newest /clock its own
callbacks have handled. So a lock-step recording loses no message to
discovery at the start nor to a queue overflow on a loaded machine.

SIGINT / SIGTERM: take what DDS has already delivered, write the queue out,
close the bag (summary, indexes, metadata.yaml), exit 0. A size or disk limit,
or a failed write, closes the bag the same way and exits 3.
"""

from __future__ import annotations

import argparse
import datetime
import queue
import sys
import threading
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from hexapole_common.ros_conventions import (
    TOPIC_APPLIED, TOPIC_BEAD_POSITION, TOPIC_CAMERA_INFO, TOPIC_COMMAND, TOPIC_CONTROLLER_STATUS, TOPIC_IMAGE, TOPIC_SETPOINT,
)

from .bag_recovery import main as recovery_main
from .bag_writer import BagFull, BagWriter, UnknownType
from .qos import adapted_policies, incompatible
from .ros_interop import adapted_profile, message_class, qos_to_bag, split_ros_args, stop_on_signals
try:  # lock-step recording needs hexapole_msgs; a recorder of other topics runs without it
    from hexapole_common.lockstep_actions import LockstepActions
except ImportError:
    LockstepActions = None

EXCLUDED_WITH_ALL = ("/rosout", "/parameter_events")
EXIT_LIMIT = 3
DEFAULT_TOPICS = (TOPIC_IMAGE, TOPIC_CAMERA_INFO, TOPIC_BEAD_POSITION, TOPIC_SETPOINT, TOPIC_COMMAND, TOPIC_APPLIED,
                  TOPIC_CONTROLLER_STATUS, "/clock")


@dataclass
class RecorderOptions:
    output: Path
    topics: tuple[str, ...] = ()
    all_topics: bool = False
    max_bytes: int | None = None
    min_free_bytes: int = 64 * 2**20
    chunk_interval_s: float = 1.0
    qos_depth: int = 1000
    poll_interval_s: float = 0.05
    drain_s: float = 30.0  # at most this wall time, after the stop, taking what was sent before it
    drain_quiet_s: float = 0.25  # the drain ends once no message sent before the stop has come for this long (and 10 spins)
    use_sim_time: bool = False
    max_file_bytes: int | None = None
    max_file_duration_s: float | None = None
    compression: str = "none"
    lockstep_lead_s: float | None = None  # lock-step: hold the simulator at most this far (simulated s) ahead of the recording
    lockstep_start_wait_s: float = 10.0  # wall time the first tick waits for every wanted topic's publishers to match


@dataclass
class _Recording:
    subscription: object
    connection: object
    reliability: object
    durability: object
    publisher_gids: set


class Recorder(Node):
    """Subscribes the wanted topics as their publishers appear and hands raw messages to a writer thread."""

    def __init__(self, options: RecorderOptions, writer: BagWriter, stop: threading.Event) -> None:
        overrides = [Parameter("use_sim_time", value=True)] if options.use_sim_time else []  # else --ros-args may set it
        super().__init__("hexapole_recorder", parameter_overrides=overrides)
        self.options, self.writer, self.stop = options, writer, stop
        self.use_sim_time = bool(self.get_parameter("use_sim_time").value)
        self.queue: queue.SimpleQueue = queue.SimpleQueue()
        self.received = 0
        self.backlog_taken = 0  # messages sent before the stop and taken after it (the final drain)
        self._stopped_at_ns: int | None = None  # wall time of the stop, ns
        self.dropped = 0  # arrived after a limit stopped the recording
        self.error = ""
        self.recordings: dict[str, _Recording] = {}
        self.skipped: dict[str, str] = {}
        self._thread = threading.Thread(target=self._write_loop, name="bag-writer", daemon=True)
        self._thread.start()
        self.holds = None
        if options.lockstep_lead_s is not None:  # lock-step: the simulator waits for this recorder (lockstep_actions)
            if LockstepActions is None:
                raise ValueError("--use-sim-time with --lockstep-lead needs hexapole_msgs (the lock-step hold message)")
            self.holds = LockstepActions(self, "hexapole_recorder")
            self.holds.hold(0.0)  # the first tick waits until every wanted topic is matched: no first message is missed
            self._held_until_s: float | None = None
            self._hold_since = time.monotonic()

    # --- discovery ------------------------------------------------------
    def discover(self) -> None:
        if self.options.all_topics:
            names = [n for n, _ in self.get_topic_names_and_types() if n not in EXCLUDED_WITH_ALL]
        else:
            names = list(self.options.topics)
        new_skipped = {}
        for topic in names:
            if topic in self.skipped:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if topic in self.recordings:
                self._check_new_publishers(topic, infos)
                continue
            if not infos:
                continue
            msgtype = infos[0].topic_type
            if len({i.topic_type for i in infos}) > 1:
                self.get_logger().warning(f"{topic}: publishers of several types {sorted({i.topic_type for i in infos})}; recording {msgtype}")
            cls = message_class(msgtype)
            if cls is None:
                new_skipped[topic] = msgtype
                continue
            offers = [qos_to_bag(i.qos_profile) for i in infos if i.topic_type == msgtype]
            try:
                connection = self.writer.add_topic(topic, msgtype, offers)
            except UnknownType:
                new_skipped[topic] = msgtype
                continue
            except BagFull as error:
                self._fail(str(error))
                return
            published_hash = str(infos[0].topic_type_hash)
            if published_hash.startswith("RIHS01_") and published_hash != connection.digest:
                self.get_logger().warning(f"{topic}: the publisher's type hash {published_hash} differs from the "
                                          f"recorded definition's {connection.digest} (another version of {msgtype}?)")
            profile = adapted_profile(offers, self.options.qos_depth)
            reliability, durability = adapted_policies(offers)
            subscription = self.create_subscription(cls, topic, partial(self._on_message, connection), profile, raw=True)
            self.recordings[topic] = _Recording(subscription, connection, reliability, durability,
                                                {bytes(i.endpoint_gid) for i in infos})
            self.get_logger().info(f"recording {topic} ({msgtype}): {reliability.name.lower()}, {durability.name.lower()}, "
                                   f"depth {self.options.qos_depth}, for {len(offers)} publisher(s)")
        if new_skipped:
            self.skipped.update(new_skipped)
            self.get_logger().warning("skipping topics of unknown message types (no Python package or no .msg definition): "
                                      + ", ".join(f"{t} ({m})" for t, m in sorted(new_skipped.items())))

    def _all_matched(self) -> bool:
        """Every wanted topic is recorded, and each subscription is matched with every publisher seen (no message lost to discovery)."""
        wanted = self.options.topics if not self.options.all_topics else tuple(self.recordings)
        return all(t in self.recordings and self.recordings[t].subscription.get_publisher_count() >= len(self.recordings[t].publisher_gids)
                   for t in wanted if t not in self.skipped)

    def update_hold(self) -> None:
        """Lock-step: keep the simulator at most lockstep_lead_s ahead of the newest /clock this node's callbacks have seen.

        The executor takes one message per ready subscription in turn, so the clock's progress here is the recording's:
        no subscription's queue (qos_depth) can overflow, whatever the load. Until every wanted topic is matched (at most
        lockstep_start_wait_s of wall time) the first tick waits."""
        if self.holds is None or self.holds.time_s is None:  # not in lock-step, or no /clock seen yet (the loop has not started)
            return
        if self._held_until_s is None:
            if not self._all_matched() and time.monotonic() - self._hold_since < self.options.lockstep_start_wait_s:
                return
            if not self._all_matched():
                missing = [t for t in self.options.topics if t not in self.recordings and t not in self.skipped]
                self.get_logger().warning(f"lock-step: starting without {missing or 'the match of every publisher'} "
                                          f"after {self.options.lockstep_start_wait_s} s")
            self._held_until_s = -1.0
        now_s = self.holds.time_s
        lead = float(self.options.lockstep_lead_s)
        if now_s + lead > self._held_until_s + 1e-9:  # the clock moved on (at most once a poll): the hold follows it
            self._held_until_s = now_s + lead
            self.holds.hold(self._held_until_s)

    def _check_new_publishers(self, topic: str, infos) -> None:
        recording = self.recordings[topic]
        for info in infos:
            gid = bytes(info.endpoint_gid)
            if gid in recording.publisher_gids:
                continue
            recording.publisher_gids.add(gid)
            reasons = incompatible(qos_to_bag(info.qos_profile), recording.reliability, recording.durability)
            if reasons:
                self.get_logger().warning(f"{topic}: new publisher {info.node_name} is not recorded: {'; '.join(reasons)}")

    # --- messages ---------------------------------------------------------
    def _on_message(self, connection, data: bytes, info: dict) -> None:
        # rosbag2: receive time = the node clock in the callback (monotonic in callback order, unlike the rmw's
        # per-reader received_timestamp); send time = the publisher's source_timestamp.
        stamp = self.get_clock().now().nanoseconds if self.use_sim_time else time.time_ns()
        sent_ns = info.get("source_timestamp")
        self.queue.put((connection, stamp, data, sent_ns or stamp))
        self._count(sent_ns)

    def _count(self, sent_ns: int | None) -> None:
        """One more message taken, sent at sent_ns (the publisher's wall clock; None: unknown, taken as before the stop; a
        publisher on another host whose clock is behind this one's can make the final drain last up to drain_s)."""
        self.received += 1
        if self._stopped_at_ns is not None and (not sent_ns or sent_ns <= self._stopped_at_ns):
            self.backlog_taken += 1

    def _write_loop(self) -> None:
        while True:
            try:
                item = self.queue.get(timeout=0.2)
            except queue.Empty:
                if not self.error:
                    self._guard(self.writer.flush)
                continue
            if item is None:
                return
            if self.error:
                self.dropped += 1
                continue
            if not self._guard(lambda: self.writer.write(*item)):
                self.dropped += 1

    def _guard(self, operation) -> bool:
        try:
            operation()
            return True
        except BagFull as error:
            self._fail(str(error) or self.writer.stop_reason)
            return False

    def _fail(self, reason: str) -> None:
        if not self.error:
            self.error = reason
            self.get_logger().error(f"recording stopped: {reason}")
        self.stop.set()

    def finish(self, executor) -> None:
        """Take what was sent before the stop, stop subscribing, write the queue out.

        The drain spins while messages sent before the stop (their source timestamp) still come: it ends after
        drain_quiet_s and 10 spins without one, at most drain_s. A lock-step loop's recorder thus takes its whole backlog
        however busy the machine (the publishers are gone, every message in DDS was sent before), a live recording ends
        within a fraction of a second (what comes now was sent after the stop), and a spin that runs another callback
        (the lock-step /clock, the time source, a timer) does not end it: ending at the first spin without a recorded
        message once lost a backlog's tail."""
        self._stopped_at_ns = time.time_ns()
        deadline = time.monotonic() + self.options.drain_s
        last, empty_spins, quiet_since = self.backlog_taken, 0, time.monotonic()
        while not self.error and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
            if self.backlog_taken != last:
                last, empty_spins, quiet_since = self.backlog_taken, 0, time.monotonic()
            else:
                empty_spins += 1
                if empty_spins >= 10 and time.monotonic() - quiet_since >= self.options.drain_quiet_s:
                    break
        if self.holds is not None:
            self.holds.done(delivery_timeout_s=2.0)
        for recording in self.recordings.values():
            self.destroy_subscription(recording.subscription)
        self.queue.put(None)
        self._thread.join()


def record(options: RecorderOptions, ros_args: list[str] | None = None) -> int:
    """Run the recorder until SIGINT/SIGTERM or a limit; returns the exit code."""
    stop = threading.Event()
    stop_on_signals(stop)
    try:
        writer = BagWriter(options.output, max_bytes=options.max_bytes, min_free_bytes=options.min_free_bytes,
                           chunk_interval_s=options.chunk_interval_s, max_file_bytes=options.max_file_bytes,
                           max_file_duration_s=options.max_file_duration_s, compression=options.compression)
        writer.set_custom_data("hexapole.recorder", "hexapole_bag.recorder_node")
        writer.open()
    except Exception as error:  # noqa: BLE001 - exists already, no space, no permission: say so and stop
        print(f"record: cannot start {options.output}: {error}", file=sys.stderr)
        return 2
    rclpy.init(args=ros_args, signal_handler_options=SignalHandlerOptions.NO)
    node = Recorder(options, writer, stop)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    print(f"recording to {options.output} ({'all topics' if options.all_topics else ', '.join(options.topics)}); Ctrl-C stops",
          flush=True)
    try:
        next_poll = 0.0
        while not stop.is_set():
            if time.monotonic() >= next_poll:
                node.discover()
                node.update_hold()
                next_poll = time.monotonic() + options.poll_interval_s
            executor.spin_once(timeout_sec=options.poll_interval_s)
        node.finish(executor)
    finally:
        summary = writer.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    total = sum(summary.counts.values())
    per_topic = ", ".join(f"{t} {n}" for t, n in summary.counts.items()) or "no topics"
    print(f"recorded {total} messages ({per_topic}) to {summary.path}, {summary.size_bytes} bytes", flush=True)
    if node.skipped:
        print("skipped (unknown types): " + ", ".join(f"{t} ({m})" for t, m in sorted(node.skipped.items())), flush=True)
    if node.error:
        state = "closed and readable" if summary.complete else "NOT closed: recover it with scripts/record --recover"
        print(f"record: error: {node.error}; {node.dropped} messages not recorded after the stop; the bag is {state}",
              file=sys.stderr, flush=True)
        return EXIT_LIMIT
    return 0


def parse_size(text: str) -> int:
    """'500000', '64K', '10M', '2G' (powers of 1024) -> bytes."""
    factors = {"K": 2**10, "M": 2**20, "G": 2**30}
    text = text.strip().upper().removesuffix("B")
    try:
        return int(float(text[:-1]) * factors[text[-1]]) if text and text[-1] in factors else int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a size: {text!r} (bytes, or with K, M, G)") from None


def main(argv=None) -> int:
    argv, ros_args = split_ros_args(list(sys.argv[1:] if argv is None else argv))
    parser = argparse.ArgumentParser(
        prog="scripts/record", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Record topics into a rosbag2 bag (MCAP storage, metadata version 9) that `ros2 bag` reads.",
        epilog="Default topics: " + " ".join(DEFAULT_TOPICS) + "\n(each subscribed once it has a publisher, with the "
               "publisher's reliability and durability).\nCtrl-C closes the bag. docs/bags.md has the details.")
    parser.add_argument("topics", nargs="*", help="topics to record (default: the list below)")
    parser.add_argument("-a", "--all", action="store_true", help="record every topic (but /rosout, /parameter_events)")
    parser.add_argument("-o", "--output", type=Path, help="bag directory to create (default: rosbag2_<date>-<time>)")
    parser.add_argument("--max-bytes", type=parse_size, help="stop when the bag's files would exceed this size in all, "
                        "summaries included (e.g. 500M)")
    parser.add_argument("-b", "--max-bag-size", type=parse_size, help="split: start <bag>_N+1.mcap before a file exceeds this size "
                        "(rosbag2's option; default: no splitting)")
    parser.add_argument("-d", "--max-bag-duration", type=float, metavar="S",
                        help="split: start a new file when its messages would span more than S seconds")
    parser.add_argument("--compression", choices=("none", "zstd"), default="none",
                        help="MCAP chunk compression (default none; rosbag2's zstd_fast preset profile is the same idea)")
    parser.add_argument("--min-free-bytes", type=parse_size, default=64 * 2**20,
                        help="stop while the file system still has this much free (default 64M)")
    parser.add_argument("--chunk-interval", type=float, default=1.0,
                        help="close an MCAP chunk at least this often, s: what a killed recorder can lose (default 1)")
    parser.add_argument("--qos-depth", type=int, default=1000, help="subscription history depth (default 1000)")
    parser.add_argument("--use-sim-time", action="store_true", help="stamp messages with /clock time instead of wall time")
    parser.add_argument("--lockstep-lead", type=float, metavar="S", default=None,
                        help="lock-step graph: hold the simulator until every topic is matched, then at most S of simulated "
                             "time ahead of the recording, so nothing is lost however loaded the machine (needs --use-sim-time)")
    parser.add_argument("--recover", nargs=2, metavar=("BAG", "NEW_BAG"),
                        help="no recording: rewrite the readable part of a killed or damaged bag as a new complete bag")
    args = parser.parse_args(argv)
    if args.recover:
        return recovery_main(["recover", *args.recover])
    output = args.output or Path(f"rosbag2_{datetime.datetime.now():%Y_%m_%d-%H_%M_%S}")
    options = RecorderOptions(output=output, topics=tuple(args.topics) or DEFAULT_TOPICS, all_topics=args.all,
                              max_bytes=args.max_bytes, min_free_bytes=args.min_free_bytes,
                              chunk_interval_s=args.chunk_interval, qos_depth=args.qos_depth, use_sim_time=args.use_sim_time,
                              max_file_bytes=args.max_bag_size, max_file_duration_s=args.max_bag_duration,
                              compression=args.compression, lockstep_lead_s=args.lockstep_lead)
    if options.lockstep_lead_s is not None and not (options.use_sim_time and options.lockstep_lead_s > 0):
        parser.error("--lockstep-lead needs --use-sim-time and a positive lead")
    return record(options, ros_args=[sys.argv[0], *ros_args])


if __name__ == "__main__":
    sys.exit(main())
