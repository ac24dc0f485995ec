"""Rate limit on the controller's reference: large setpoint jumps become straight moves at a bounded speed.

A setpoint step of size s asks the law for a force K s at once; a 20 um step
at 1.7 uN/m would ask 34 pN against a capacity of about 2 pN, so the inverse
model would scale the force down (saturate) for many ticks. Moving the
reference toward the setpoint by at most v t_s per control tick, in a straight
line, bounds the force the move needs to gamma v (the drag at speed v) plus
the law's tracking force; at v = half the force capacity's speed
(trajectory.speed_limit_m_per_s) the move never saturates. The controller
node applies it to every accepted setpoint, so a `ros2 topic pub` jump is
shaped the same way as a trajectory. An infinite speed turns the shaping off
(the reference jumps to the setpoint).
"""

from __future__ import annotations

import numpy as np


class ReferenceShaper:
    """The reference (metres) that follows the setpoint at <= max_speed_m_per_s, one step per control tick."""

    def __init__(self, max_speed_m_per_s: float, sample_time_s: float, start_m=(0.0, 0.0, 0.0)) -> None:
        self.reference_m = np.asarray(start_m, dtype=float).copy()
        self.sample_time_s = float(sample_time_s)
        self.set_speed(max_speed_m_per_s)

    def set_speed(self, max_speed_m_per_s: float) -> None:
        """Change the speed limit (m/s, > 0; inf for no shaping) without moving the reference."""
        if not (max_speed_m_per_s > 0):  # also refuses NaN
            raise ValueError(f"the setpoint speed limit must be > 0 m/s (inf for none), got {max_speed_m_per_s!r}")
        self.max_speed_m_per_s = float(max_speed_m_per_s)

    @property
    def max_step_m(self) -> float:
        return self.max_speed_m_per_s * self.sample_time_s

    def step(self, setpoint_m) -> np.ndarray:
        """Advance one control tick toward setpoint_m (metres); returns the new reference."""
        setpoint = np.asarray(setpoint_m, dtype=float)
        gap = setpoint - self.reference_m
        distance = float(np.linalg.norm(gap))
        if distance <= self.max_step_m:
            self.reference_m = setpoint.copy()
        else:
            self.reference_m = self.reference_m + gap * (self.max_step_m / distance)
        return self.reference_m

    def arrived(self, setpoint_m) -> bool:
        """True once the reference has reached setpoint_m."""
        return bool(np.array_equal(self.reference_m, np.asarray(setpoint_m, dtype=float)))
