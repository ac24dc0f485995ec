"""Closed-loop characteristic roots and stability bounds of the sampled loop.

Per axis the sampled plant, with a measurement that is the exposure average
of the frame taken d steps earlier (paper eq. 17 plus exposure averaging), is

    M(q) = q^d [ (t_s/gamma) q + c (1 - q)^2 ] / (1 - q) * F(q),   q = z^-1,

with c = E / (8 gamma) for an exposure E centred on the frame's tick
(c = 0 is the paper's point-sampled model). The control laws are
proportional, F = K e, and minimum variance (eq. 18 generalised to d steps),
F = K (d+1) e / (1 + q + ... + q^d). The loop is stable when every root of
the characteristic polynomial, in z, lies inside the unit circle.

With the disturbance observer of controllers.py (gain alpha per tick,
H(q) = alpha / (1 - (1 - alpha) q), the law's history holding F + f_hat):
F = C e - H r with r = (1 - q) M / (t_s / gamma) - q^(d+1) F, and
(1 - q) M / (t_s / gamma) - q^(d+1) = q^d (E / 8 t_s) (1 - q)^2 per unit F, so

    (1 - (1 - alpha) q) [C_d (1 - q) + C_n G_n] + alpha C_d q^d (E / 8 t_s) (1 - q)^3 = 0,

G_n the plant's numerator above: the plain law's polynomial times the
observer's own pole, plus a term that vanishes for a point sample (E = 0).
"""

from __future__ import annotations

import numpy as np
from numpy.polynomial import polynomial as P

PROPORTIONAL = "proportional"
MINIMUM_VARIANCE = "minimum_variance"


def _characteristic_q(law: str, gain: float, delay_steps: int, sample_time_s: float, drag: float, exposure_time_s: float,
                      observer_gain: float = 0.0) -> np.ndarray:
    """Coefficients (ascending powers of q) of the closed-loop characteristic polynomial."""
    d = int(delay_steps)
    c = exposure_time_s / (8.0 * drag)
    plant_num = P.polymul(np.r_[np.zeros(d), 1.0], P.polyadd([0.0, sample_time_s / drag], c * np.array([1.0, -2.0, 1.0])))
    plant_den = np.array([1.0, -1.0])
    if law == PROPORTIONAL:
        ctrl_num, ctrl_den = np.array([gain]), np.array([1.0])
    elif law == MINIMUM_VARIANCE:
        ctrl_num, ctrl_den = np.array([gain * (d + 1)]), np.ones(d + 1)
    else:
        raise ValueError(f"unknown control law {law!r}")
    plain = P.polyadd(P.polymul(plant_den, ctrl_den), P.polymul(plant_num, ctrl_num))
    if observer_gain == 0.0:
        return plain
    observer_den = np.array([1.0, -(1.0 - observer_gain)])
    blur = P.polymul(np.r_[np.zeros(d), observer_gain * exposure_time_s / (8.0 * sample_time_s)], P.polypow([1.0, -1.0], 3))
    return P.polyadd(P.polymul(observer_den, plain), P.polymul(ctrl_den, blur))


def characteristic_roots(law: str, gain_n_per_m: float, delay_steps: int, sample_time_s: float, drag_n_s_per_m: float, exposure_time_s: float = 0.0,
                         observer_gain: float = 0.0) -> np.ndarray:
    """Closed-loop poles in z for the given law and gain (N/m), with the disturbance observer when observer_gain > 0."""
    coeffs = np.trim_zeros(_characteristic_q(law, gain_n_per_m, delay_steps, sample_time_s, drag_n_s_per_m, exposure_time_s, observer_gain), "b")
    # a0 + a1 q + ... + an q^n = 0  <=>  a0 z^n + a1 z^(n-1) + ... + an = 0
    return np.roots(coeffs)


def spectral_radius(law: str, gain_n_per_m: float, delay_steps: int, sample_time_s: float, drag_n_s_per_m: float, exposure_time_s: float = 0.0,
                    observer_gain: float = 0.0) -> float:
    """Largest |pole|; below 1 means stable."""
    roots = characteristic_roots(law, gain_n_per_m, delay_steps, sample_time_s, drag_n_s_per_m, exposure_time_s, observer_gain)
    return float(np.max(np.abs(roots))) if roots.size else 0.0  # no roots: every pole at z = 0 (dead-beat)


def stability_bound_n_per_m(law: str, delay_steps: int, sample_time_s: float, drag_n_s_per_m: float, exposure_time_s: float = 0.0) -> float:
    """Largest stable gain (N/m) by bisection; for P with d = 2, c = 0: 0.618 gamma / t_s."""
    low, high = 0.0, drag_n_s_per_m / sample_time_s
    while spectral_radius(law, high, delay_steps, sample_time_s, drag_n_s_per_m, exposure_time_s) < 1.0:
        low, high = high, 2.0 * high
    for _ in range(80):
        mid = 0.5 * (low + high)
        if spectral_radius(law, mid, delay_steps, sample_time_s, drag_n_s_per_m, exposure_time_s) < 1.0:
            low = mid
        else:
            high = mid
    return low
