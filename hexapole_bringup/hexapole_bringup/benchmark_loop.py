"""Benchmark the control loop: offline loop, lock-step graph, real-time graph (issue 2).

Prints Markdown: the machine and date, then one table per measurement. Nothing
is asserted; the numbers are for reading (docs/benchmarks.md keeps a run).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import re
import subprocess
import sys
import threading
import time
from contextlib import nullcontext
from pathlib import Path

import numpy as np
import rclpy
from scipy.linalg import solve_discrete_lyapunov
from geometry_msgs.msg import PointStamped
from hexapole_msgs.msg import BeadPosition, CoilCurrents, ControllerStatus
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

from hexapole_common import realtime_scheduling
from hexapole_common.parameters_file import node_parameters, write_with_overrides
from hexapole_common.ros_conventions import (
    CONTROL_QOS, TOPIC_APPLIED, TOPIC_BEAD_POSITION, TOPIC_COMMAND, TOPIC_CONTROLLER_STATUS, TOPIC_TRUE_POSITION, msg_to_ns, msg_to_time, point_to_array, stamp_key,
)
from hexapole_control import controller_parameters
from hexapole_control.controllers import DELAY_MODELS
from hexapole_control.servo import LAW_HISTORIES
from hexapole_control.bead import BeadProperties
from hexapole_control.actuator_geometry import ROTATION_ACTUATION_TO_MEASUREMENT
from hexapole_control.closed_loop_theory import (
    jump_linear_loop, measurement_frame_mode_sequence_statistics, mode_sequence_monte_carlo, random_delay_statistics,
)
from hexapole_sim import simulator_parameters
from hexapole_sim.closed_loop import run_offline_loop
from hexapole_sim.loop_theory import expected_loop, loop_model
from hexapole_bringup import hypervisor_steal, loop_profile, machine_stops, realtime_modes
from hexapole_bringup.benchmark_common import print_header, table, work_directory
from hexapole_bringup.topic_collector import TopicCollector
from hexapole_bringup.graph import (
    COIL_OUTPUT, CONTROLLER, SIMULATOR, TRACKER, Graph, _die_with_parent, add_realtime_arguments, graph_params_file, realtime_options,
)

try:
    import psutil  # a test dependency (packages/test.txt): the node processes' CPU time and memory
except ImportError:
    psutil = None

DESCRIPTION = """\
Benchmark the hexapole control loop and print Markdown tables:
  1. offline loop (hexapole_sim.closed_loop.run_offline_loop) steps/s for 1, 16 and 128 beads;
  2. lock-step graph (simulator, controller, coil output as processes) frames/s;
  3. real-time graph at 200 Hz: latency, missed deadlines, tick rate and jitter.
With --camera Z_MODEL, 2 and 3 run through images (simulator camera, tracker node, controller, coil output).

Run it from the repository (scripts/benchmark-loop sets up and sources the workspace itself;
`ros2 run hexapole_bringup benchmark-loop` runs the same in a sourced shell):
    export ROS_DOMAIN_ID=77          # optional: a free domain; otherwise one in 1..101 is picked at random
    scripts/benchmark-loop [--quick]
