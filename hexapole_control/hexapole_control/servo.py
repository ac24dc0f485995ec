"""Feedback-linearising visual servo: control law, then inverse model (paper Fig. 5).

One call per camera frame: the error e = x_d - x_m (measurement frame, metres)
goes through the control law to a desired force (N), the inverse model turns
that force into six coil currents (A) for the measured position, and the
force actually achievable (scaled to capacity) is fed back into the law's
history. Mode 'off' commands zero current in every coil.

Mode 'lateral' (2-D control for the z calibration, Sec. III-B): x and y go
through `lateral_law` (P or minimum variance) as in 3-D control, z has no
feedback: a constant force pull_down_force_n along -z of the measurement frame
holds the bead on the coverslip, and the law's history keeps only the x, y
parts of the applied force. The measured z is used only to place the inverse
model (a tracker without a z model reports the last valid z, 0 before any).

Disturbance rejection (beyond the paper, controllers.py): in the 3-D modes
the law may carry a disturbance observer (observer_time_constant_s > 0), which
reads the measured position and subtracts its estimate of a constant force
from the law's; mode 'lateral' always runs the plain law.

The applied currents (beyond the paper): with the delay-aware law
(delay_model 'measured') and law_history 'applied', `report_applied` takes
each current the coil output reports it applied (zero in its safe state, a
held command), turns it into the force it gives at the newest measured
position (the six-pole model, InverseForceModel.force_of_currents_n) and puts
it into the law's history (applied_force_history.py), so that the predictor
runs over what was really applied. law_history 'commanded' ignores the
reports: the law assumes its commands were applied.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .controllers import FIXED_DELAY, carry_history, make_controller
from .inverse_force_model import Allocation, InverseForceModel
from .stability import MINIMUM_VARIANCE, PROPORTIONAL

OFF = "off"
LATERAL = "lateral"
MODES = (OFF, PROPORTIONAL, MINIMUM_VARIANCE, LATERAL)
LATERAL_LAWS = (PROPORTIONAL, MINIMUM_VARIANCE)
APPLIED, COMMANDED = "applied", "commanded"
LAW_HISTORIES = (APPLIED, COMMANDED)
DEFAULT_PULL_DOWN_FORCE_N = 0.5e-12
"""Lateral mode: a seventh of the capacity along -z_m at the centre (3.7 pN), 11 times the buoyant weight (0.045 pN)."""


@dataclass(frozen=True)
class ServoCommand:
    """One control tick's output (arrays broadcast over leading batch axes)."""

    error_m: np.ndarray
    desired_force_n: np.ndarray
    allocation: Allocation
    disturbance_force_n: np.ndarray | float = 0.0  # the observer's f_hat, subtracted in desired_force_n, N


