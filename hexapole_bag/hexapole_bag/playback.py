"""Timing of a bag's playback (original intervals divided by the rate, looping) and what to play. No rclpy.

Message i of a pass is due at wall (monotonic) time w0 + (t_i - t_0) / rate,
with t_0 the pass's first bag time and w0 when the pass started. The
schedule is absolute, so a late message (a stall of the machine) makes only
that message late and never shifts the ones after it.
"""

from __future__ import annotations

import statistics
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

Message = tuple[str, int, bytes]  # (topic, bag time ns, CDR bytes)
CLOCK_TOPIC = "/clock"
LATENESS_KEPT = 100_000
"""Messages whose lateness PlayStats keeps for its median (the first ones: about 1 MB; the maximum is over all)."""


def parse_remaps(items: Iterable[str]) -> dict[str, str]:
    """['/old:=/new', ...] -> {'/old': '/new'}; ValueError naming the bad item."""
    remaps = {}
    for item in items:
        old, sep, new = item.partition(":=")
        if not sep or not old or not new:
            raise ValueError(f"remap {item!r}: use OLD:=NEW")
        remaps[old] = new
    return remaps


@dataclass
class PlayStats:
    published: dict[str, int] = field(default_factory=dict)
    passes: int = 0
    lateness_s: list[float] = field(default_factory=list)  # publish time minus due time, s, of the first LATENESS_KEPT messages
    max_lateness_s: float = 0.0  # the largest publish time minus due time, s, of all

    def median_lateness_s(self) -> float:
        return float(statistics.median(self.lateness_s)) if self.lateness_s else 0.0


class Playback:
    """Publish messages from `source()` (called once per pass) at their original timing scaled by 1/rate."""

    def __init__(self, source: Callable[[], Iterator[Message]], rate: float = 1.0, loop: bool = False,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
                 stop: threading.Event | None = None, end_ns: int | None = None) -> None:
        if not rate > 0:
            raise ValueError(f"rate must be > 0, got {rate}")
        self.source, self.rate, self.loop = source, rate, loop
        self.clock, self.sleep = clock, sleep
        self.stop = stop or threading.Event()
        self.end_ns = end_ns  # the bag's last timestamp: /clock never runs past it
        self._origin: tuple[float, int] | None = None  # (w0, t0) of the current pass
        self._frozen_ns: int | None = None
        self._lock = threading.Lock()

    def bag_time_ns(self) -> int | None:
        """Bag time now (for /clock): t0 + (now - w0) rate (at most end_ns), frozen once playback is done."""
        with self._lock:
            if self._origin is None:
                return None
            return self._frozen_ns if self._frozen_ns is not None else self._bag_now_ns()

    def _bag_now_ns(self) -> int:
        w0, t0 = self._origin
        now_ns = t0 + int((self.clock() - w0) * self.rate * 1e9)
        return now_ns if self.end_ns is None else min(now_ns, self.end_ns)

    def run(self, publish: Callable[[str, bytes], None]) -> PlayStats:
        """Play until the source is exhausted (or forever with loop), or until `stop` is set."""
        stats = PlayStats()
        try:
            while not self.stop.is_set():
                played = self._pass(publish, stats)
                stats.passes += 1
                if not self.loop or not played:
                    break
        finally:
            with self._lock:
                self._frozen_ns = self._bag_now_ns() if self._origin is not None else None
        return stats

    def _pass(self, publish, stats: PlayStats) -> int:
        played = 0
        for topic, t_ns, data in self.source():
            if self.stop.is_set():
                break
            with self._lock:
                if played == 0:  # a new pass: bag time restarts at its first message
                    self._origin = (self.clock(), t_ns)
                w0, t0 = self._origin
            due = w0 + (t_ns - t0) / self.rate * 1e-9
            wait = due - self.clock()
            while wait > 0 and not self.stop.is_set():
                self.sleep(min(wait, 0.1))  # wake up at least every 0.1 s to notice stop
                wait = due - self.clock()
            if self.stop.is_set():
                break
            publish(topic, data)
            late_s = self.clock() - due
            stats.max_lateness_s = max(stats.max_lateness_s, late_s)
            if len(stats.lateness_s) < LATENESS_KEPT:
                stats.lateness_s.append(late_s)
            stats.published[topic] = stats.published.get(topic, 0) + 1
            played += 1
        return played


def select_topics(recorded: dict[str, str], wanted: list[str] | None, clock: bool) -> tuple[list[str], list[str]]:
    """(topics to play, warnings): the wanted ones that exist, without /clock when --clock publishes it."""
    warnings = []
    chosen = list(recorded) if not wanted else [t for t in wanted if t in recorded]
    missing = [t for t in (wanted or []) if t not in recorded]
    if missing:
        warnings.append(f"not in the bag: {', '.join(missing)}")
    if clock and CLOCK_TOPIC in chosen:
        chosen.remove(CLOCK_TOPIC)
        warnings.append("the recorded /clock is not played: --clock publishes the playback's own")
    return chosen, warnings


def resolve_classes(topics: dict[str, str], importer) -> tuple[dict[str, type], dict[str, str]]:
    """({topic: message class}, {topic: type} of types this environment cannot import)."""
    classes, unknown = {}, {}
    for topic, msgtype in topics.items():
        cls = importer(msgtype)
        if cls is None:
            unknown[topic] = msgtype
        else:
            classes[topic] = cls
    return classes, unknown