"""


# --- helpers -----------------------------------------------------------------

def percentiles(values, qs=(50, 99, 100)) -> list[float]:
    """The qs-th percentiles of values (NaN for each when there are none)."""
    values = np.asarray(values, dtype=float)
    return [float(np.percentile(values, q)) for q in qs] if values.size else [float("nan")] * len(qs)


def write_params(path: Path, simulator_overrides: dict) -> Path:
    """The installed graph parameters with simulator overrides (as tests/integration/conftest.py's params_file does)."""
    return write_with_overrides(graph_params_file(), {SIMULATOR: simulator_overrides}, path)


# --- 1. offline loop ----------------------------------------------------------

def bench_offline(steps: int, repeats: int, batches=(1, 16, 128)) -> str:
    limit = controller_parameters.DEFAULTS["max_current_a"]  # = the coil output node's default current_limit_a
    rows = []
    for batch in batches:
        times = []
        for _ in range(repeats):
            plant = simulator_parameters.make_plant(simulator_parameters.DEFAULTS, batch=batch)
            servo = controller_parameters.make_servo(controller_parameters.DEFAULTS)
            started = time.perf_counter()
            run_offline_loop(plant, servo, steps, current_limit_a=limit)
            times.append(time.perf_counter() - started)
        median = float(np.median(times))
        rows.append([batch, steps, f"{median:.3f}", f"{min(times):.3f} .. {max(times):.3f}", f"{steps / median:,.0f}",
                     f"{steps * batch / median:,.0f}", f"{steps / median * 0.005:.1f}"])
    return "\n".join([
        f"#### 1. Offline loop (run_offline_loop, default plant and servo; median of {repeats} runs of {steps} steps)",
        "",
        table(["beads", "steps", "median time (s)", "range (s)", "steps/s", "bead-steps/s", "x real time (200 steps/s)"], rows),
    ])


# --- 2. lock-step graph --------------------------------------------------------

MAX_TICKS_LINE = re.compile(r"max_ticks reached: (\d+) ticks, (\d+) missed deadlines")


PIPELINES = {
    "after": {},
    "before": {SIMULATOR: {"camera_render_ahead": "false"}, TRACKER: {"use_sim_time": "true"}},
}
"""--pipeline: node overrides of the lock-step graph through images. 'before' is the graph before the pipelined frame
(each image rendered at its own tick, the tracker reading /clock); 'after' the nodes' defaults."""


def camera_graph(z_model: str | None, pipeline: str = "after") -> dict:
    """Graph keyword arguments: with a z model, the simulator's camera backend and the tracker node (with the
    overrides of PIPELINES[pipeline])."""
    if not z_model:
        return {}
    overrides = {name: dict(values) for name, values in PIPELINES[pipeline].items()}
    overrides.setdefault(TRACKER, {})["z_model_file"] = str(Path(z_model).resolve())
    return {"overrides": overrides, "with_tracker": True}


def bench_lockstep(frames: int, work: Path, z_model: str | None = None, renderer: str = "table", executor: str | None = None,
                   pipeline: str = "after") -> str:
    overrides = {"max_ticks": frames, "min_position_subscribers": 3, **({"camera_renderer": renderer} if z_model else {})}
    params = write_params(work / "lockstep.yaml", overrides)
    log_dir = work / (f"lockstep-camera-{renderer}-{executor or 'default'}-{pipeline}-logs" if z_model else f"lockstep-{executor or 'default'}-logs")
    probe = TopicCollector("benchmark_lockstep_probe")
    positions = probe.collect(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
    graph = Graph(params, log_dir, time_mode="lockstep", executor=executor, **camera_graph(z_model, pipeline))
    started = time.time()
    graph.start()
    sim_log = graph.nodes[SIMULATOR].log_path
    log_checked = [0.0]

    def finished() -> bool:  # the simulator logged max_ticks (looked at twice a second) or the probe has all frames
        if len(positions) >= frames:
            return True
        if time.monotonic() - log_checked[0] < 0.5:
            return False
        log_checked[0] = time.monotonic()
        return sim_log.exists() and MAX_TICKS_LINE.search(sim_log.read_text()) is not None

    try:
        probe.wait_for(lambda: len(positions) >= 1, 90, "the first lock-step frame")
        cpu_first, frames_first = node_usage(graph), len(positions)
        # worst case every tick waits answer_timeout_s = 0.2 s: be generous, this is no timing assertion
        probe.wait_for(finished, 90 + frames * 0.25, lambda: f"{frames} lock-step frames (got {len(positions)})")
        cpu_last, frames_last = node_usage(graph), len(positions)
        probe.wait_for(lambda: sim_log.exists() and MAX_TICKS_LINE.search(sim_log.read_text()), 30, "the simulator's max_ticks log line")
    finally:
        graph.stop()
        probe.close()
    counted = max(frames_last - frames_first, 1)
    cpu_rows = [[name, f"{(cpu_last[name][1] - cpu_first[name][1]) / counted * 1e3:.2f}"] for name in graph.nodes]
    match = MAX_TICKS_LINE.search(sim_log.read_text())
    got = min(len(positions), frames)  # fewer than N: the probe missed frames (the simulator waits only for matching)
    receipt = probe.receive_times[TOPIC_BEAD_POSITION]  # time.time() at the probe
    first, last = receipt[0], receipt[got - 1]
    rate = (got - 1) / (last - first)
    row = [f"{got} of {frames}", f"{first - started:.2f}", f"{last - first:.3f}", f"{rate:,.0f}", f"{rate * 0.005:.2f}",
           f"{match.group(2)} (of {match.group(1)} ticks)"]
    what = (f"through images, {renderer} renderer, pipeline {pipeline}: simulator camera, tracker, controller, coil output" if z_model
            else "3 node processes")
    return "\n".join([
        f"#### 2. Lock-step graph ({what} + probe; executor {executor or 'default (events)'}; config/graph.yaml, max_ticks = {frames}; "
        f"load average at end {' / '.join(f'{x:.2f}' for x in os.getloadavg())})",
        "",
        table(["frames received", "start to first frame (s)", "first to last frame (s)", "frames/s", "x real time (200 frames/s)",
               "missed deadlines (simulator log)"], [row]),
        "",
        f"CPU time per frame of each node process (user + system, over {counted} frames; wall time per frame "
        f"{1e3 / rate:.2f} ms):",
        "",
        table(["node", "CPU ms per frame"], cpu_rows),
    ])


# --- 2b. where a lock-step frame's time goes ------------------------------------

PROFILE_COLUMNS = ("executor", "rcl wait", "take", "publish", "node's own Python (callbacks, messages)")


def bench_profile(frames: int, work: Path, z_model: str | None = None, executor: str | None = None, pipeline: str = "after") -> str:
    """The lock-step graph with every node run under hexapole_bringup.loop_profile: CPU ms per frame of each node in its
    executor, DDS calls, own Python and pure core, and the rest (threads and code not wrapped: DDS's own threads, the
    simulator's loop thread outside its calls, garbage collection) from the process's CPU time."""
    overrides = {"max_ticks": frames, "min_position_subscribers": 3}
    label = f"{f'camera-{pipeline}' if z_model else 'position'}-{executor or 'default'}"
    params = write_params(work / f"profile-{label}.yaml", overrides)
    graph = Graph(params, work / f"profile-{label}-logs", time_mode="lockstep", executor=executor, **camera_graph(z_model, pipeline))
    accounts = {}
    for name, node in graph.nodes.items():
        accounts[name] = work / f"profile-{label}-{name}.json"
        accounts[name].unlink(missing_ok=True)
        at = node.command.index("-m")
        node.command[at:at + 2] = ["-m", "hexapole_bringup.loop_profile", str(accounts[name]), node.command[at + 1]]
    probe = TopicCollector("benchmark_profile_probe")
    positions = probe.collect(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
    graph.start()
    sim_log = graph.nodes[SIMULATOR].log_path
    try:
        probe.wait_for(lambda: len(positions) >= 1, 90, "the first lock-step frame")
        cpu_first, frames_first, wall_first = node_usage(graph), len(positions), time.monotonic()
        probe.wait_for(lambda: sim_log.exists() and MAX_TICKS_LINE.search(sim_log.read_text()), 90 + frames * 0.25, "the simulator's max_ticks log line")
        cpu_last, frames_last, wall_last = node_usage(graph), len(positions), time.monotonic()
    finally:
        graph.stop()
        probe.close()
    counted = max(frames_last - frames_first, 1)
    rows, numbers = [], []
    for name, path in accounts.items():
        per_frame = loop_profile.summary(json.loads(path.read_text()), frames) if path.exists() else {}
        cores = {k[len("core: "):]: v for k, v in per_frame.items() if k.startswith("core: ")}
        total = (cpu_last[name][1] - cpu_first[name][1]) / counted * 1e3
        values = [total, *(per_frame.get(c, 0.0) for c in PROFILE_COLUMNS), sum(cores.values()), total - sum(per_frame.values())]
        numbers.append(values)
        rows.append([name, *(f"{v:.2f}" for v in values[:-2]), " + ".join(f"{k} {v:.2f}" for k, v in cores.items()) or "-",
                     f"{values[-1]:.2f}"])
    sums = np.sum(numbers, axis=0)
    rows.append(["sum", *(f"{v:.2f}" for v in sums[:-2]), f"{sums[-2]:.2f}", f"{sums[-1]:.2f}"])
    rate = (frames_last - frames_first) / max(wall_last - wall_first, 1e-9)
    return "\n".join([
        f"#### 2b. Where a lock-step frame's CPU time goes ({f'through images, pipeline {pipeline}' if z_model else 'position backend'}; executor "
        f"{executor or 'default (events)'}; {frames} frames, {rate:,.0f} frames/s under the profiler; load average at end "
        f"{' / '.join(f'{x:.2f}' for x in os.getloadavg())})",
        "",
        table(["node", "CPU ms per frame", *PROFILE_COLUMNS, "core", "rest (DDS threads, loop thread, gc)"], rows),
    ])


# --- 3. real-time graph --------------------------------------------------------

def node_usage(graph) -> dict:
    """Resident memory (bytes) and CPU time (s) of each node process, now."""
    usage = {}
    for name, node in graph.nodes.items():
        try:
            proc = psutil.Process(node.process.pid)
            cpu = proc.cpu_times()
            usage[name] = (proc.memory_info().rss, cpu.user + cpu.system)
        except (psutil.Error, AttributeError):
            usage[name] = (float("nan"), float("nan"))
    return usage


def law_variant(entry: str) -> tuple[str, str]:
    """'fixed', 'measured' or 'measured:commanded' -> (delay_model, law_history) of the controller (default history 'applied')."""
    delay_model, _, law_history = entry.partition(":")
    return delay_model, law_history or controller_parameters.DEFAULTS["law_history"]


class RunawayGuard:
    """Ends a SCHED_FIFO run that starves the machine: nodes at FIFO priority that want more CPU than there is (images
    rendered faster than 2 cores can) leave nothing to normal processes, nor to this probe one priority below them,
    so the run would never end. A thread of this process, at a priority above the nodes', sleeps through the run's
    longest expected length and, if the run is still going, kills the graph's nodes (SIGKILL) and says so."""

    def __init__(self, graph: Graph, fifo_priority: int, limit_s: float) -> None:
        self.graph, self.priority, self.limit_s, self.tripped = graph, min(int(fifo_priority) + 1, os.sched_get_priority_max(os.SCHED_FIFO)), limit_s, False
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="runaway-guard", daemon=True)

    def _watch(self) -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))  # this thread only (Linux)
        except OSError:
            pass  # the nodes could not get FIFO either: nothing can starve this process
        if not self._done.wait(self.limit_s):
            self.tripped = True
            print(f"benchmark-loop: the SCHED_FIFO run was still going after {self.limit_s:.0f} s (the nodes starve the machine): "
                  "its nodes were killed", file=sys.stderr, flush=True)
            for name in self.graph.nodes:
                self.graph.kill(name)

    def __enter__(self) -> "RunawayGuard":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._done.set()
        self._thread.join(timeout=5)


