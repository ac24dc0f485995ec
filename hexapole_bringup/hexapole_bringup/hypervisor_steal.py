"""The time a virtual machine's host took from each CPU (steal time), sampled while a benchmark runs.

On a virtual machine the host may deschedule a virtual CPU for tens of milliseconds. No priority inside the guest
(SCHED_FIFO included) protects a real-time loop from that, so a soak's late frames on a VM may be the host's and not
the loop's. The guest kernel counts it as the eighth field of each `cpuN` line of /proc/stat ("steal", in USER_HZ
ticks, 10 ms each; see proc(5)); it stays 0 on bare metal and on hosts without a paravirtual steal clock.

`StealSampler` reads those counters every `period_s` in a thread and keeps every increase with its wall time;
`summary` and `late_near_steal` turn them into table rows. No rclpy.
"""

from __future__ import annotations

import bisect
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

PROC_STAT = Path("/proc/stat")
STEAL_FIELD = 8  # cpuN user nice system idle iowait irq softirq steal ...
TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")  # USER_HZ


def read_steal_ticks(text: str | None = None) -> dict[int, int]:
    """Steal ticks per CPU number from /proc/stat's text (read now if None); {} where the field is missing."""
    text = PROC_STAT.read_text() if text is None else text
    out = {}
    for line in text.splitlines():
        fields = line.split()
        if fields and fields[0].startswith("cpu") and fields[0][3:].isdigit() and len(fields) > STEAL_FIELD:
            out[int(fields[0][3:])] = int(fields[STEAL_FIELD])
    return out


@dataclass
class StealEvent:
    wall_time_s: float  # time.time() of the sample that saw the increase (the steal happened in the period before it)
    cpu: int
    steal_s: float


@dataclass
class StealSampler:
    """Samples the steal counters every period_s (s) from start() to stop(); events holds every increase."""

    period_s: float = 0.02
    events: list[StealEvent] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="steal-sampler", daemon=True)
        self.available = PROC_STAT.exists() and bool(read_steal_ticks())

    def start(self) -> "StealSampler":
        if self.available:
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)

    def __enter__(self) -> "StealSampler":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _run(self) -> None:
        previous = read_steal_ticks()
        while not self._stop.wait(self.period_s):
            now, ticks = time.time(), read_steal_ticks()
            for cpu, value in ticks.items():
                if value > previous.get(cpu, value):
                    self.events.append(StealEvent(now, cpu, (value - previous[cpu]) * TICK_S))
            previous = ticks

    def in_window(self, start_s: float, end_s: float) -> list[StealEvent]:
        return [e for e in self.events if start_s <= e.wall_time_s < end_s]


def summary(events: list[StealEvent], cpus: list[int], window_s: float, period_s: float) -> str:
    """'cpu0 120 ms (0.02 %), longest 30 ms; cpu1 ...': steal per CPU over a window, the longest run of samples in a row
    that each saw steal (a burst; resolution one USER_HZ tick, 10 ms)."""
    parts = []
    for cpu in cpus:
        mine = sorted((e for e in events if e.cpu == cpu), key=lambda e: e.wall_time_s)
        total = sum(e.steal_s for e in mine)
        longest, run, last = 0.0, 0.0, None
        for e in mine:
            run = run + e.steal_s if last is not None and e.wall_time_s - last <= 1.5 * period_s else e.steal_s
            longest, last = max(longest, run), e.wall_time_s
        parts.append(f"cpu{cpu} {total * 1e3:.0f} ms ({total / window_s:.2%}), longest {longest * 1e3:.0f} ms")
    return "; ".join(parts) if parts else "-"


def late_near_steal(late_times_s: list[float], events: list[StealEvent], cpus: set[int], within_s: float) -> int:
    """How many late frames (their receipt times, s) lie within within_s (s) of a steal sample on one of `cpus`: the
    late frames the host's steal can explain (a sample reports the steal of the period before it)."""
    return count_near(late_times_s, [e.wall_time_s for e in events if e.cpu in cpus], within_s)


def count_near(times_s: list[float], event_times_s: list[float], within_s: float) -> int:
    """How many of times_s (s) lie within within_s (s) of one of event_times_s (s)."""
    events = sorted(event_times_s)
    count = 0
    for t in times_s:
        i = bisect.bisect_left(events, t - within_s)
        count += i < len(events) and events[i] <= t + within_s
    return count
