"""The simulator's truth model of the actuator: the six-pole force model plus
magnetic saturation of the poles (paper Fig. 9). The controller does not know it.

Each pole's flux follows its coil current linearly up to a knee and saturates
smoothly beyond (our model, C1 at the knee):

    phi(I) = I                                          for |I| <= I_k
    phi(I) = sign(I) (I_k + I_w tanh((|I| - I_k) / I_w))  beyond,

so the calibrated force gain k_Ihat = k_I I_max^2 holds exactly up to the
knee (1.5 A by default) and grows more slowly beyond, as measured in the
paper. k_I is fixed by the force gain at a reference current: 0.53 pN at
1.2 A (Sec. IV-C), i.e. k_I = 0.368 pN/A^2.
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
    saturation_knee_a: float = 1.5
    saturation_width_a: float = 0.5
    pole_distance_m: float = POLE_DISTANCE_M

    def __post_init__(self) -> None:
        for name in ("force_gain_n", "reference_current_a", "saturation_knee_a", "saturation_width_a", "pole_distance_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"ActuatorTruth.{name} must be finite and positive, got {value!r}")

    @property
    def coefficient_n_per_a2(self) -> float:
        """k_I = k_Ihat / I_ref^2 (valid below the knee), N/A^2."""
        return self.force_gain_n / self.reference_current_a**2

    def pole_flux_a(self, currents_a: np.ndarray) -> np.ndarray:
        """Effective (saturated) current phi(I) of each coil, amperes."""
        current = np.asarray(currents_a, dtype=float)
        excess = np.abs(current) - self.saturation_knee_a
        saturated = np.sign(current) * (self.saturation_knee_a + self.saturation_width_a * np.tanh(excess / self.saturation_width_a))
        return np.where(excess > 0, saturated, current)

    def force_n(self, position_m: np.ndarray, currents_a: np.ndarray) -> np.ndarray:
        """Force (..., 3) in the measurement frame on a bead at position_m (..., 3), measurement frame."""
        p_hat = to_actuation(position_m) / self.pole_distance_m
        charges = pole_charges(self.pole_flux_a(currents_a))
        return to_measurement(self.coefficient_n_per_a2 * normalised_force_from_charges(p_hat, charges))