def probe_options(realtime) -> realtime_scheduling.RealtimeOptions:
    """The probe's scheduling while a real-time loop runs: one priority below the nodes, and on the CPUs the nodes were
    not pinned to, if any are left (its bursts, 3 messages a tick, then never share the loop's CPU, whose real-time
    share the kernel caps: sched_rt_runtime_us)."""
    others = tuple(sorted(os.sched_getaffinity(0) - set(realtime.cpus))) if realtime.cpus else ()
    return realtime_scheduling.RealtimeOptions(max(1, realtime.fifo_priority - 1), cpus=others)


def bench_realtime(seconds: float, warmup_s: float, work: Path, sample_time_s: float = 0.005, z_model: str | None = None,
                   delay_model: str = "fixed", realtime=None, executor: str | None = None) -> str:
    label = delay_model.replace(":", "-")
    delay_model, law_history = law_variant(delay_model)
    # the loop at another rate: the same timing scaled (exposure = t_s, optimal MV gain, watchdog looks every t_s)
    params = write_with_overrides(graph_params_file(), {
        "/**": {"sample_time_s": sample_time_s},
        SIMULATOR: {"exposure_time_s": sample_time_s},
        CONTROLLER: {"minimum_variance_gain_n_per_m": BeadProperties().drag_n_s_per_m / (3 * sample_time_s), "delay_model": delay_model,
                     "law_history": law_history},
        COIL_OUTPUT: {"watchdog_period_s": sample_time_s},
    }, work / f"realtime-{sample_time_s * 1e3:g}ms-{label}.yaml")
    sim = node_parameters(params, SIMULATOR, simulator_parameters.DEFAULTS)
    ts, delay = sim["sample_time_s"], int(sim["measurement_delay_steps"])
    probe = TopicCollector("benchmark_realtime_probe")
    positions = probe.collect(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
    applied = probe.collect(CoilCurrents, TOPIC_APPLIED, CONTROL_QOS)
    probe.collect(CoilCurrents, TOPIC_COMMAND, CONTROL_QOS)  # the controller's answers: which hop a late answer lost its time in
    probe.collect(ControllerStatus, TOPIC_CONTROLLER_STATUS, CONTROL_QOS)  # and how long the controller's callback took
    truth = probe.collect(PointStamped, TOPIC_TRUE_POSITION, CONTROL_QOS)
    graph = Graph(params, work / f"realtime-{'camera-' if z_model else ''}logs-{sample_time_s * 1e3:g}ms-{label}-{executor or 'default'}", time_mode="realtime",
                  realtime=realtime, executor=executor, **camera_graph(z_model))
    guarded = realtime is not None and bool(realtime.fifo_priority)
    guard = RunawayGuard(graph, realtime.fifo_priority, 150 + warmup_s + seconds) if guarded else nullcontext()
    steal = hypervisor_steal.StealSampler().start()  # the host's share of each CPU (a VM's late frames may be its)
    stops = machine_stops.MachineStopProbe().start() if guarded else None  # stops of the whole machine (SCHED_FIFO 99)
    graph.start()
    try:
        if guarded:  # only now: the nodes were forked at this process's normal policy (a node builds itself, then applies its own)
            realtime_scheduling.apply(probe_options(realtime))
        with guard:
            def loop_closed() -> bool:  # some applied current answers a frame the probe saw
                seen = {stamp_key(m.header.stamp) for m in positions[-50:]}
                return any(stamp_key(m.measurement_stamp) in seen for m in applied[-50:])

            probe.wait_for(loop_closed, 90, "the real-time loop to close (an applied current answering a frame)")
            window_start = time.time() + warmup_s
            window_end = window_start + seconds
            probe.wait_for(lambda: time.time() > window_start, warmup_s + 5, "the start of the window")
            usage_start, wall_start = node_usage(graph), time.monotonic()
            probe.wait_for(lambda: time.time() > window_end, seconds + 30, "the end of the window")
            usage_end, wall_end = node_usage(graph), time.monotonic()
            probe.wait_for(lambda: time.time() > window_end + 0.5, 5, "the last answers")
    finally:
        if guarded:
            realtime_scheduling.restore_normal()
        graph.stop()
        probe.close()
        steal.stop()
        if stops is not None:
            stops.stop()
    positions, applied, commands, status, truth = (probe.received(topic) for topic in (
        TOPIC_BEAD_POSITION, TOPIC_APPLIED, TOPIC_COMMAND, TOPIC_CONTROLLER_STATUS, TOPIC_TRUE_POSITION))
    raw_path = graph.log_dir.with_suffix(".npz")
    save_raw(raw_path, positions, applied, truth, window_start, window_end, ts, delay, params, delay_model, law_history, commands, status)
    raw = load_raw(raw_path)  # the window rows below come from the saved arrays, as `--analyse` recomputes them

    frames = [(t, m) for t, m in positions if window_start <= t < window_end]
    answers = {}
    for t, m in applied:
        answers.setdefault(stamp_key(m.measurement_stamp), (t, msg_to_time(m.header.stamp)))
    # Frame n's stamp is the simulator's wall time at tick n (time.time() in its timer callback).
    tick_time = {m.frame_index: msg_to_time(m.header.stamp) for _, m in positions}

    rx_latency, stamp_latency, unanswered, late, sim_missed, sim_known, late_times = [], [], 0, 0, 0, 0, []
    for t, m in frames:
        key = stamp_key(m.header.stamp)
        if key not in answers:
            unanswered += 1
            late_times.append(t)
        else:
            t_rx, t_stamp = answers[key]
            rx_latency.append(t_rx - t)
            stamp_latency.append(t_stamp - t)
            if (t_rx - t) > ts:
                late += 1
                late_times.append(t)
        # The simulator's deadline: frame n goes out at tick n + d and must be answered by tick n + d + 1. Through
        # images frame_index counts the tracker's images, so the tick is estimated from the stamp (d + 1 periods later).
        deadline = (msg_to_time(m.header.stamp) + (delay + 1) * ts) if z_model else tick_time.get(m.frame_index + delay + 1)
        if deadline is not None:
            sim_known += 1
            sim_missed += key not in answers or answers[key][1] >= deadline
    n = len(frames)
    receipt = np.array([t for t, _ in frames])
    intervals_ms = np.diff(receipt) * 1e3
    tick_intervals_ms = np.diff([msg_to_time(m.header.stamp) for _, m in frames]) * 1e3
    measured = np.array([point_to_array(m.position) for _, m in frames]) * 1e9
    safe_events = sum(1 for t, m in applied if window_start <= t < window_end and m.safe_state)
    fmt = lambda values: " / ".join(f"{v:.2f}" for v in values)  # noqa: E731
    missed = unanswered + late
    rows = [
        ["window (s), after warm-up (s)", f"{seconds:g}, {warmup_s:g}"],
        ["frames received", n],
        ["achieved tick rate (frames received / window), frames/s", f"{n / seconds:.1f} (target {1 / ts:g})"],
        ["inter-frame interval at the probe p50 / p99 / max (ms)", fmt(percentiles(intervals_ms))],
        ["simulator tick interval (frame stamps) p50 / p99 / max (ms)", fmt(percentiles(tick_intervals_ms))],
        ["latency: applied receipt - position receipt, p50 / p99 / max (ms)", fmt(percentiles(np.array(rx_latency) * 1e3))],
        ["latency: applied header.stamp - position receipt, p50 / p99 / max (ms)", fmt(percentiles(np.array(stamp_latency) * 1e3))],
        ["frames answered (applied with that measurement_stamp)", f"{n - unanswered} ({(n - unanswered) / max(n, 1):.1%})"],
        [f"missed deadlines: no answer within {ts * 1e3:g} ms of the position's receipt",
         f"{missed} ({missed / max(n, 1):.1%}; {unanswered} never answered)"],
        ["missed deadlines by the simulator's clock: answer stamped at or after its next tick",
         f"{sim_missed} of {sim_known} ({sim_missed / max(sim_known, 1):.1%})"],
        ["safe-state messages of the coil output in the window (watchdog)", safe_events],
        *steal_rows(steal, window_start, window_end, late_times, realtime),
        *stop_rows(stops, window_start, window_end, late_times),
        *hop_rows(raw),
        ["bead position std x / y / z over the window (nm)", " / ".join(f"{v:.0f}" for v in measured.std(axis=0)) if n else "-"],
        *analysed_at_normal_priority(lambda: delay_rows(raw, params, delay_model, law_history)),
    ]
    node_rows = [[name, f"{usage_start[name][0] / 2**20:.1f}", f"{usage_end[name][0] / 2**20:.1f}",
                  f"{(usage_end[name][1] - usage_start[name][1]) / (wall_end - wall_start):.1%}"] for name in usage_start]
    return "\n".join([
        f"#### 3. Real-time graph ({1 / ts:g} Hz wall-clock timer; delay_model {delay_model}"
        f"{', law_history ' + law_history if delay_model == 'measured' else ''}; "
        f"{'real-time options ' + realtime.to_env() + '; ' if realtime is not None and realtime.any else ''}"
        f"{'executor ' + executor + '; ' if executor else ''}"
        f"load average at end {' / '.join(f'{x:.2f}' for x in os.getloadavg())}; "
        f"{'through images: simulator camera, tracker, controller, coil output' if z_model else '3 node processes'} + probe; "
        f"config/graph.yaml, t_s = {ts * 1e3:g} ms)",
        "",
        table(["quantity", "value"], rows),
        "",
        table(["node", "resident memory at window start (MiB)", "at window end (MiB)", "CPU over the window (one core = 100 %)"], node_rows),
    ])


STEAL_NEAR_S = 0.1  # a late frame within this of a steal sample on the loop's CPUs is counted as near it


def steal_rows(steal: hypervisor_steal.StealSampler, window_start: float, window_end: float, late_times: list[float], realtime) -> list[list]:
    """Rows: the host's steal time per CPU over the window, and how many late frames lie near a steal sample on the
    CPUs the nodes run on (all CPUs when they are not pinned)."""
    if not steal.available:
        return [["time the VM's host took (steal, /proc/stat)", "not reported by this kernel"]]
    events = steal.in_window(window_start, window_end)
    cpus = sorted(set(range(os.cpu_count() or 1)) | {e.cpu for e in events})
    loop_cpus = set(realtime.cpus) if realtime is not None and realtime.cpus else set(cpus)
    near = hypervisor_steal.late_near_steal(late_times, events, loop_cpus, STEAL_NEAR_S)
    return [["time the VM's host took (steal, /proc/stat; 10 ms resolution)", hypervisor_steal.summary(events, cpus, window_end - window_start, steal.period_s)],
            [f"late or unanswered frames within {STEAL_NEAR_S * 1e3:g} ms of a steal sample on cpu {', '.join(map(str, sorted(loop_cpus)))}",
             f"{near} of {len(late_times)}"]]


def stop_rows(probe: machine_stops.MachineStopProbe | None, window_start: float, window_end: float, late_times: list[float]) -> list[list]:
    """Rows: the stops of the whole machine in the window (a SCHED_FIFO 99 sleeper on every CPU woke late at once), and
    how many late or unanswered frames lie near one; nothing without --fifo-priority (the sleepers need SCHED_FIFO)."""
    if probe is None:
        return []
    label = f"stops of the whole machine (a SCHED_FIFO {probe.priority} sleeper on every CPU woke over {probe.gap_s * 1e3:g} ms late at once)"
    if probe.refused:
        return [[label, f"not measured: {probe.refused}"]]
    inside = [stop for stop in machine_stops.machine_stops(probe.gaps, probe.cpus) if window_start <= stop.wall_time_s < window_end]
    longest = max((stop.gap_s for stop in inside), default=0.0)
    return [[label, f"{len(inside)}" + (f", longest {longest * 1e3:.1f} ms" if inside else "")],
            [f"late or unanswered frames within {STEAL_NEAR_S * 1e3:g} ms of a machine stop",
             f"{machine_stops.late_near(late_times, inside, STEAL_NEAR_S)} of {len(late_times)}"]]


def save_raw(path: Path, positions, applied, truth, window_start: float, window_end: float, ts: float, delay: int, params: Path,
             delay_model: str, law_history: str, commands=(), status=()) -> None:
    """The probe's messages of a real-time run as arrays (stamps in integer ns, receipts in s of time.time()), so a run's
    tables can be recomputed: frames (receipt, stamp, frame index, position), applied currents (receipt, stamp,
    measurement stamp, safe state), truth (receipt, stamp, position), and the controller's commands (receipt, stamp:
    the controller's clock when it took the frame, measurement stamp), which tell the hop a late answer lost its time in,
    and the controller's status (stamp, seconds its callback took)."""
    np.savez_compressed(
        path, window_s=np.array([window_start, window_end]), sample_time_s=ts, delay_steps=delay, params_file=str(Path(params).resolve()),
        delay_model=delay_model, law_history=law_history,
        frame_receipt_s=np.array([t for t, _ in positions]), frame_stamp_ns=np.array([msg_to_ns(m.header.stamp) for _, m in positions], dtype=np.int64),
        frame_index=np.array([m.frame_index for _, m in positions], dtype=np.int64),
        frame_position_m=np.array([point_to_array(m.position) for _, m in positions]).reshape(-1, 3),
        applied_receipt_s=np.array([t for t, _ in applied]), applied_stamp_ns=np.array([msg_to_ns(m.header.stamp) for _, m in applied], dtype=np.int64),
        applied_measurement_stamp_ns=np.array([msg_to_ns(m.measurement_stamp) for _, m in applied], dtype=np.int64),
        applied_safe_state=np.array([bool(m.safe_state) for _, m in applied]),
        applied_currents_a=np.array([list(m.currents_a) for _, m in applied]).reshape(-1, 6),
        truth_receipt_s=np.array([t for t, _ in truth]), truth_stamp_ns=np.array([msg_to_ns(m.header.stamp) for _, m in truth], dtype=np.int64),
        truth_position_m=np.array([point_to_array(m.point) for _, m in truth]).reshape(-1, 3),
        command_receipt_s=np.array([t for t, _ in commands]), command_stamp_ns=np.array([msg_to_ns(m.header.stamp) for _, m in commands], dtype=np.int64),
        command_measurement_stamp_ns=np.array([msg_to_ns(m.measurement_stamp) for _, m in commands], dtype=np.int64),
        status_stamp_ns=np.array([msg_to_ns(m.header.stamp) for _, m in status], dtype=np.int64),
        status_compute_time_s=np.array([m.compute_time_s for _, m in status]))


def analysed_at_normal_priority(compute):
    """compute() with this thread at normal priority (SCHED_OTHER), then its policy restored: the theory of a long
    run takes a minute of CPU, which at the probe's SCHED_FIFO would starve everything else on its CPU."""
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    if policy == os.SCHED_OTHER:
        return compute()
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    try:
        return compute()
    finally:
        os.sched_setscheduler(0, policy, param)


def load_raw(path: Path) -> dict:
    """A run's arrays as save_raw wrote them (numpy arrays; scalars as numbers, strings as str)."""
    with np.load(path) as data:
        return {k: (data[k].item() if data[k].ndim == 0 else data[k]) for k in data.files}


def delay_rows(raw: dict, params: Path, delay_model: str, law_history: str) -> list[list]:
    """What the plant really got over the window and the true position's std against the exact theory of it.

    The plant step of each tick in the window gets its mode from the stamps (hexapole_bringup.realtime_modes: the
    command of the frame d ticks back, the current of the tick before held, or zero); the theory is the exact
    second moment along that sequence of modes, in its order (closed_loop_theory.measurement_frame_mode_sequence_
    statistics), for the law that ran; the i.i.d. theory of the same shares is shown beside it (not exact when the
    late ticks come in runs)."""
    p_sim = node_parameters(params, SIMULATOR, simulator_parameters.DEFAULTS)
    p_ctrl = node_parameters(params, CONTROLLER, controller_parameters.DEFAULTS)
    window_start, window_end = raw["window_s"]
    ticks = np.union1d(raw["truth_stamp_ns"], raw["frame_stamp_ns"])
    zero = raw["applied_safe_state"] | np.all(raw["applied_currents_a"] == 0.0, axis=1)
    modes = realtime_modes.tick_modes(ticks, raw["applied_stamp_ns"], raw["applied_measurement_stamp_ns"], zero, p_sim["input_timeout_s"],
                                      int(p_sim["measurement_delay_steps"]), int(p_ctrl["max_delay_steps"]))
    in_window = (ticks >= window_start * 1e9) & (ticks < window_end * 1e9)
    sequence = [m for m, inside in zip(modes, in_window) if inside]
    truth_in = (raw["truth_receipt_s"] >= window_start) & (raw["truth_receipt_s"] < window_end)
    true = raw["truth_position_m"][truth_in] * 1e9
    if not sequence or true.size == 0:
        return [["modes / true std", "-"]]
    shares = realtime_modes.mode_shares(sequence)
    kappa = controller_parameters.make_inverse_model(p_ctrl).anti_spring_n_per_m()
    model = loop_model(p_sim, p_ctrl, anti_spring_n_per_m=kappa)
    noise, std = p_sim["measurement_noise_m"], true.std(axis=0)

    def theory(compute) -> tuple[str, str]:
        try:
            _, cov_x = compute()
        except ValueError as error:  # the paper's law under many late ticks is not mean-square stable
            return f"none ({error})", "-"
        expected = np.sqrt(np.diag(cov_x)) * 1e9
        return " / ".join(f"{v:.1f}" for v in expected), " / ".join(f"{r:+.1%}" for r in std / expected - 1)

    exact, exact_ratio = theory(lambda: measurement_frame_mode_sequence_statistics(
        model, kappa, noise, ROTATION_ACTUATION_TO_MEASUREMENT, sequence, delay_model, law_history))
    def iid_axis_mean():  # one axis, the axis-mean model: the three axes' Kronecker system is too large for delays up to 10
        std_m = random_delay_statistics(loop_model(p_sim, p_ctrl), shares, delay_model, law_history=law_history).true_std_m
        return None, np.eye(3) * std_m ** 2

    iid, iid_ratio = theory(iid_axis_mean)
    error = expected_loop(p_sim, p_ctrl).std_standard_error_m(len(true)) / model_std(p_sim, p_ctrl)
    spread = sequence_spread(loop_model(p_sim, p_ctrl), sequence, delay_model, law_history)
    longest = max((len(list(run)) for mode, run in itertools.groupby(sequence) if mode[1] != realtime_modes.COMMAND), default=0)
    return [
        ["the plant's ticks in the window: command by delay (ticks from exposure to action), held, zero (simulator's clock)",
         f"{len(sequence)} ticks; " + realtime_modes.describe(shares)],
        ["longest run of ticks without a new command (held or zero)", longest],
        ["true position std x / y / z over the window (nm, simulator truth)", " / ".join(f"{v:.1f}" for v in std)],
        [f"theory of the true std along that sequence of ticks, exact ({delay_model} law, history {law_history}; nm)", exact],
        ["true std against that theory (standard error of a std over these samples, nominal loop: "
         f"{error:.1%})", exact_ratio],
        [f"spread (1 sd) of one run's true std along this sequence, Monte Carlo of {SPREAD_RUNS} runs (axis-mean model)", spread],
        ["i.i.d. theory of the same shares (axis-mean model, nm); true std against it", f"{iid}; {iid_ratio}"],
    ]


def hop_rows(raw: dict) -> list[list]:
    """Where the answers' time went, per hop, from the stamps of a saved run (save_raw): from a frame's tick (its
    exposure stamp + d t_s, when the simulator publishes it) to the controller's command stamp (its clock when it took
    the frame), and from there to the coil output's applied stamp; for all frames of the window and for the late ones
    (no answer, or one stamped at or after the next tick). A late hop says which process fell behind; both late
    together with the simulator's ticks on time, that the CPU they share was short."""
    if "command_stamp_ns" not in raw:  # runs saved before the commands were
        return []
    ts_ns, delay = round(raw["sample_time_s"] * 1e9), int(raw["delay_steps"])
    window_start, window_end = raw["window_s"]
    inside = (raw["frame_receipt_s"] >= window_start) & (raw["frame_receipt_s"] < window_end)
    stamps = raw["frame_stamp_ns"][inside]
    if stamps.size == 0:
        return []

    def first_by_measurement(measured, stamp):  # the first answer to each frame, as the probe received them
        keys, first = np.unique(measured, return_index=True)
        return dict(zip(keys.tolist(), stamp[first].tolist()))

    commanded = first_by_measurement(raw["command_measurement_stamp_ns"], raw["command_stamp_ns"])
    applied = first_by_measurement(raw["applied_measurement_stamp_ns"], raw["applied_stamp_ns"])
    tick = stamps + delay * ts_ns
    to_controller = np.array([commanded.get(int(s), np.nan) for s in stamps]) - tick
    answer = np.array([applied.get(int(s), np.nan) for s in stamps]) - tick
    to_output = answer - to_controller
    late = ~(answer < ts_ns)  # unanswered (nan) or at or after the next tick

    def spread(values) -> str:
        values = values[np.isfinite(values)] * 1e-6
        return " / ".join(f"{v:.2f}" for v in np.percentile(values, [50, 99])) if values.size else "-"

    return [["hops: tick -> controller took the frame; controller -> coil output applied, p50 / p99 (ms), all frames",
             f"{spread(to_controller)}; {spread(to_output)}"],
            [f"... the {int(late.sum())} late frames ({int(np.sum(~np.isfinite(to_controller[late])))} without a command)",
             f"{spread(to_controller[late])}; {spread(to_output[late])}" if late.any() else "-"]]


SPREAD_RUNS = 200


def sequence_spread(model, sequence, delay_model: str, law_history: str) -> str:
    """How far one run's sample std falls from the theory along its own sequence of modes by chance: the relative
    spread (1 sd) of the sample std over SPREAD_RUNS Monte Carlo runs of the one-axis loop along that sequence
    (closed_loop_theory.mode_sequence_monte_carlo, fixed seed). Rare long runs of faults make it much wider than
    the nominal loop's standard error."""
    modes = sorted(set(sequence), key=str)
    loop = jump_linear_loop(model, {d for d, _ in modes}, delay_model, sorted({o for _, o in modes}), law_history)
    start = max(modes, key=sequence.count)
    a, b = loop.transitions[start], loop.inputs[start]
    if np.max(np.abs(np.linalg.eigvals(a))) >= 1.0:
        return "- (the most frequent mode is not stable)"
    initial = solve_discrete_lyapunov(a, b @ loop.noise_covariance @ b.T)
    mean_sq, mean = mode_sequence_monte_carlo(loop, sequence, initial, SPREAD_RUNS, np.random.default_rng(0))
    stds = np.sqrt(mean_sq - mean ** 2)
    return f"{stds.std(ddof=1) / stds.mean():.1%} (Monte Carlo mean {stds.mean() * 1e9:.1f} nm)"


def model_std(p_sim: dict, p_ctrl: dict) -> float:
    """The axis-mean model's stationary true std (m), the scale of expected_loop's standard error."""
    return float(np.mean(expected_loop(p_sim, p_ctrl).true_std_m))


def analyse(paths: list[Path]) -> str:
    """The window rows of saved real-time runs (save_raw's .npz next to its parameters file), recomputed."""
    out = []
    for path in paths:
        raw = load_raw(path)
        # runs saved before the parameters' path was: the file beside it (realtime-logs-5ms-measured-events.npz: realtime-5ms-measured.yaml)
        params = Path(raw.get("params_file") or path.parent / ("realtime-" + path.stem.removeprefix("realtime-logs-").rsplit("-", 1)[0] + ".yaml"))
        p_ctrl = node_parameters(params, CONTROLLER, controller_parameters.DEFAULTS)
        delay_model, law_history = raw.get("delay_model", p_ctrl["delay_model"]), raw.get("law_history", p_ctrl["law_history"])
        out.append("\n".join([f"#### {path.name} ({delay_model} law, history {law_history})", "",
                              table(["quantity", "value"], hop_rows(raw) + delay_rows(raw, params, delay_model, law_history))]))
    return "\n\n".join(out)


# --- 4. executors ---------------------------------------------------------------

def bench_executors(round_trips: int, repeats: int = 3) -> str:
    """The executor's share of a tick: a ping-pong of BeadPosition messages between two nodes in one process (each
    round trip = two callbacks, each publishing the next message), driven by SingleThreadedExecutor.spin_once,
    rclpy's EventsExecutor, or a loop over one rcl wait set (wait, take, call: what an executor must do at least).
    The callbacks do nothing else, so the time per callback is the executor's plus DDS's (the same in all three)."""
    def one(kind: str) -> tuple[float, float]:
        ping, pong = Node("bench_ping"), Node("bench_pong")
        count = [0]
        pub_a = ping.create_publisher(BeadPosition, "/bench/a", CONTROL_QOS)
        pub_b = pong.create_publisher(BeadPosition, "/bench/b", CONTROL_QOS)
        on_a = lambda msg: pub_b.publish(msg)  # noqa: E731
        def on_b(msg):
            count[0] += 1
            if count[0] < round_trips:
                pub_a.publish(msg)
        sub_a = pong.create_subscription(BeadPosition, "/bench/a", on_a, CONTROL_QOS)
        sub_b = ping.create_subscription(BeadPosition, "/bench/b", on_b, CONTROL_QOS)
        deadline = time.monotonic() + 10
        while (pub_a.get_subscription_count() < 1 or pub_b.get_subscription_count() < 1) and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.3)
        executor = {"single": SingleThreadedExecutor, "events": EventsExecutor}.get(kind, lambda: None)()
        if executor is not None:
            executor.add_node(ping)
            executor.add_node(pong)
        else:
            wait_set = _rclpy.WaitSet(2, 0, 0, 0, 0, 0, ping.context.handle)
            handlers = ((sub_a, on_a), (sub_b, on_b))
        wall, cpu = time.perf_counter(), time.process_time()
        pub_a.publish(BeadPosition())
        while count[0] < round_trips:
            if executor is not None:
                executor.spin_once(timeout_sec=1.0)
                continue
            wait_set.clear_entities()
            indices = [wait_set.add_subscription(sub.handle) for sub, _ in handlers]
            wait_set.wait(1_000_000_000)
            for index, (sub, handler) in zip(indices, handlers):
                if wait_set.is_ready("subscription", index):
                    taken = sub.handle.take_message(sub.msg_type, False)
                    if taken is not None:
                        handler(taken[0])
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        if executor is not None:
            executor.shutdown()
        ping.destroy_node()
        pong.destroy_node()
        return wall / (2 * round_trips), cpu / (2 * round_trips)

    rows, results = [], {}
    for kind in ("single", "events", "waitset") * repeats:  # interleaved
        results.setdefault(kind, []).append(one(kind))
    base = np.median([w for w, _ in results["single"]])
    names = {"single": "SingleThreadedExecutor.spin_once", "events": "EventsExecutor.spin_once", "waitset": "rcl wait set loop"}
    for kind, values in results.items():
        wall = np.median([w for w, _ in values])
        cpu = np.median([c for _, c in values])
        rows.append([names[kind], f"{wall * 1e6:.0f}", f"{cpu * 1e6:.0f}", f"{wall / base:.2f}", f"{wall / 0.001:.1%}"])
    return "\n".join([
        f"#### 4. Executors: one process, two nodes, {round_trips} BeadPosition round trips (2 callbacks each), median of {repeats}, interleaved; "
        f"load average {' / '.join(f'{x:.2f}' for x in os.getloadavg())}",
        "",
        table(["executor", "wall per callback (us)", "CPU per callback (us)", "wall vs SingleThreadedExecutor", "share of a 1 ms tick"], rows),
    ])


