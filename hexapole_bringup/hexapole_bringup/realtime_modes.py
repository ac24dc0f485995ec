"""What the simulated plant really got, tick by tick, in a real-time run: the modes of the jump-linear loop.

Pure (no rclpy). In real time the simulator steps the plant at each tick with the newest applied current it has
(docs/graph.md, "Real time"). From the messages a probe records, with stamps on the one machine clock:
- the simulator's ticks: the stamps of its true positions and frames (frame j carries the wall time of tick j);
- every applied current: its stamp (the coil output's clock when it applied it), the frame it answers
  (`measurement_stamp`), and whether it is zero current (the safe state, the watchdog);
this gives for the plant step at tick k the applied current in effect (the newest one stamped before tick k) and
from it the mode of closed_loop_theory's jump-linear loop for that tick:
- (d, COMMAND): a command not in effect at the tick before, answering the frame of tick j: d = k - j - 1 ticks from
  exposure to action (2 for an answer within the period: frame j goes out at tick j + 2 and acts from tick j + 3);
- (d0, HOLD): the same current as at the tick before (no new answer arrived in time: the amplifiers hold it);
- (d0, ZERO): zero current (safe state, watchdog) or nothing fresher than input_timeout_s (the simulator's
  amplifier model then gives zero).
Delays are clipped to 1 .. max_delay (the delay-aware law refuses older frames). A current stamped within the DDS
latency (~0.1 ms) before a tick may have reached the simulator only after it: such a tick is read as on time.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from hexapole_control.closed_loop_theory import COMMAND, HOLD, ZERO


def tick_modes(tick_ns, applied_ns, answered_frame_ns, zero_current, input_timeout_s: float, nominal_delay: int = 2,
               max_delay: int = 10) -> list[tuple[int, str]]:
    """The mode of the plant step at each tick of tick_ns (sorted integer ns), from the applied currents (their stamps
    applied_ns, the frames they answer answered_frame_ns, and whether each is zero current); see the module doc."""
    ticks = np.asarray(tick_ns, dtype=np.int64)
    applied = np.asarray(applied_ns, dtype=np.int64)
    answered = np.asarray(answered_frame_ns, dtype=np.int64)
    zero = np.asarray(zero_current, dtype=bool)
    if not (applied.shape == answered.shape == zero.shape) or ticks.ndim != 1:
        raise ValueError("applied stamps, answered frames and zero flags must be 1-D arrays of one length")
    if np.any(np.diff(ticks) <= 0):
        raise ValueError("tick stamps must be strictly increasing")
    order = np.argsort(applied, kind="stable")
    applied, answered, zero = applied[order], answered[order], zero[order]
    tick_index = {int(t): i for i, t in enumerate(ticks)}
    newest = np.searchsorted(applied, ticks, side="left") - 1  # the newest current stamped before each tick (-1: none)
    timeout_ns = int(round(input_timeout_s * 1e9))
    modes, previous = [], None
    for k, (t, i) in enumerate(zip(ticks, newest)):
        if i < 0 or t - applied[i] > timeout_ns or zero[i]:
            modes.append((nominal_delay, ZERO))
        elif i == previous:
            modes.append((nominal_delay, HOLD))
        else:
            j = tick_index.get(int(answered[i]))
            d = nominal_delay if j is None else k - j - 1  # a frame outside the recorded ticks: taken as on time
            modes.append((int(min(max(d, 1), max_delay)), COMMAND))
        previous = i
    return modes


def mode_shares(modes) -> dict:
    """{mode: share} of a sequence of modes, most frequent first."""
    counts = Counter(modes)
    total = sum(counts.values())
    return {m: c / total for m, c in counts.most_common()}


def describe(shares: dict) -> str:
    """'2: 98.50 %, 3: 0.40 %, held: 1.00 %, zero: 0.10 %' (commands by delay, then holds and zeros)."""
    parts = [f"{d}: {p:.2%}" for (d, o), p in sorted(shares.items(), key=lambda item: (item[0][1] != COMMAND, item[0][0])) if o == COMMAND]
    holds = sum(p for (_, o), p in shares.items() if o == HOLD)
    zeros = sum(p for (_, o), p in shares.items() if o == ZERO)
    return ", ".join([*parts, f"held: {holds:.2%}", f"zero: {zeros:.2%}"])
