"""What the coil output applies instead of a command, for the offline loop (pure, no rclpy).

On a rig the coil output does not always apply the command of the tick:

- ZERO: its safe state, zero current (the watchdog saw no command in time);
- HOLD: the currents of the tick before, held (a command refused as stale, or one
  that arrived a tick late);
- LOST: the frame of the tick is LOST (the tracker lost the bead), so the
  controller gives no command and the output answers the frame itself: the last
  currents held for `lost_hold_frames` frames of a lost bead (its
  tracking_lost_timeout_s / t_s), then zero current (its safe state) until a
  command comes again.

`OutputFaults` picks a tick's mode: ZERO and HOLD i.i.d. with probabilities from
their own seeded stream (FAULT_STREAM, so the plant's draws are unchanged), LOST
at the ticks given (in the graph: the simulator's lost_frames_start_tick and
lost_frames_count). `run_offline_loop(..., output_faults=...)` applies them and
reports each applied current to the servo, as the output node's applied topic
does in the graph.
"""

from __future__ import annotations

import numpy as np

from hexapole_control.closed_loop_theory import COMMAND, HOLD, ZERO

LOST = "lost"
FAULT_STREAM = 4
"""SeedSequence spawn key of the fault draws (the plant uses the seed, the camera noise 1, the wall 2, late frames 3)."""


class OutputFaults:
    """The coil output's mode at each tick (module doc)."""

    def __init__(self, zero: float = 0.0, hold: float = 0.0, lost_ticks=(), lost_hold_frames: int = 0, seed: int = 0) -> None:
        if not (0 <= zero and 0 <= hold and zero + hold <= 1):
            raise ValueError(f"fault probabilities must be non-negative and sum to at most 1, got zero {zero!r}, hold {hold!r}")
        if int(lost_hold_frames) < 0:
            raise ValueError(f"lost_hold_frames must be >= 0, got {lost_hold_frames!r}")
        self.weights = np.array([1.0 - zero - hold, zero, hold])
        self.lost_ticks = frozenset(int(t) for t in lost_ticks)
        self.lost_hold_frames = int(lost_hold_frames)
        self._rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed), spawn_key=(FAULT_STREAM,))))

    @property
    def probabilities(self) -> dict:
        """{ZERO: p, HOLD: p} of the i.i.d. faults (closed_loop_theory.output_fault_probabilities)."""
        return {ZERO: float(self.weights[1]), HOLD: float(self.weights[2])}

    def mode(self, tick: int) -> str:
        """COMMAND, ZERO, HOLD or LOST at this tick (one call per tick, in order)."""
        drawn = (COMMAND, ZERO, HOLD)[int(self._rng.choice(3, p=self.weights))] if self.weights[0] < 1 else COMMAND
        return LOST if int(tick) in self.lost_ticks else drawn