class BusyLoad:
    """N CPU-bound processes at normal priority beside the graph (`--load N`); always stopped, also on Ctrl-C or a crash
    (each dies with this process, Linux parent-death signal)."""

    def __init__(self, count: int) -> None:
        self.count, self.processes = count, []

    def __enter__(self) -> "BusyLoad":
        for _ in range(self.count):
            self.processes.append(subprocess.Popen([sys.executable, "-c", "while True: pass"], preexec_fn=_die_with_parent,
                                                   stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        return self

    def __exit__(self, *exc) -> None:
        for process in self.processes:
            process.kill()
        for process in self.processes:
            process.wait(timeout=10)
        self.processes.clear()


# --- main ----------------------------------------------------------------------

def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="benchmark-loop", description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="a fast check: 300 steps/frames and 5 s of real time")
    parser.add_argument("--steps", type=int, help="N: offline loop steps and lock-step frames (default 2000; 300 with --quick)")
    parser.add_argument("--repeats", type=int, default=5, help="offline loop: runs per batch size, the median is reported (default 5)")
    parser.add_argument("--realtime-seconds", type=float, help="length of the real-time window, s (default 60; 5 with --quick)")
    parser.add_argument("--warmup-seconds", type=float, default=2.0, help="real time: run this long after the loop closes before the window (default 2)")
    parser.add_argument("--soak", action="store_true", help="issue 6's soak: real time at 200 Hz for 10 min, then 1 kHz for 2 min (nothing else; "
                        "--realtime-seconds S: each S long)")
    parser.add_argument("--only", choices=("offline", "lockstep", "profile", "realtime", "executors"), action="append",
                        help="run only this measurement (may be repeated; profile: the lock-step graph with each node's CPU per frame "
                             "split into executor, DDS, own Python and core, hexapole_bringup.loop_profile; not in the default set)")
    parser.add_argument("--camera", metavar="Z_MODEL", help="lock-step and real time through images: the simulator's camera backend "
                        "and the tracker node with this z model (scripts/calibrate-z); default: the position backend")
    parser.add_argument("--renderers", default="reference,table", help="with --camera: the simulator's camera_renderer values the "
                        "lock-step graph runs with, in this order (default reference,table: before and after issue 10)")
    parser.add_argument("--pipeline", default="after", help="with --camera, lock-step and profile: 'before' (each image rendered "
                        "at its own tick, the tracker reading /clock: the graph before the pipelined frame) and/or 'after' (the "
                        "defaults), comma-separated, run in this order within each renderer and executor (default after)")
    parser.add_argument("--load", type=int, default=0, metavar="N",
                        help="run N CPU-bound busy processes (normal priority) beside the graph for every measurement (default 0)")
    parser.add_argument("--delay-models", default="fixed", help="real time and soak: the controller's delay_model(s), comma-separated, "
                        "each its own run in this invocation, e.g. fixed,measured for before / after (default fixed); "
                        "measured:commanded is the delay-aware law without the output's applied currents (law_history commanded)")
    parser.add_argument("--rate", type=float, action="append", metavar="HZ",
                        help="real time: the loop rate(s), Hz (may be repeated; default 200; --soak: 200 for 10 min then 1000 for 2 min)")
    parser.add_argument("--log-dir", type=Path, help="keep the graph's node logs here (default: a temporary directory, removed)")
    parser.add_argument("--analyse", type=Path, nargs="+", metavar="RUN.npz",
                        help="recompute the window rows (modes of the ticks, true std against the theory) of saved real-time runs "
                             "(each real-time run saves its probe's messages as <log dir>.npz) and exit")
    add_realtime_arguments(parser, several_executors=True)
    args = parser.parse_args(argv)
    if args.analyse:
        print(analyse(args.analyse))
        return 0
    delay_models = args.delay_models.split(",")
    for entry in delay_models:
        delay_model, law_history = law_variant(entry)
        if delay_model not in DELAY_MODELS or law_history not in LAW_HISTORIES:
            parser.error(f"--delay-models: {entry!r} is not fixed, measured or measured:commanded")
    realtime = realtime_options(args)
    pipelines = args.pipeline.split(",")
    if not set(pipelines) <= set(PIPELINES):
        parser.error(f"--pipeline: {args.pipeline!r}: use {' and/or '.join(PIPELINES)}, comma-separated")
    pipelines = pipelines if args.camera else ["after"]
    steps = args.steps or (300 if args.quick else 2000)
    seconds = args.realtime_seconds or (5.0 if args.quick else 60.0)
    which = ["soak"] if args.soak else (args.only or ["offline", "lockstep", "realtime"])

    if psutil is None:
        print("benchmark-loop: needs psutil (packages/test.txt); run scripts/setup", file=sys.stderr)
        return 2
    print_header("benchmark-loop", argv)

    load = BusyLoad(args.load)
    if args.load:
        print(f"- load: {args.load} busy processes (python -c 'while True: pass', normal priority) for every measurement", flush=True)
    with work_directory(args.log_dir, "hexapole-benchmark-", "benchmark-loop", "node logs") as work, load:
        if realtime.fifo_priority:
            print(f"- the probe (this process): SCHED_FIFO priority {probe_options(realtime).fifo_priority} on CPUs "
                  f"{list(probe_options(realtime).cpus) or 'any'} while a real-time graph's loop runs", flush=True)
        if "offline" in which:
            print("\n" + bench_offline(steps, args.repeats), flush=True)
        if {"lockstep", "profile", "realtime", "soak", "executors"} & set(which):
            rclpy.init()
            try:
                if "executors" in which:
                    print("\n" + bench_executors(300 if args.quick else 3000), flush=True)
                executors = args.executor or [None]  # None: the nodes' default
                if "soak" in which:  # issue 6: 10 min at 200 Hz, then 2 min at 1 kHz (--realtime-seconds: both that long)
                    for sample_time_s, soak_s in ((0.005, 600.0), (0.001, 120.0)):
                        for delay_model in delay_models:  # before / after, interleaved in one invocation
                            for executor in executors:
                                length = 5.0 if args.quick else (args.realtime_seconds or soak_s)
                                print("\n" + bench_realtime(length, args.warmup_seconds, work, sample_time_s, delay_model=delay_model,
                                                            realtime=realtime, executor=executor), flush=True)
                if "lockstep" in which:
                    for renderer in (args.renderers.split(",") if args.camera else ("table",)):  # through images: before and after issue 10
                        for executor in executors:
                            for pipeline in pipelines:
                                print("\n" + bench_lockstep(steps, work, args.camera, renderer, executor, pipeline), flush=True)
                if "profile" in which:
                    for executor in executors:
                        for pipeline in pipelines:
                            print("\n" + bench_profile(steps, work, args.camera, executor, pipeline), flush=True)
                if "realtime" in which:
                    for rate in args.rate or [200.0]:
                        for delay_model in delay_models:
                            for executor in executors:
                                print("\n" + bench_realtime(seconds, args.warmup_seconds, work, 1.0 / rate, z_model=args.camera,
                                                            delay_model=delay_model, realtime=realtime, executor=executor), flush=True)
            finally:
                rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
