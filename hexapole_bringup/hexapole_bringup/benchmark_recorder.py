"""Benchmark the bag recorder (issue 5): messages published against recorded, disk throughput, CPU, memory.

Two scenarios, each for --minutes of real time:
  images:   200 Hz sensor_msgs/Image (mono8, --image-size) and CameraInfo, plus every control topic at 200 Hz
            (bead position, coil currents command and applied, controller status) and a setpoint at 1 Hz;
  position: 1 kHz hexapole_msgs/BeadPosition.
A load publisher (this script with --publisher, its own process) publishes them reliably (CONTROL_QOS:
reliable, keep-last 1000) on an absolute schedule and counts what it published; the recorder
(`python -m hexapole_bag.recorder_node`, what scripts/record runs) records them; psutil samples the
recorder's CPU and resident memory every 0.5 s. Prints Markdown; nothing is asserted.

Run it from the repository (scripts/benchmark-recorder sets up and sources the workspace itself;
`ros2 run hexapole_bringup benchmark-recorder` runs the same in a sourced shell):
    export ROS_DOMAIN_ID=77          # optional: a free domain; otherwise one in 1..101 is picked at random
    scripts/benchmark-recorder [--quick] [--minutes M]
"""

from __future__ import annotations

import argparse
import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import rclpy
from geometry_msgs.msg import PointStamped
from hexapole_msgs.msg import BeadPosition, CoilCurrents, ControllerStatus
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image

from hexapole_bag.bag_reader import open_info
from hexapole_common.ros_conventions import (
    CONTROL_QOS, TOPIC_APPLIED, TOPIC_BEAD_POSITION, TOPIC_CAMERA_INFO, TOPIC_COMMAND, TOPIC_CONTROLLER_STATUS, TOPIC_IMAGE,
    TOPIC_SETPOINT, time_to_msg,
)
from hexapole_bringup.benchmark_common import print_header, table, work_directory

try:
    import psutil  # a test dependency (packages/test.txt): the recorder's CPU time and memory
except ImportError:
    psutil = None

SCENARIOS = {
    "images": "200 Hz images (Image + CameraInfo) plus the control topics at 200 Hz",
    "position": "1 kHz bead positions",
}


# --- the load publisher (a process of its own) -----------------------------------------

def topics_of(scenario: str, image_size: tuple[int, int]):
    """[(topic, message, rate Hz)] with the message built once (only stamps change per publish)."""
    position = BeadPosition()
    position.header.frame_id = "hexapole_measurement"
    if scenario == "position":
        return [(TOPIC_BEAD_POSITION, position, 1000.0)]
    width, height = image_size
    image = Image(height=height, width=width, encoding="mono8", step=width)
    image.data = bytes(random.Random(1).getrandbits(8) for _ in range(width * height))
    info = CameraInfo(height=height, width=width, distortion_model="plumb_bob")
    command, applied = CoilCurrents(), CoilCurrents()
    command.currents_a = applied.currents_a = [0.1, -0.1, 0.2, -0.2, 0.05, -0.05]
    status = ControllerStatus(mode="minimum_variance")
    setpoint = PointStamped()
    setpoint.header.frame_id = "hexapole_measurement"
    return [(TOPIC_IMAGE, image, 200.0), (TOPIC_CAMERA_INFO, info, 200.0), (TOPIC_BEAD_POSITION, position, 200.0),
            (TOPIC_COMMAND, command, 200.0), (TOPIC_APPLIED, applied, 200.0), (TOPIC_CONTROLLER_STATUS, status, 200.0),
            (TOPIC_SETPOINT, setpoint, 1.0)]


