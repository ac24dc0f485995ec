"""Player (`scripts/play`): publish a bag's messages with their original timing (playback.Playback).

Each selected topic gets a publisher of its recorded type, with the QoS as
rosbag2's player chooses it (qos.playback_policies: the recorded offer, or
reliable / volatile when the bag has none or its publishers differed; a
--qos-profile-overrides-path file in rosbag2's format wins), and the CDR
bytes are published as they are. Exit status 1 when nothing was published
from a bag whose selected topics hold messages. Options: --rate, --loop, --topics, --remap OLD:=NEW,
--clock HZ (publish the playback's bag time on /clock, so nodes with
use_sim_time run on bag time; the recorded /clock is then not played).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

import rclpy
import yaml
from builtin_interfaces.msg import Time
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock

from .bag_reader import BagReadError, format_info, open_info, read_messages
from .cli_signals import quiet_exit_on_signals
from .playback import CLOCK_TOPIC, Playback, parse_remaps, resolve_classes, select_topics
from .qos import parse_qos_overrides
from .ros_interop import message_class, playback_profile, profile_from_bag, split_ros_args, stop_on_signals


def play(bag: Path, rate: float, loop: bool, topics: list[str] | None, remaps: dict[str, str], clock_hz: float,
         qos_depth: int, wait_for_subscribers_s: float, ros_args: list[str] | None = None,
         qos_overrides: dict | None = None, delay_s: float = 0.0) -> int:
    qos_overrides = qos_overrides or {}
    info = open_info(bag)
    for warning in info.warnings:
        print(f"play: warning: {bag}: {warning}", file=sys.stderr, flush=True)
    chosen, warnings = select_topics({t: i.msgtype for t, i in info.topics.items()}, topics, clock_hz > 0)
    classes, unknown = resolve_classes({t: info.topics[t].msgtype for t in chosen}, message_class)
    if unknown:
        warnings.append("skipping topics of unknown message types (no Python package here): "
                        + ", ".join(f"{t} ({m})" for t, m in sorted(unknown.items())))
    for warning in warnings:
        print(f"play: warning: {warning}", file=sys.stderr, flush=True)
    if not classes:
        print("play: nothing to play", file=sys.stderr)
        return 1

    profiles = {}
    for topic in classes:
        if topic in qos_overrides:
            profiles[topic] = profile_from_bag(qos_overrides[topic])
            continue
        profiles[topic], warning = playback_profile(info.topics[topic].offered_qos, qos_depth)
        if warning:
            print(f"play: warning: {topic}: {warning}", file=sys.stderr, flush=True)
    unused = sorted(set(qos_overrides) - set(classes))
    if unused:
        print(f"play: warning: QoS overrides for topics not played: {', '.join(unused)}", file=sys.stderr, flush=True)
    stop = threading.Event()
    stop_on_signals(stop)
    rclpy.init(args=ros_args, signal_handler_options=SignalHandlerOptions.NO)
    node = Node("hexapole_player")
    try:
        publishers = {t: node.create_publisher(cls, remaps.get(t, t), profiles[t]) for t, cls in classes.items()}
        for topic, profile in profiles.items():
            print(f"{topic}: {profile.reliability.name.lower()}, {profile.durability.name.lower()}, depth {profile.depth}",
                  flush=True)
        deadline = time.monotonic() + wait_for_subscribers_s
        while not stop.is_set() and time.monotonic() < deadline and any(p.get_subscription_count() < 1 for p in publishers.values()):
            time.sleep(0.01)
        if delay_s > 0:  # rosbag2's --delay: a subscriber's own side of discovery can lag the match this side sees
            stop.wait(delay_s)
        playback = Playback(lambda: ((t, ts, data) for t, _, ts, data in read_messages(bag, list(classes))), rate, loop, stop=stop,
                            end_ns=info.end_ns)
        clock_thread = None
        if clock_hz > 0:
            clock_publisher = node.create_publisher(Clock, CLOCK_TOPIC, 10)

            def publish_clock() -> None:
                while not stop.wait(1.0 / clock_hz):
                    ns = playback.bag_time_ns()
                    if ns is not None:
                        clock_publisher.publish(Clock(clock=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)))

            clock_thread = threading.Thread(target=publish_clock, daemon=True)
            clock_thread.start()
        names = ", ".join(f"{t} -> {remaps[t]}" if t in remaps else t for t in classes)
        print(f"playing {bag} at rate {rate:g}{' (loop)' if loop else ''}: {names}", flush=True)
        try:
            stats = playback.run(lambda topic, data: publishers[topic].publish(data))
            signalled = stop.is_set()  # Ctrl-C / SIGTERM before the end
        except BagReadError as error:
            print(f"play: error: {error}", file=sys.stderr, flush=True)
            return 2
        for publisher in publishers.values():  # reliable readers get the last messages before we go
            publisher.wait_for_all_acked(Duration(seconds=2.0))
        stop.set()
        if clock_thread is not None:
            clock_thread.join()
        published = sum(stats.published.values())
        print(f"published {published} messages in {stats.passes} pass(es): "
              + ", ".join(f"{t} {n}" for t, n in stats.published.items()), flush=True)
        print(f"published after the due time: median {stats.median_lateness_s() * 1e3:.2f} ms, "  # a starved or stalled player
              f"max {stats.max_lateness_s * 1e3:.1f} ms", flush=True)
        available = sum(info.topics[t].count for t in classes)
        if published == 0 and available and not signalled:
            print(f"play: error: published nothing, although the selected topics of {bag} hold {available} messages",
                  file=sys.stderr, flush=True)
            return 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def main(argv=None) -> int:
    argv, ros_args = split_ros_args(list(sys.argv[1:] if argv is None else argv))
    parser = argparse.ArgumentParser(prog="scripts/play", description="Play a rosbag2 bag (MCAP or sqlite3 storage) "
                                     "with its original timing. docs/bags.md has the details.")
    parser.add_argument("bag", type=Path, help="bag directory (with metadata.yaml) or .mcap file")
    parser.add_argument("-r", "--rate", type=float, default=1.0, help="playback speed factor (default 1; 2 = twice as fast)")
    parser.add_argument("-l", "--loop", action="store_true", help="start again at the end, until Ctrl-C")
    parser.add_argument("--topics", nargs="+", metavar="TOPIC", help="play only these topics (default: all)")
    parser.add_argument("--remap", nargs="+", default=[], metavar="OLD:=NEW", help="publish OLD on NEW")
    parser.add_argument("--clock", type=float, nargs="?", const=40.0, default=0.0, metavar="HZ",
                        help="publish the bag time on /clock at HZ (default 40 when given without a value)")
    parser.add_argument("--qos-depth", type=int, default=1000, help="publisher history depth (default 1000)")
    parser.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="S",
                        help="wait up to S seconds until every topic has a subscriber before starting (default 0)")
    parser.add_argument("-d", "--delay", type=float, default=0.0, metavar="S",
                        help="sleep S seconds before the first message, after any --wait-for-subscribers (default 0; as rosbag2's)")
    parser.add_argument("--qos-profile-overrides-path", type=Path, metavar="YAML",
                        help="QoS per topic in rosbag2's format ({topic: {reliability: ..., durability: ..., depth: ...}})")
    parser.add_argument("--info", action="store_true", help="print the bag's topics, types, counts and QoS, then exit")
    args = parser.parse_args(argv)
    overrides = {}
    if args.qos_profile_overrides_path is not None:
        try:
            overrides = parse_qos_overrides(yaml.safe_load(args.qos_profile_overrides_path.read_text()))
        except (OSError, yaml.YAMLError, ValueError) as error:
            parser.error(f"--qos-profile-overrides-path {args.qos_profile_overrides_path}: {error}")
    try:
        remaps = parse_remaps(args.remap)
    except ValueError as error:
        parser.error(str(error))
    if not args.rate > 0:
        parser.error("--rate must be > 0")
    if not args.delay >= 0:
        parser.error("--delay must be >= 0")
    try:
        if args.info:
            quiet_exit_on_signals()  # `scripts/play --info | head` and Ctrl-C end without a traceback
            print(format_info(open_info(args.bag)), flush=True)
            return 0
        return play(args.bag, args.rate, args.loop, args.topics, remaps, args.clock, args.qos_depth, args.wait_for_subscribers,
                    ros_args=[sys.argv[0], *ros_args], qos_overrides=overrides, delay_s=args.delay)
    except BagReadError as error:
        print(f"play: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