class VisualServo:
    """Control law plus inverse model for one bead (or a batch of independent beads)."""

    def __init__(self, mode: str, gain_n_per_m, inverse_model: InverseForceModel, delay_steps: int = 2,
                 lateral_law: str = MINIMUM_VARIANCE, pull_down_force_n: float = DEFAULT_PULL_DOWN_FORCE_N,
                 observer_time_constant_s: float = 0.0, drag_n_s_per_m: float = 0.0, sample_time_s: float = 0.0,
                 delay_model: str = FIXED_DELAY, max_delay_steps: int = 10, law_history: str = APPLIED) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}: use one of {MODES}")
        if mode == LATERAL and lateral_law not in LATERAL_LAWS:
            raise ValueError(f"unknown lateral law {lateral_law!r}: use one of {LATERAL_LAWS}")
        if law_history not in LAW_HISTORIES:
            raise ValueError(f"unknown law history {law_history!r}: use one of {LAW_HISTORIES}")
        if not (np.isfinite(pull_down_force_n) and pull_down_force_n >= 0):
            raise ValueError(f"pull_down_force_n must be finite and >= 0, got {pull_down_force_n!r}")
        self.mode = mode
        self.inverse_model = inverse_model
        self.delay_steps = int(delay_steps)
        self.pull_down_force_n = float(pull_down_force_n)
        law = lateral_law if mode == LATERAL else mode
        observer = observer_time_constant_s if mode in (PROPORTIONAL, MINIMUM_VARIANCE) else 0.0
        self.delay_model = delay_model
        self.law_history = law_history
        self._last_measured_m: np.ndarray | None = None
        self.controller = None if mode == OFF else make_controller(law, gain_n_per_m, delay_steps, observer, drag_n_s_per_m, sample_time_s,
                                                                   delay_model, max_delay_steps)

    def carry_history_from(self, previous: "VisualServo") -> bool:
        """After a live parameter change: keep the previous servo's forces in flight when they mean the same here (same
        mode, law, delay and observer; a new gain or inverse model does not change what was applied). Returns whether it did."""
        if previous.mode != self.mode or previous.controller is None or self.controller is None:
            return False
        self._last_measured_m = previous._last_measured_m
        return carry_history(previous.controller, self.controller)

    @property
    def reads_applied(self) -> bool:
        """Whether the law's history takes the output's reports (the delay-aware law with law_history 'applied')."""
        return self.law_history == APPLIED and hasattr(self.controller, "report_applied")

    def report_applied(self, tick: int, currents_a: np.ndarray, frame: int | None) -> str | None:
        """The coil output applied `currents_a` (6,) A from `tick` on, answering `frame` (None: none); the tick and the frame
        in the law's ticks (measured_delay.py). Into the law's history when it reads them (returns what the report was,
        applied_force_history.AS_COMMANDED / HELD / OTHER), else ignored (None)."""
        if not self.reads_applied:
            return None
        position = np.zeros(3) if self._last_measured_m is None else self._last_measured_m

        def force_of(currents: np.ndarray) -> np.ndarray:
            force = self.inverse_model.force_of_currents_n(currents, position)
            return force[..., :2] if self.mode == LATERAL else force
        return self.controller.report_applied(tick, currents_a, frame, force_of)

    @property
    def needs_z(self) -> bool:
        """Whether the law feeds back z: False only in 'lateral' mode, which alone accepts positions without a z."""
        return self.mode != LATERAL

    def reset(self) -> None:
        """Forget the law's history (a clock jump: the forces of before are no longer in flight)."""
        if self.controller is not None:
            self.controller.reset()

    def update(self, measured_m: np.ndarray, setpoint_m: np.ndarray, tick: int | None = None, delay_steps: int | None = None) -> ServoCommand:
        """Currents for the newest measured position (..., 3) and setpoint (..., 3).

        tick, delay_steps: the tick the command acts on and the frame's delay in ticks (measured_delay.py);
        used by the delay-aware law (delay_model 'measured'), ignored by the others (they assume delay_steps)."""
        measured_m = np.asarray(measured_m, dtype=float)
        self._last_measured_m = measured_m
        if tick is not None and hasattr(self.controller, "at"):
            self.controller.at(tick, delay_steps)
        error = np.asarray(setpoint_m, dtype=float) - measured_m
        if self.controller is None:
            zero = np.zeros_like(error)
            allocation = Allocation(
                np.zeros(error.shape[:-1] + (6,)), np.zeros(error.shape[:-1] + (6,)), zero,
                np.ones(error.shape[:-1]), np.zeros(error.shape[:-1], dtype=bool),
            )
            return ServoCommand(error, zero, allocation)
        if self.mode == LATERAL:
            lateral = self.controller.desired_force(error[..., :2], measured_m[..., :2])
            pull = np.full(lateral.shape[:-1] + (1,), -self.pull_down_force_n)
            desired = np.concatenate([lateral, pull], axis=-1)
            allocation = self.inverse_model.allocate(desired, measured_m)
            self._commit(allocation.applied_force_n[..., :2], allocation.currents_a)
            return ServoCommand(error, desired, allocation)
        desired = self.controller.desired_force(error, measured_m)
        allocation = self.inverse_model.allocate(desired, measured_m)
        self._commit(allocation.applied_force_n, allocation.currents_a)
        return ServoCommand(error, desired, allocation, getattr(self.controller, "disturbance_estimate_n", 0.0))

    def _commit(self, applied_force_n: np.ndarray, currents_a: np.ndarray) -> None:
        """The law's history gets the force; one that reads the output's reports also the currents, to know its commands in them."""
        if self.reads_applied:
            self.controller.commit(applied_force_n, currents_a)
        else:
            self.controller.commit(applied_force_n)
