"""The measured delay of each frame: ticks from its exposure to the tick its command acts on (pure, no rclpy).

The delay-aware law (controllers.DelayAwareMinimumVarianceController) needs,
per frame, the tick k its command will act on and the delay d_k = k - n in
ticks from the frame's exposure (its stamp, the exposure centre of frame n).
From the node's clock `now` (the answer stamp in lock-step: the tick exactly)
and the frame's stamp, in integer nanoseconds:

    d_k = floor((now - exposure) / t_s + 1e-3)     (a command computed within tick k acts over [k, k + 1])
    k   = n + d_k,  n = round((exposure - reference) / t_s)

with the reference the first exposure seen. In lock-step (`lockstep=True`)
every tick brings one frame, so a frame that the clock would put on the tick
already answered belongs to the next (the clock trailed it by one tick).
Bad input is counted and refused,
never passed on:

- from the future: d_k < 0, an exposure after the clock's now (stamps ahead
  of the clock, or a clock that stepped back while frames are in flight);
  d_k = 0 (a pipeline faster than a tick) is answered, with no force in flight;
- too old: d_k > max_delay_steps (a backlog, a stall): the delay estimate is
  bounded by refusing, so the law's history stays max_delay_steps long;
- out of order: a frame older than one already answered for the same tick
  (its command would replace a fresher one's); an older frame for a later
  tick is answered, with its longer delay;
- clock jump: the clock went backwards (simulated time restarted, the wall
  clock stepped back) or forward by more than max_delay_steps ticks since
  the last frame; the law's history is then forgotten (`jumped` in the
  result of the next answered frame: the caller resets the law), the
  reference taken anew.

The coil output's reports of what it applied (its applied-current stamps, the
time a current takes effect) are put on the same ticks: a current applied at
time t acts from tick n + floor((t - exposure_n) / t_s + 1e-3), n the newest
frame answered (`tick_of`), and the frame a report answers is
round((stamp - reference) / t_s) (`frame_of`); in lock-step both exactly. A
report stamped more than max_delay_steps ticks after the newest frame's tick is
refused (counted): it would overrule commands not yet applied.
"""

from __future__ import annotations

from dataclasses import dataclass

FUTURE, TOO_OLD, OUT_OF_ORDER = "from the future", "too old", "out of order"
NO_FRAME = "before any frame"


@dataclass(frozen=True)
class FrameDelay:
    """One frame's timing: the tick its command acts on, its delay (ticks), and whether the clock jumped before it."""

    tick: int
    delay_steps: int
    jumped: bool = False


@dataclass
class DelayCounters:
    future: int = 0
    too_old: int = 0
    out_of_order: int = 0
    clock_jumps: int = 0
    future_reports: int = 0  # applied-current reports stamped more than max_delay_steps ticks after the newest frame's tick


class DelayMeasurement:
    """Per-frame delay from the clock and the exposure stamp; counts and refuses bad input (module doc)."""

    def __init__(self, sample_time_s: float, max_delay_steps: int, lockstep: bool = False) -> None:
        if not sample_time_s > 0 or int(max_delay_steps) < 1:
            raise ValueError(f"need sample_time_s > 0 and max_delay_steps >= 1, got {sample_time_s!r}, {max_delay_steps!r}")
        self.sample_time_ns = round(sample_time_s * 1e9)
        self.max_delay_steps = int(max_delay_steps)
        self.counters = DelayCounters()
        self.lockstep = lockstep
        self._reference_ns: int | None = None
        self._last_now_ns: int | None = None
        self._last_frame: int | None = None
        self._last_tick: int | None = None
        self._last_exposure_ns: int | None = None
        self._jumped = False  # a jump not yet reported with an answered frame

    def _forget(self) -> None:
        self._reference_ns = self._last_frame = self._last_tick = self._last_exposure_ns = None

    def frame_of(self, exposure_ns: int) -> int | None:
        """The frame index of an exposure stamp (ns) on this measurement's ticks; None before any frame (or after a clock jump)."""
        if self._reference_ns is None:
            return None
        return round((exposure_ns - self._reference_ns) / self.sample_time_ns)

    def tick_of(self, stamp_ns: int) -> int | str:
        """The tick from which a current applied at stamp_ns (ns) acts; NO_FRAME before any frame (or after a clock jump),
        FUTURE (counted) for a stamp more than max_delay_steps ticks after the newest frame's tick (a clock not the loop's)."""
        if self._last_exposure_ns is None:
            return NO_FRAME
        ts = self.sample_time_ns
        tick = self._last_frame + (stamp_ns - self._last_exposure_ns + ts // 1000) // ts
        if tick > self._last_tick + self.max_delay_steps:
            self.counters.future_reports += 1
            return FUTURE
        return tick

    def measure(self, now_ns: int, exposure_ns: int) -> FrameDelay | str:
        """The frame's FrameDelay, or the reason it is refused (FUTURE, TOO_OLD, OUT_OF_ORDER; counted)."""
        ts = self.sample_time_ns
        if self._last_now_ns is not None and (now_ns < self._last_now_ns or now_ns - self._last_now_ns > self.max_delay_steps * ts):
            self.counters.clock_jumps += 1
            self._forget()
            self._jumped = True
        self._last_now_ns = now_ns
        delay = (now_ns - exposure_ns + ts // 1000) // ts
        if delay < 0:
            self.counters.future += 1
            return FUTURE
        if delay > self.max_delay_steps:
            self.counters.too_old += 1
            return TOO_OLD
        if self._reference_ns is None:
            self._reference_ns = exposure_ns
        frame = round((exposure_ns - self._reference_ns) / ts)
        tick = frame + delay
        if self.lockstep and self._last_tick is not None and tick == self._last_tick:
            # lock-step: one frame per tick, and /clock may trail the frame by one tick (answer_stamp.py), which only
            # a late frame can show (an on-time one is stamped exposure + d t_s): the frame after tick k is tick k + 1
            tick += 1
            delay += 1
            if delay > self.max_delay_steps:
                self.counters.too_old += 1
                return TOO_OLD
        if self._last_tick is not None and tick < self._last_tick:  # jitter of real-time stamps: never a tick before the last
            tick = self._last_tick
            delay = tick - frame
            if delay > self.max_delay_steps:
                self.counters.too_old += 1
                return TOO_OLD
        if tick == self._last_tick and frame < self._last_frame:
            self.counters.out_of_order += 1
            return OUT_OF_ORDER
        self._last_frame, self._last_tick, self._last_exposure_ns = frame, tick, exposure_ns
        jumped, self._jumped = self._jumped, False
        return FrameDelay(tick, int(delay), jumped)
