"""Inverse force model and current allocation (paper eqs. 5-10).

Coil pairs (1, 2), (3, 4), (5, 6) lie on the actuation axes x_a, y_a, z_a. With
common parts c = (c_x, c_y, c_z) and differences dI, I_1 = (c_x + dI_x)/2,
I_2 = (c_x - dI_x)/2, and so on (normalised currents). Linearised about the
centre (eq. 7):

    F_hat(p_hat, dI) ~= J_dI dI + J_p p_hat
    J_dI = 2 diag(2c_x - c_y - c_z, -c_x + 2c_y - c_z, -c_x - c_y + 2c_z)   (eq. 6)
    J_p  = diag(J_dI)^2 / 2                                                  (eq. 8)
    dI   = J_dI^-1 (F_hat_d - J_p p_hat)                                     (eq. 9)

Our choice of bias: c = (1, 1, -1). It gives J_dI = diag(4, 4, -8) (the ratio
s, s, -2s of the paper's eq. 9), leaves |dI| <= 1 of headroom on every axis, and so
a force capacity of 4 k_Ihat along x_a and y_a and 8 k_Ihat along z_a at the
centre (2.1 pN and 4.2 pN at k_Ihat = 0.53 pN). Among biases with this ratio
it maximises the smallest capacity. Desired forces beyond capacity are scaled
down along their own direction to the largest feasible one and flagged, so
|I_hat_j| <= 1 always holds.

Bad input never gives a non-finite current: a position that is not finite or
not inside the pole tips gives zero current in every coil (zero force), a non-finite desired force is replaced by
zero desired force; both are flagged in Allocation.fallback (codes below,
carried by ControllerStatus.inverse_fallback). The exact inverse
(exact_inverse_force_model.py) adds its own codes and falls back to this model.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .actuator_geometry import POLE_DISTANCE_M, to_actuation, to_measurement
from .force_model import force_n

DEFAULT_BIAS = (1.0, 1.0, -1.0)
"""Common parts (c_x, c_y, c_z) of the normalised pair currents; our choice, see module doc."""

FALLBACK_NONE = 0
"""Allocation.fallback: the model named by the controller's inverse_model was used as asked."""
FALLBACK_OUTSIDE_DOMAIN = 1
"""The position was outside the exact inverse's domain: eq. (9) was used instead."""
FALLBACK_INVALID_POSITION = 2
"""The position was not finite, or not inside the pole tips (|p_i| >= l: no bead can be there): zero current in every coil (zero force)."""
FALLBACK_NONFINITE_FORCE = 3
"""The desired force was not finite: zero desired force was allocated instead."""
FALLBACK_NOT_CONVERGED = 4
"""The exact inverse's Newton iteration did not converge: eq. (9) was used instead."""


def force_jacobian_currents(bias: np.ndarray) -> np.ndarray:
    """Diagonal of J_dI (eq. 6) for bias c (3,)."""
    c = np.asarray(bias, dtype=float)
    return 2.0 * (3.0 * c - c.sum())


def force_jacobian_position(bias: np.ndarray) -> np.ndarray:
    """Diagonal of J_p (eq. 8) for bias c (3,): the anti-spring of the open loop."""
    return force_jacobian_currents(bias) ** 2 / 2.0


@dataclass(frozen=True)
class Allocation:
    """Result of one inverse-model call (arrays broadcast over leading axes)."""

    currents_a: np.ndarray  # (..., 6) coil currents, amperes
    i_hat: np.ndarray  # (..., 6) normalised currents, |i_hat| <= 1
    applied_force_n: np.ndarray  # (..., 3) desired force after scaling, newtons, measurement frame
    scale: np.ndarray  # (...,) factor in [0, 1] applied to the desired force
    saturated: np.ndarray  # (...,) bool, the desired force was beyond capacity
    fallback: np.ndarray = field(default_factory=lambda: np.uint8(FALLBACK_NONE))  # (...,) uint8, FALLBACK_* code


