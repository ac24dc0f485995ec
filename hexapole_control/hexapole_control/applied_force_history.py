"""The forces held over each tick, as the coil output really applied them: the delay-aware law's history (pure, no rclpy).

The delay-aware minimum-variance law (controllers.DelayAwareMinimumVarianceController)
predicts the bead from a frame and the forces held over the ticks since its
exposure, F(k - d_k) .. F(k - 1) (eq. 18 as a predictor). Its own commands are
only what it asked for. The coil output may apply something else:

- zero current (its safe state: the watchdog saw no command for
  command_timeout_s, or the bead was LOST longer than tracking_lost_timeout_s);
- the previous command, held (a command refused as stale, a frame the
  controller did not answer, a command that arrived a tick late);
- a command later than the tick it was computed for.

The output publishes every current it applies with its stamp (the time it takes
effect) and the frame it answers (CoilCurrents.measurement_stamp). This history
merges both sources per tick:

- *reported* entries, from the output's reports: tick r (from the stamp) ->
  the force from r on. A report that answers one of our commands with its
  currents unchanged takes that command's own force (the same number the law
  recorded, so a loop whose output applies every command is the law without
  reports, bit for bit) at tick max(r, the command's tick): the output applies a
  command on receipt, never before it was computed. Any other report (zero,
  held, ramped, clamped) gets the force of its currents from the force model
  (`force_of`, the six-pole model at the newest measured position), or the
  force of an entry with the same currents (a held command keeps its force).
- *commanded* entries: our commands not yet reported, assumed applied from
  their tick on (reports trail the commands by a fraction of a tick). Each
  command is also remembered by its frame, so that a report of it that comes
  after other reports (the command arrived late) is still recognised.

A report at tick r supersedes every commanded entry at or before r (that command
was either applied and reported, or it was not applied). So every commanded
tick is after every reported one, and the force held over tick j is the newest
entry, of either kind, starting at or before j. Ticks older than
max_delay_steps before the newest entry are forgotten (the newest of them kept:
it is the force held at the edge).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

AS_COMMANDED, HELD, OTHER = "as commanded", "held", "other"
"""What a report said, from `AppliedForceHistory.report`: our command unchanged; the currents of an earlier entry; anything else."""


@dataclass(frozen=True, eq=False)  # entries are told apart by identity: their arrays have no single truth value
class HistoryEntry:
    """The force (N) held from a tick on, the coil currents (A) that give it (None: not known), and the frame it answers."""

    force_n: np.ndarray
    currents_a: np.ndarray | None = None
    frame: int | None = None


class AppliedForceHistory:
    """Ticks -> forces held from them on: the output's reports, and our commands not yet reported (module doc)."""

    def __init__(self, max_delay_steps: int) -> None:
        if int(max_delay_steps) < 1:
            raise ValueError(f"max_delay_steps must be >= 1, got {max_delay_steps!r}")
        self.max_delay_steps = int(max_delay_steps)
        self._reported: dict[int, HistoryEntry] = {}
        self._commanded: dict[int, HistoryEntry] = {}
        self._sent: dict[int, list[tuple[int, HistoryEntry]]] = {}  # frame -> [(tick, entry)] of our commands not yet reported
        self.reports = {AS_COMMANDED: 0, HELD: 0, OTHER: 0}

    @property
    def newest_tick(self) -> int | None:
        """The newest tick any entry starts at (None when empty)."""
        return max((*self._reported, *self._commanded), default=None)

    def command(self, tick: int, force_n: np.ndarray, currents_a: np.ndarray | None = None, frame: int | None = None) -> None:
        """Our command for `tick` (answering `frame`): assumed applied from that tick on until a report says otherwise.
        A newer command for the same tick replaces the older one."""
        entry = HistoryEntry(np.array(force_n, dtype=float), None if currents_a is None else np.array(currents_a, dtype=float), frame)
        self._commanded[int(tick)] = entry
        if frame is not None:  # a frame handed over twice (a late frame) is answered twice: keep both commands
            self._sent.setdefault(int(frame), []).append((int(tick), entry))
        self._forget_old()

    def report(self, tick: int, currents_a: np.ndarray, frame: int | None, force_of: Callable[[np.ndarray], np.ndarray]) -> str:
        """The output applied `currents_a` (A) from `tick` on (answering `frame`, None when it answers nothing: its watchdog,
        a ramp step); returns what it was (AS_COMMANDED, HELD, OTHER), counted in `reports`."""
        currents = np.array(currents_a, dtype=float)
        tick = int(tick)
        sent = self._sent.get(frame, []) if frame is not None else []
        index = next((i for i, (_, e) in enumerate(sent) if e.currents_a is not None and np.array_equal(e.currents_a, currents)), None)
        if index is not None:
            mine_tick, entry = sent.pop(index)
            kind, tick = AS_COMMANDED, max(tick, mine_tick)
        else:
            same = next((e for e in (*self._commanded.values(), *self._reported.values())
                         if e.currents_a is not None and np.array_equal(e.currents_a, currents)), None)
            kind = HELD if same is not None else OTHER
            entry = HistoryEntry(same.force_n if same is not None else np.array(force_of(currents), dtype=float), currents, frame)
        for t in [t for t in self._commanded if t <= tick]:
            del self._commanded[t]
        self._reported[tick] = entry
        self.reports[kind] += 1
        self._forget_old()
        return kind

    def held_force_n(self, tick: int) -> np.ndarray | float:
        """The force held over `tick` (N): the newest entry starting at or before it (0 before any)."""
        start = max((t for t in (*self._reported, *self._commanded) if t <= tick), default=None)
        if start is None:
            return 0.0
        return (self._commanded.get(start) or self._reported[start]).force_n

    def forces_in_flight_n(self, tick: int, delay_steps: int) -> np.ndarray | float:
        """Sum of the forces held over ticks tick - delay_steps .. tick - 1, N."""
        return sum((self.held_force_n(j) for j in range(tick - delay_steps, tick)), 0.0)

    def _forget_old(self) -> None:
        newest = self.newest_tick
        if newest is None:
            return
        keep_from = newest - self.max_delay_steps
        older = sorted(t for t in (*self._reported, *self._commanded) if t < keep_from)
        for t in older[:-1]:  # keep the newest older start: it is the force held at keep_from
            self._reported.pop(t, None)
            self._commanded.pop(t, None)
        for frame in list(self._sent):
            self._sent[frame] = [(t, e) for t, e in self._sent[frame] if t >= keep_from]
            if not self._sent[frame]:
                del self._sent[frame]

    def reset(self) -> None:
        self._reported.clear()
        self._commanded.clear()
        self._sent.clear()

    def copy(self) -> "AppliedForceHistory":
        other = AppliedForceHistory(self.max_delay_steps)
        other._reported, other._commanded = dict(self._reported), dict(self._commanded)
        other._sent = {frame: list(items) for frame, items in self._sent.items()}
        other.reports = dict(self.reports)
        return other
