"""Control laws on the feedback-linearised bead (paper Sec. IV).

After the inverse model the bead is a pure integrator with a d-step delay
(eq. 17): x_m(k) - x_m(k-1) = (t_s/gamma) q^d F(k-1) + eps(k). Both laws act
elementwise on arrays of any shape (axes, beads, noise channels), with gains
in N/m that may be arrays broadcasting against the error.

- Proportional (eq. 12): F(k) = K_p e(k).
- Minimum variance (eq. 18, generalised to d steps):
  F(k) = K (d+1) e(k) - sum_{i=1..d} F(k-i), i.e. C(q) = K (d+1) / (1 + q + ... + q^d);
  K = gamma / ((d+1) t_s) is the optimum, giving x_m(k) = eps(k) + ... + eps(k-d)
  and var(x_m) = (d+1) 2 k_B T t_s / gamma (eq. 20 for d = 2).

The history of the minimum-variance law holds the forces *applied* (after
scaling to the actuator's capacity), not the ones asked for, so that
saturation cannot wind it up.
"""

from __future__ import annotations

import numpy as np

from .stability import MINIMUM_VARIANCE, PROPORTIONAL, stability_bound_n_per_m


def _gain_against(gain: np.ndarray, error: np.ndarray) -> np.ndarray:
    """A scalar gain as it is; a gain per bead (B,) against errors (B, 3) gets a trailing axis."""
    return gain[..., None] if gain.ndim and np.ndim(error) > gain.ndim else gain


class ProportionalController:
    """F = K_p e (eq. 12); gain in N/m."""

    law = PROPORTIONAL

    def __init__(self, gain_n_per_m, delay_steps: int = 2) -> None:
        self.gain_n_per_m = np.asarray(gain_n_per_m, dtype=float)
        self.delay_steps = int(delay_steps)

    def desired_force(self, error_m: np.ndarray) -> np.ndarray:
        """Force (N) asked for the position error e = x_d - x_m (m)."""
        return _gain_against(self.gain_n_per_m, error_m) * np.asarray(error_m, dtype=float)

    def commit(self, applied_force_n: np.ndarray) -> None:
        """Record the force actually applied (the P law keeps no history)."""

    def reset(self) -> None:
        """Forget the history (none for the P law)."""

    @property
    def static_stiffness_n_per_m(self) -> np.ndarray:
        """Force per unit steady error; a constant force f leaves an offset f / stiffness."""
        return self.gain_n_per_m


class MinimumVarianceController:
    """C(q) = K (d+1) / (1 + q + ... + q^d) (eq. 18 for d = 2); gain K in N/m."""

    law = MINIMUM_VARIANCE

    def __init__(self, gain_n_per_m, delay_steps: int = 2) -> None:
        if int(delay_steps) < 1:
            raise ValueError(f"delay_steps must be >= 1, got {delay_steps!r}")
        self.gain_n_per_m = np.asarray(gain_n_per_m, dtype=float)
        self.delay_steps = int(delay_steps)
        self._history: list[np.ndarray] = []  # applied forces, newest first

    @staticmethod
    def optimal_gain_n_per_m(drag_n_s_per_m: float, sample_time_s: float, delay_steps: int = 2) -> float:
        """gamma / ((d+1) t_s): 1.76e-6 N/m for the paper's bead and d = 2."""
        return drag_n_s_per_m / ((delay_steps + 1) * sample_time_s)

    def desired_force(self, error_m: np.ndarray) -> np.ndarray:
        force = _gain_against(self.gain_n_per_m, error_m) * (self.delay_steps + 1) * np.asarray(error_m, dtype=float)
        for past in self._history:
            force = force - past
        return force

    def commit(self, applied_force_n: np.ndarray) -> None:
        self._history.insert(0, np.array(applied_force_n, dtype=float))
        del self._history[self.delay_steps:]

    def reset(self) -> None:
        self._history.clear()

    @property
    def static_stiffness_n_per_m(self) -> np.ndarray:
        """C(q = 1) = K: a constant force f leaves a steady offset f / K."""
        return self.gain_n_per_m


def make_controller(law: str, gain_n_per_m, delay_steps: int = 2):
    """The controller for a law name ('proportional' or 'minimum_variance')."""
    if law == PROPORTIONAL:
        return ProportionalController(gain_n_per_m, delay_steps)
    if law == MINIMUM_VARIANCE:
        return MinimumVarianceController(gain_n_per_m, delay_steps)
    raise ValueError(f"unknown control law {law!r}: use {PROPORTIONAL!r} or {MINIMUM_VARIANCE!r}")


def paper_stability_bound_n_per_m(law: str, delay_steps: int, sample_time_s: float, drag_n_s_per_m: float) -> float:
    """Largest stable gain of the paper's point-sampled discrete model (3.27e-6 N/m for P, d = 2)."""
    return stability_bound_n_per_m(law, delay_steps, sample_time_s, drag_n_s_per_m, exposure_time_s=0.0)