class InverseForceModel:
    """Currents for a desired force at a position, eq. (10): I = Inverse(F_d, p), by the linearised model (eq. 9)."""

    name = "linearised"

    def __init__(
        self,
        force_gain_n: float = 0.53e-12,
        max_current_a: float = 1.2,
        bias: tuple[float, float, float] = DEFAULT_BIAS,
        pole_distance_m: float = POLE_DISTANCE_M,
    ) -> None:
        if not (np.isfinite(force_gain_n) and force_gain_n > 0):
            raise ValueError(f"force_gain_n must be positive, got {force_gain_n!r}")
        if not (np.isfinite(max_current_a) and max_current_a > 0):
            raise ValueError(f"max_current_a must be positive, got {max_current_a!r}")
        c = np.asarray(bias, dtype=float)
        if c.shape != (3,) or np.any(np.abs(c) >= 2.0):
            raise ValueError(f"bias must be three values with |c| < 2 (room for dI), got {bias!r}")
        j_di = force_jacobian_currents(c)
        if np.any(np.abs(j_di) < 1e-6):
            raise ValueError(f"bias {bias!r} makes J_dI singular (2c_i - c_j - c_k = 0 on some axis)")
        self.force_gain_n = float(force_gain_n)
        self.max_current_a = float(max_current_a)
        self.bias = c
        self.pole_distance_m = float(pole_distance_m)
        self.j_di = j_di
        self.j_p = force_jacobian_position(c)
        self.di_limit = 2.0 - np.abs(c)  # |dI_i| <= 2 - |c_i|  <=>  |I_hat| <= 1

    def capacity_n(self) -> np.ndarray:
        """Largest force per actuation axis at the centre, newtons (3,)."""
        return self.force_gain_n * np.abs(self.j_di) * self.di_limit

    def anti_spring_n_per_m(self) -> np.ndarray:
        """Open-loop stiffness k_Ihat J_p / l per actuation axis (positive: pushes outward), N/m."""
        return self.force_gain_n * self.j_p / self.pole_distance_m

    def allocate(self, desired_force_n: np.ndarray, position_m: np.ndarray) -> Allocation:
        """Currents for desired forces (..., 3) at positions (..., 3), both in the measurement frame."""
        force, position = np.broadcast_arrays(np.asarray(desired_force_n, dtype=float), np.asarray(position_m, dtype=float))
        shape = force.shape[:-1]
        force, position = force.reshape(-1, 3), position.reshape(-1, 3)
        valid_position = (np.abs(position) < self.pole_distance_m).all(axis=-1)  # False for NaN too
        finite = np.isfinite(force).all(axis=-1) & valid_position
        if finite.all():  # the usual case, kept short (the controller calls this every tick)
            result = self._allocate_finite(force, position)
            return Allocation(result.currents_a.reshape(shape + (6,)), result.i_hat.reshape(shape + (6,)),
                              result.applied_force_n.reshape(shape + (3,)), result.scale.reshape(shape),
                              result.saturated.reshape(shape), result.fallback.reshape(shape))
        bad_position = ~valid_position
        bad_force = ~finite & ~bad_position
        force = np.where((bad_force | bad_position)[:, None], 0.0, force)
        position = np.where(bad_position[:, None], 0.0, position)
        result = self._allocate_finite(force, position)
        fallback = np.where(bad_force, FALLBACK_NONFINITE_FORCE, np.where(bad_position, FALLBACK_INVALID_POSITION, result.fallback)).astype(np.uint8)
        zero = bad_position[:, None]
        currents = np.where(zero, 0.0, result.currents_a)
        i_hat = np.where(zero, 0.0, result.i_hat)
        applied = np.where(zero, 0.0, result.applied_force_n)
        scale = np.where(bad_position | bad_force, 0.0, result.scale)
        saturated = result.saturated & ~bad_position & ~bad_force
        return Allocation(currents.reshape(shape + (6,)), i_hat.reshape(shape + (6,)), applied.reshape(shape + (3,)),
                          scale.reshape(shape), saturated.reshape(shape), fallback.reshape(shape))

    def _allocate_finite(self, force: np.ndarray, position: np.ndarray) -> Allocation:
        """Eq. (9) for rows (n, 3) of finite desired forces and positions (measurement frame)."""
        # direction and length separately, so that no finite force overflows: F = t u with max |u_i| = 1
        length = np.max(np.abs(force), axis=-1)
        direction = force / np.where(length > 0, length, 1.0)[..., None]
        p_hat = to_actuation(position) / self.pole_distance_m
        gain = 1.0 / self.j_di
        offset = -gain * self.j_p * p_hat  # dI at zero desired force (eq. 9, second term)
        slope = gain * to_actuation(direction) / self.force_gain_n  # dI per newton along the direction
        # largest length t with |t slope + offset| <= limit on every axis
        headroom = self.di_limit - np.sign(slope) * offset
        with np.errstate(divide="ignore", invalid="ignore"):
            per_axis = np.where(np.abs(slope) > 0, headroom / np.abs(slope), np.inf)
        feasible = np.clip(np.min(per_axis, axis=-1), 0.0, None)
        applied_length = np.minimum(length, feasible)
        scale = np.where(length > 0, applied_length / np.where(length > 0, length, 1.0), 1.0)
        saturated = applied_length < length
        d_i = np.clip(applied_length[..., None] * slope + offset, -self.di_limit, self.di_limit)
        i_hat = self._currents_from_differences(d_i)
        applied = applied_length[..., None] * direction
        return Allocation(i_hat * self.max_current_a, i_hat, applied, scale, saturated, np.zeros(length.shape, dtype=np.uint8))

    def _currents_from_differences(self, d_i: np.ndarray) -> np.ndarray:
        """Normalised currents (..., 6) for difference currents dI (..., 3) about the bias (eq. 5)."""
        i_hat = np.empty(d_i.shape[:-1] + (6,))
        i_hat[..., 0::2] = (self.bias + d_i) / 2.0
        i_hat[..., 1::2] = (self.bias - d_i) / 2.0
        return np.clip(i_hat, -1.0, 1.0)  # rounding guard only; the allocation keeps it within

    def linear_force_n(self, i_hat: np.ndarray, position_m: np.ndarray) -> np.ndarray:
        """The linearised model's force (eq. 7), newtons, measurement frame: for checks."""
        i_hat = np.asarray(i_hat, dtype=float)
        d_i = i_hat[..., 0::2] - i_hat[..., 1::2]
        p_hat = to_actuation(position_m) / self.pole_distance_m
        return to_measurement(self.force_gain_n * (self.j_di * d_i + self.j_p * p_hat))

    def force_of_currents_n(self, currents_a: np.ndarray, position_m: np.ndarray) -> np.ndarray:
        """The six-pole model's force (eqs. 1-4), newtons, measurement frame, for any coil currents (..., 6) in amperes
        (zero current: zero force) at positions (..., 3), metres, measurement frame: what a current the output applied
        instead of our command gives (applied_force_history.py)."""
        i_hat = np.asarray(currents_a, dtype=float) / self.max_current_a
        return to_measurement(force_n(to_actuation(np.asarray(position_m, dtype=float)), i_hat, self.force_gain_n, self.pole_distance_m))
