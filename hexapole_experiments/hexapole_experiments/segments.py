"""Steady segments of a run: the controller ticks that share one law, gain and reference, after a settling time.

The controller reports, per tick, the law (mode), its gain and the reference
it used (ControllerStatus); a segment is a maximal run of ticks where those
stay the same, minus its first settle_s seconds. What a segment measured is
the position the controller answered (reference - error, metres).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .run_data import RunData, measured_by_tick, segments


@dataclass(frozen=True)
class Segment:
    mode: str
    gain_n_per_m: float
    reference_m: np.ndarray  # (3,)
    time_s: np.ndarray  # (N,) status stamps, s
    measured_m: np.ndarray  # (N, 3)
    saturated: np.ndarray  # (N,) bool

    @property
    def deviation_m(self) -> np.ndarray:
        """Measured minus reference (N, 3), metres."""
        return self.measured_m - self.reference_m

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1] - self.time_s[0]) if len(self.time_s) > 1 else 0.0


def steady_segments(run: RunData, settle_s: float, min_ticks: int = 2) -> list[Segment]:
    """Every segment of constant (mode, gain, reference), its first settle_s seconds dropped."""
    status = run.status
    measured = measured_by_tick(run)
    key = np.column_stack([np.unique(status["mode"], return_inverse=True)[1], status["gain_n_per_m"], status["reference_m"]])
    out = []
    for start, end in segments(key):
        t = status.time_s[start:end]
        keep = np.flatnonzero(t >= t[0] + settle_s)
        if len(keep) < min_ticks:
            continue
        idx = start + keep
        out.append(Segment(str(status["mode"][start]), float(status["gain_n_per_m"][start]), status["reference_m"][start].copy(),
                           t[keep], measured[idx], status["saturated"][idx].astype(bool)))
    return out


def by_gain(segs: list[Segment], mode: str, gain_n_per_m: float, rel: float = 1e-9) -> Segment | None:
    """The longest segment of this law at this gain, or None."""
    found = [s for s in segs if s.mode == mode and abs(s.gain_n_per_m - gain_n_per_m) <= rel * abs(gain_n_per_m)]
    return max(found, key=lambda s: len(s.time_s)) if found else None
