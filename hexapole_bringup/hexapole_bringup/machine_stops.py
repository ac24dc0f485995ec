"""Stops of the whole machine, seen from inside it: a SCHED_FIFO 99 sleeper pinned to each CPU.

A real-time loop at SCHED_FIFO 80 can be late because of its own work or because the machine stopped: the host of a
virtual machine descheduled its virtual CPUs, or the kernel ran with preemption off. The steal counters
(hypervisor_steal.py) see the first only in 10 ms ticks, and only when the host reports it. This probe sees both.
One process per CPU, pinned there at SCHED_FIFO priority 99 (above every loop thread), sleeps `SLEEP_S` in a loop
and keeps each wake-up that came more than `gap_s` after the previous one (its time.time() and the gap). No thread of
the guest at a lower priority can delay it. So a gap on every CPU at the same moment is a stop of the machine, not of
the loop. Each sleeper uses about 1 % of its CPU.

`MachineStopProbe(...).start()` ... `.stop()` collects the gaps; `machine_stops` joins them into stops of every CPU;
`late_near` counts a run's late frames near one. Pure (no rclpy); the sleepers are spawned, not forked, so they carry
none of the parent's threads.
"""

from __future__ import annotations

import multiprocessing
import os
import queue
import time
from dataclasses import dataclass, field

from hexapole_bringup.hypervisor_steal import count_near

SLEEP_S = 0.001  # each sleeper's period (s)
GAP_S = 0.008  # a wake-up this long (s) after the previous one is kept
PRIORITY = 99
SAME_STOP_S = 0.005  # wake-ups on different CPUs this close together (s) end the same stop


@dataclass(frozen=True)
class Gap:
    wall_time_s: float  # time.time() of the late wake-up (the end of the gap)
    cpu: int
    gap_s: float


@dataclass(frozen=True)
class MachineStop:
    wall_time_s: float  # the end of the stop (the earliest of its CPUs' late wake-ups)
    gap_s: float  # the shortest of its CPUs' gaps: how long every CPU was stopped at least


def _sleeper(cpu: int, priority: int, gap_s: float, stop, results) -> None:
    try:
        os.sched_setaffinity(0, {cpu})
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as error:
        results.put((cpu, f"cpu {cpu}: {os.strerror(error.errno)}", []))
        return
    gaps, last = [], time.monotonic()
    while not stop.is_set():
        time.sleep(SLEEP_S)
        now = time.monotonic()
        if now - last > gap_s:
            gaps.append((time.time(), now - last))
        last = now
    results.put((cpu, "", gaps))


@dataclass
class MachineStopProbe:
    """A SCHED_FIFO `priority` sleeper on each CPU of this process's affinity, from start() to stop() (module doc).
    After stop(): `gaps` (every CPU's), `cpus`, and `refused` (why a sleeper could not run, e.g. no permission for
    SCHED_FIFO; empty when all ran)."""

    priority: int = PRIORITY
    gap_s: float = GAP_S
    gaps: list[Gap] = field(default_factory=list)
    refused: str = ""

    def __post_init__(self) -> None:
        self.cpus = sorted(os.sched_getaffinity(0))
        self._context = multiprocessing.get_context("spawn")
        self._stop = self._context.Event()
        self._results = self._context.Queue()
        self._processes = []

    def start(self) -> "MachineStopProbe":
        self._processes = [self._context.Process(target=_sleeper, args=(cpu, self.priority, self.gap_s, self._stop, self._results),
                                                 name=f"machine-stop-probe-{cpu}", daemon=True) for cpu in self.cpus]
        for process in self._processes:
            process.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        refused = []
        for _ in self._processes:
            try:
                cpu, reason, gaps = self._results.get(timeout=10)
            except queue.Empty:
                refused.append("a sleeper did not report")
                continue
            if reason:
                refused.append(reason)
            self.gaps += [Gap(t, cpu, g) for t, g in gaps]
        for process in self._processes:
            process.join(timeout=5)
            if process.is_alive():
                process.kill()
        self.gaps.sort(key=lambda gap: gap.wall_time_s)
        self.refused = "; ".join(refused)

    def __enter__(self) -> "MachineStopProbe":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def machine_stops(gaps: list[Gap], cpus: list[int], same_stop_s: float = SAME_STOP_S) -> list[MachineStop]:
    """The stops seen on every CPU in `cpus` at once: groups of gaps, one per CPU, whose wake-ups lie within same_stop_s."""
    stops, ordered, i = [], sorted(gaps, key=lambda gap: gap.wall_time_s), 0
    while i < len(ordered):
        group = [g for g in ordered[i:] if g.wall_time_s - ordered[i].wall_time_s <= same_stop_s]
        if {g.cpu for g in group} >= set(cpus):
            stops.append(MachineStop(group[0].wall_time_s, min(max(g.gap_s for g in group if g.cpu == c) for c in cpus)))
        i += len(group)
    return stops


def late_near(late_times_s: list[float], stops: list[MachineStop], window_s: float) -> int:
    """How many of the late frames (their times, s of time.time()) lie within window_s of the end of a machine stop."""
    return count_near(late_times_s, [stop.wall_time_s for stop in stops], window_s)
