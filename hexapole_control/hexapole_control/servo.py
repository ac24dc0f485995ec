"""Feedback-linearising visual servo: control law, then inverse model (paper Fig. 5).

One call per camera frame: the error e = x_d - x_m (measurement frame, metres)
goes through the control law to a desired force (N), the inverse model turns
that force into six coil currents (A) for the measured position, and the
force actually achievable (scaled to capacity) is fed back into the law's
history. Mode 'off' commands zero current in every coil.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .controllers import make_controller
from .inverse_force_model import Allocation, InverseForceModel
from .stability import MINIMUM_VARIANCE, PROPORTIONAL

OFF = "off"
MODES = (OFF, PROPORTIONAL, MINIMUM_VARIANCE)


@dataclass(frozen=True)
class ServoCommand:
    """One control tick's output (arrays broadcast over leading batch axes)."""

    error_m: np.ndarray
    desired_force_n: np.ndarray
    allocation: Allocation


class VisualServo:
    """Control law plus inverse model for one bead (or a batch of independent beads)."""

    def __init__(self, mode: str, gain_n_per_m, inverse_model: InverseForceModel, delay_steps: int = 2) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}: use one of {MODES}")
        self.mode = mode
        self.inverse_model = inverse_model
        self.delay_steps = int(delay_steps)
        self.controller = None if mode == OFF else make_controller(mode, gain_n_per_m, delay_steps)

    def update(self, measured_m: np.ndarray, setpoint_m: np.ndarray) -> ServoCommand:
        """Currents for the newest measured position (..., 3) and setpoint (..., 3)."""
        measured_m = np.asarray(measured_m, dtype=float)
        error = np.asarray(setpoint_m, dtype=float) - measured_m
        if self.controller is None:
            zero = np.zeros_like(error)
            allocation = Allocation(
                np.zeros(error.shape[:-1] + (6,)), np.zeros(error.shape[:-1] + (6,)), zero,
                np.ones(error.shape[:-1]), np.zeros(error.shape[:-1], dtype=bool),
            )
            return ServoCommand(error, zero, allocation)
        desired = self.controller.desired_force(error)
        allocation = self.inverse_model.allocate(desired, measured_m)
        self.controller.commit(allocation.applied_force_n)
        return ServoCommand(error, desired, allocation)
