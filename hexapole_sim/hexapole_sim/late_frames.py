"""Late frames: the simulator hands the controller an older frame at chosen ticks (pure, no rclpy).

On a busy machine a frame is now and then late: at tick k the newest frame
that has reached the controller is k - d - 1 or k - d - 2 instead of k - d, so
the command acting over [k, k + 1] comes from a frame one or two samples
older. `LateFrames` models that: at every tick it draws the extra delay
delta_k in {0, 1, 2} and returns the plant's measurement of tick k - delta_k
(frame k - d - delta_k, with the noise drawn when the plant delivered it, so
a frame handed over twice is the same frame). The extra delays are either a
deterministic cycle (`pattern`, e.g. (0, 0, 0, 0, 1) : every fifth tick one
sample late) or drawn i.i.d. with probabilities (p_1, p_2) of being one or two
samples late from their own seeded stream (LATE_STREAM), so that the plant's
own draws, and a seeded run without late frames, are unchanged. Before
max_extra ticks have passed the oldest available measurement is used.
"""

from __future__ import annotations

from collections import deque

import numpy as np

LATE_STREAM = 3
"""SeedSequence spawn key of the late-frame draws (the plant uses the seed, the camera noise 1, the wall 2)."""
MAX_EXTRA_STEPS = 2


class LateFrames:
    """Which frame the controller gets at each tick: d + delta_k ticks old (module doc)."""

    def __init__(self, pattern=(), probabilities=(0.0, 0.0), seed: int = 0) -> None:
        self.pattern = tuple(int(x) for x in pattern)
        if any(not 0 <= x <= MAX_EXTRA_STEPS for x in self.pattern):
            raise ValueError(f"late-frame pattern entries must be 0 .. {MAX_EXTRA_STEPS}, got {pattern!r}")
        p = np.asarray(probabilities, dtype=float)
        if p.shape != (MAX_EXTRA_STEPS,) or np.any(~np.isfinite(p)) or np.any(p < 0) or p.sum() > 1:
            raise ValueError(f"late-frame probabilities must be two non-negative numbers summing to at most 1, got {probabilities!r}")
        self.probabilities = p
        self._rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed), spawn_key=(LATE_STREAM,))))
        self._recent: deque = deque(maxlen=MAX_EXTRA_STEPS + 1)  # the plant's measurements of ticks k - 2 .. k
        self._tick = 0
        self.late_ticks = 0

    @property
    def active(self) -> bool:
        return bool(any(self.pattern) or self.probabilities.sum() > 0)

    @property
    def delay_probabilities(self) -> dict:
        """{extra delay: probability} of one tick (the cycle's frequencies for a pattern)."""
        if self.pattern:
            return {x: self.pattern.count(x) / len(self.pattern) for x in sorted(set(self.pattern))}
        return {0: 1.0 - float(self.probabilities.sum()), 1: float(self.probabilities[0]), 2: float(self.probabilities[1])}

    def _extra(self) -> int:
        if self.pattern:
            return self.pattern[self._tick % len(self.pattern)]
        if self.probabilities.sum() == 0:
            return 0
        return int(self._rng.choice(MAX_EXTRA_STEPS + 1, p=self.delivery_weights))

    @property
    def delivery_weights(self) -> np.ndarray:
        return np.r_[1.0 - self.probabilities.sum(), self.probabilities]

    def deliver(self, measurement):
        """Call once per tick with the plant's measurement of this tick; returns (the measurement handed over, extra delay)."""
        self._recent.append(measurement)
        extra = min(self._extra(), len(self._recent) - 1)
        self._tick += 1
        self.late_ticks += extra > 0
        return self._recent[-1 - extra], extra
