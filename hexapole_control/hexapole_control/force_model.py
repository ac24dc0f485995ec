"""Forward force model of the six-pole actuator (paper Sec. II-A, eqs. 1-4).

Each pole tip j is a magnetic point charge q_j at r_hat_j (normalised by l).
With q = K_I I_hat and K_I = E - (1/6) 1 1^T (the yoke removes the common mode),

    b(p_hat)        = sum_j q_j (p_hat - r_hat_j) / |p_hat - r_hat_j|^3
    F_hat(p_hat, I) = grad_p_hat |b|^2 = 2 J_b^T b
    F               = k_Ihat F_hat,     k_Ihat = k_I I_max^2            (eq. 3)

with J_b = sum_j q_j (E / r_j^3 - 3 u_j u_j^T / r_j^5), u_j = p_hat - r_hat_j.
All functions work in the actuation frame and broadcast over leading axes.
"""

from __future__ import annotations

import numpy as np

from .actuator_geometry import POLE_DIRECTIONS

FLUX_DISTRIBUTION = np.eye(6) - np.ones((6, 6)) / 6.0
"""K_I: maps normalised coil currents to pole charges; removes the common mode."""


def pole_charges(currents: np.ndarray) -> np.ndarray:
    """Pole charges q = K_I I for currents (..., 6) (any unit; q has the same)."""
    return np.asarray(currents, dtype=float) @ FLUX_DISTRIBUTION.T


def normalised_field(p_hat: np.ndarray, charges: np.ndarray) -> np.ndarray:
    """Field b (..., 3) at normalised positions p_hat (..., 3) from pole charges (..., 6)."""
    u = np.asarray(p_hat, dtype=float)[..., None, :] - POLE_DIRECTIONS  # (..., 6, 3)
    r = np.linalg.norm(u, axis=-1)
    return np.einsum("...j,...jk->...k", charges / r**3, u)


def normalised_force_from_charges(p_hat: np.ndarray, charges: np.ndarray) -> np.ndarray:
    """grad |b|^2 (..., 3) at p_hat for pole charges (..., 6), by the analytic gradient."""
    u = np.asarray(p_hat, dtype=float)[..., None, :] - POLE_DIRECTIONS
    r = np.linalg.norm(u, axis=-1)
    b = np.einsum("...j,...jk->...k", charges / r**3, u)
    u_dot_b = np.einsum("...jk,...k->...j", u, b)
    term_b = (charges / r**3).sum(axis=-1)[..., None] * b
    term_u = np.einsum("...j,...jk->...k", 3.0 * charges * u_dot_b / r**5, u)
    return 2.0 * (term_b - term_u)


def normalised_force(p_hat: np.ndarray, i_hat: np.ndarray) -> np.ndarray:
    """F_hat (..., 3) for normalised currents I_hat (..., 6) in [-1, 1] (eq. 3 without k_Ihat)."""
    return normalised_force_from_charges(p_hat, pole_charges(i_hat))


def force_n(position_a_m: np.ndarray, i_hat: np.ndarray, force_gain_n: float, pole_distance_m: float) -> np.ndarray:
    """Force in newtons (actuation frame) on the bead at position_a_m (metres): k_Ihat F_hat."""
    return force_gain_n * normalised_force(np.asarray(position_a_m) / pole_distance_m, i_hat)
