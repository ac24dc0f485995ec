"""The simulator's truth model of the actuator: the six-pole force model plus
magnetic saturation of the yoke (paper Fig. 9). The controller does not know it.

The six poles share one yoke (Sec. II-B), so what saturates is the yoke's
flux, driven by the summed magnetomotive force of the six coils. Our lumped
model: with S = sum_j |I_j| (amperes), every coil's effective current is
scaled by g(S) / S, where

    g(S) = S                                   for S <= S_k
    g(S) = S_k + slope (S - S_k)               beyond (the iron's differential
                                               permeability drops at the knee)

With the inverse model's allocation (I_1,2 = I_max (c_x +- dI_x) / 2, ...,
|dI| <= |c|) the sum is S = (|c_x| + |c_y| + |c_z|) I_max whatever force is
commanded, so the saturation depends on I_max alone: the calibrated force gain
k_Ihat = k_I I_max^2 holds exactly up to I_max = S_k / 3 (1.5 A by default:
S_k = 4.5 A) for every axis alike, and beyond it grows as
k_I I_max^2 (g(S) / S)^2, more slowly, as measured in the paper. Keeping
I_max <= 1.5 A keeps the actuator linear, which is why the paper limits the
current (Sec. II-B). k_I is fixed by the force gain at a reference current:
0.53 pN at 1.2 A (Sec. IV-C), i.e. k_I = 0.368 pN/A^2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hexapole_control.actuator_geometry import POLE_DISTANCE_M, to_actuation, to_measurement
from hexapole_control.force_model import normalised_force_from_charges, pole_charges


@dataclass(frozen=True)
class ActuatorTruth:
    """Forward model with saturating pole flux; currents in amperes, forces in newtons."""

    force_gain_n: float = 0.53e-12
    reference_current_a: float = 1.2
    saturation_knee_a: float = 4.5  # S_k: summed |coil current| at the knee, A (I_max = 1.5 A under the default bias)
    saturation_slope: float = 0.3  # dg/dS beyond the knee (dimensionless, 0 < slope <= 1)
    pole_distance_m: float = POLE_DISTANCE_M

    def __post_init__(self) -> None:
        if not (0 < self.saturation_slope <= 1):
            raise ValueError(f"ActuatorTruth.saturation_slope must be in (0, 1], got {self.saturation_slope!r}")
        for name in ("force_gain_n", "reference_current_a", "saturation_knee_a", "pole_distance_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"ActuatorTruth.{name} must be finite and positive, got {value!r}")

    @property
    def coefficient_n_per_a2(self) -> float:
        """k_I = k_Ihat / I_ref^2 (valid below the knee), N/A^2."""
        return self.force_gain_n / self.reference_current_a**2

    def pole_flux_a(self, currents_a: np.ndarray) -> np.ndarray:
        """Effective (saturated) current of each coil (..., 6), amperes: I g(S) / S with S = sum |I|."""
        current = np.asarray(currents_a, dtype=float)
        total = np.sum(np.abs(current), axis=-1, keepdims=True)
        excess = total - self.saturation_knee_a
        scale = np.where(excess > 0, (self.saturation_knee_a + self.saturation_slope * excess) / np.where(total > 0, total, 1.0), 1.0)
        return current * scale

    def force_n(self, position_m: np.ndarray, currents_a: np.ndarray) -> np.ndarray:
        """Force (..., 3) in the measurement frame on a bead at position_m (..., 3), measurement frame."""
        p_hat = to_actuation(position_m) / self.pole_distance_m
        charges = pole_charges(self.pole_flux_a(currents_a))
        return to_measurement(self.coefficient_n_per_a2 * normalised_force_from_charges(p_hat, charges))