def run_publisher(scenario: str, seconds: float, image_size: tuple[int, int]) -> int:
    """Publish for `seconds` once every topic has a subscriber; print {topic: count, ...} as JSON."""
    rclpy.init()
    node = Node("benchmark_load")
    plan = topics_of(scenario, image_size)
    publishers = [(topic, node.create_publisher(type(msg), topic, CONTROL_QOS), msg, rate) for topic, msg, rate in plan]
    deadline = time.monotonic() + 60
    while any(p.get_subscription_count() < 1 for _, p, _, _ in publishers):  # the recorder matched: no fixed sleep
        if time.monotonic() > deadline:
            print(json.dumps({"error": "no recorder subscribed within 60 s"}), flush=True)
            return 1
        time.sleep(0.01)
    base = min(1.0 / rate for *_, rate in plan)  # the fastest period: the schedule's tick
    counts = {topic: 0 for topic, *_ in plan}
    start_wall = time.time()
    start, lateness, tick = time.monotonic(), [], 0
    while True:
        due = start + tick * base
        if due > start + seconds:
            break
        wait = due - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        lateness.append(time.monotonic() - due)
        stamp = time_to_msg(time.time())
        for topic, publisher, msg, rate in publishers:
            every = max(1, round(1.0 / (rate * base)))
            if tick % every == 0:
                msg.header.stamp = stamp
                publisher.publish(msg)
                counts[topic] += 1
        tick += 1
    elapsed, end_wall = time.monotonic() - start, time.time()
    for _, publisher, _, _ in publishers:
        publisher.wait_for_all_acked(Duration(seconds=30))
    lateness.sort()
    print(json.dumps({"counts": counts, "seconds": elapsed, "ticks": tick, "start_wall": start_wall, "end_wall": end_wall,
                      "lateness_p99_s": lateness[int(0.99 * (len(lateness) - 1))], "lateness_max_s": lateness[-1]}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


# --- one scenario: recorder + publisher -------------------------------------------------------

def bench(scenario: str, seconds: float, image_size: tuple[int, int], work: Path) -> str:
    bag = work / f"bag-{scenario}"
    topics = [topic for topic, *_ in topics_of(scenario, image_size)]
    recorder = subprocess.Popen([sys.executable, "-m", "hexapole_bag.recorder_node", "-o", str(bag), *topics],
                                stdout=open(work / f"recorder-{scenario}.log", "w"), stderr=subprocess.STDOUT)
    process = psutil.Process(recorder.pid)
    publisher = subprocess.Popen([sys.executable, "-m", __spec__.name, "--publisher", scenario, "--seconds", str(seconds),
                                  "--image-size", "x".join(map(str, image_size))], stdout=subprocess.PIPE, text=True)
    samples = []  # (time.time(), cpu user+system s, rss bytes)
    while publisher.poll() is None:
        try:
            cpu = process.cpu_times()
            samples.append((time.time(), cpu.user + cpu.system, process.memory_info().rss))
        except psutil.NoSuchProcess:
            break
        time.sleep(0.5)
    result = json.loads(publisher.stdout.read().strip().splitlines()[-1])
    io = process.io_counters() if hasattr(process, "io_counters") else None
    recorder.send_signal(signal.SIGINT)
    code = recorder.wait(timeout=120)
    if "error" in result or code != 0:
        raise RuntimeError(f"{scenario}: publisher {result.get('error', 'ok')}, recorder exit {code} "
                           f"(see {work / f'recorder-{scenario}.log'})")
    info = open_info(bag)
    size = sum(f.stat().st_size for f in info.files)
    published = result["counts"]
    rows = []
    for topic in topics:
        recorded = info.topics[topic].count if topic in info.topics else 0
        rows.append([topic, published[topic], recorded, published[topic] - recorded])
    total_published = sum(published.values())
    total_recorded = info.message_count
    rows.append(["**all**", total_published, total_recorded, total_published - total_recorded])

    # CPU and memory while the publisher published (not the start-up and discovery before)
    window = [s for s in samples if result["start_wall"] <= s[0] <= result["end_wall"]]
    cpu_percent = [100 * (c1 - c0) / (t1 - t0) for (t0, c0, _), (t1, c1, _) in zip(window, window[1:]) if t1 > t0]
    mean_cpu = 100 * (window[-1][1] - window[0][1]) / (window[-1][0] - window[0][0]) if len(window) > 1 else float("nan")
    rss_mb = [r / 2**20 for *_, r in window]
    span_s = (info.end_ns - info.start_ns) * 1e-9
    stats = [
        ["publishing time (s), ticks", f"{result['seconds']:.1f}, {result['ticks']}"],
        ["publisher lateness p99 / max (ms)", f"{result['lateness_p99_s'] * 1e3:.1f} / {result['lateness_max_s'] * 1e3:.1f}"],
        ["messages recorded per second", f"{total_recorded / result['seconds']:,.0f}"],
        ["bag size (MB), recorded time span (s)", f"{size / 1e6:.1f}, {span_s:.1f}"],
        ["disk throughput: bag bytes / publishing time (MB/s)", f"{size / 1e6 / result['seconds']:.2f}"],
        ["recorder write_bytes (MB, psutil io_counters)", f"{io.write_bytes / 1e6:.1f}" if io else "n/a"],
        ["recorder CPU, % of one core: mean / p95 of 0.5 s samples", f"{mean_cpu:.0f} / {sorted(cpu_percent)[int(0.95 * (len(cpu_percent) - 1))]:.0f}" if cpu_percent else "n/a"],
        ["recorder CPU per recorded message (us): mean CPU / messages per second",
         f"{mean_cpu / 100 / (total_recorded / result['seconds']) * 1e6:.1f}" if cpu_percent and total_recorded else "n/a"],
        ["recorder resident memory (MB): start / max / end", f"{rss_mb[0]:.0f} / {max(rss_mb):.0f} / {rss_mb[-1]:.0f}" if rss_mb else "n/a"],
    ]
    return "\n".join([f"#### {SCENARIOS[scenario]} ({seconds / 60:g} min)", "",
                      table(["topic", "published", "recorded", "lost"], rows), "", table(["quantity", "value"], stats)])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="benchmark-recorder", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=10.0, help="recording time per scenario (default 10)")
    parser.add_argument("--quick", action="store_true", help="30 s per scenario instead")
    parser.add_argument("--only", choices=tuple(SCENARIOS), action="append", help="run only this scenario (may be repeated)")
    parser.add_argument("--image-size", default="256x256", help="WIDTHxHEIGHT of the mono8 images (default 256x256)")
    parser.add_argument("--work-dir", type=Path, help="keep the bags and logs here (default: a temporary directory, removed)")
    parser.add_argument("--publisher", choices=tuple(SCENARIOS), help=argparse.SUPPRESS)  # internal: the load process
    parser.add_argument("--seconds", type=float, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    image_size = tuple(int(v) for v in args.image_size.lower().split("x"))
    if args.publisher:
        return run_publisher(args.publisher, args.seconds, image_size)
    seconds = 30.0 if args.quick else args.minutes * 60
    if psutil is None:
        print("benchmark-recorder: needs psutil (packages/test.txt); run scripts/setup", file=sys.stderr)
        return 2
    print_header("benchmark-recorder", argv)
    print(f"- images: {image_size[0]}x{image_size[1]} mono8 ({image_size[0] * image_size[1] / 1024:.0f} KiB); all topics "
          "reliable, keep-last 1000 (CONTROL_QOS); the recorder with its defaults (chunks of at most 1 MiB or 1 s)", flush=True)
    with work_directory(args.work_dir, "hexapole-benchmark-recorder-", "benchmark-recorder", "bags and logs") as work:
        for scenario in args.only or list(SCENARIOS):
            print("\n" + bench(scenario, seconds, image_size, work), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
