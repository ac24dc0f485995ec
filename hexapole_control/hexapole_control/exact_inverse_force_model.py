"""Exact (nonlinear) inverse of the six-pole force model over the whole workspace.

The paper inverts the force model linearised about the centre (eq. 9) and
names the full-workspace inverse as future work; this module is that inverse.
It keeps the paper's redundancy constraint: the common parts c of the three
coil pairs are fixed (the bias of inverse_force_model.py) and only the three
difference currents dI are solved for, so that, as long as |dI_i| <= |c_i|,
the summed |current| of the six coils is (|c_x| + |c_y| + |c_z|) I_max
whatever the force, and the yoke's saturation (hexapole_sim/actuator_truth.py)
is the same for every command. With that constraint the simulator's truth
*is* the controller's model (force_model.py, eqs. 1-4) below the knee, and
the exact inverse inverts it.

For fixed c the force is a quadratic function of dI at every position
(b is linear in the pole charges q, F_hat = 2 J_b b is bilinear):

    q      = q_0 + A dI                 (A: pair differences, q_0 = K_I i_0)
    b      = b_0 + B dI                 (b_0 = sum_j q_0j v_j, B = V^T A)
    J_b    = J_0 + sum_a dI_a N_a       (J_0 = sum_j q_0j M_j, N_a = sum_j A_ja M_j)
    F_hat  = 2 J_b b
           = 2 J_0 b_0 + 2 (J_0 B + [N_a b_0]_a) dI + 2 sum_a dI_a N_a B dI

with v_j = u_j / r_j^3 and M_j = dv_j/dp = E / r_j^3 - 3 u_j u_j^T / r_j^5,
u_j = p_hat - r_hat_j. At the centre the linear part is J_dI of eq. (6) and
the constant part is zero; the position term of eq. (9), J_p p_hat, is the
first-order part of 2 J_0 b_0. Newton's method with this analytic Jacobian,
started from eq. (9), converges to machine precision in 3-5 steps inside the
box. A desired force beyond capacity is replaced by the largest feasible force
along its own direction: Newton on (dI, t) with F_hat(dI) = t u and the
limiting difference current held at its bound (the axis from eq. 9's
capacity, switched if another one ends up beyond its bound).

Domain: the workspace box widened by EXACT_DOMAIN_MARGIN_M on every side, so
that a bead trapped at the edge of the box, with its Brownian excursions and
transients, is never switched between models. Outside it, or where Newton
does not converge, the allocation falls back to eq. (9) and says so
(Allocation.fallback, carried by ControllerStatus.inverse_fallback).
"""

from __future__ import annotations

import numpy as np

from .actuator_geometry import POLE_DIRECTIONS, POLE_DISTANCE_M, to_actuation, to_measurement
from .force_model import FLUX_DISTRIBUTION
from .inverse_force_model import (
    DEFAULT_BIAS, FALLBACK_NONE, FALLBACK_NOT_CONVERGED, FALLBACK_OUTSIDE_DOMAIN, Allocation, InverseForceModel,
)
from .setpoint_gate import DEFAULT_WORKSPACE_HALF_WIDTH_M

EXACT = "exact"
LINEARISED = "linearised"
INVERSE_MODELS = (EXACT, LINEARISED)
EXACT_DOMAIN_MARGIN_M = 10e-6
"""The exact inverse is used within the workspace box widened by this on every side, metres."""
MAX_NEWTON_STEPS = 12
RESIDUAL_TOLERANCE = 1e-13
"""Convergence: |F_hat(dI) - F_hat_d| (normalised force) at most this times (1 + |F_hat_d|)."""
CAPACITY_GUARD = 2.0
"""Forces whose eq. (9) difference currents exceed this many times the limit are not tried in full (beyond capacity anyway)."""

PAIR_DIFFERENCE = np.zeros((6, 3))
"""A: normalised currents i = i_0 + A dI; I_1,2 = (c_x +- dI_x) / 2 and so on (eq. 5)."""
for _axis in range(3):
    PAIR_DIFFERENCE[2 * _axis, _axis], PAIR_DIFFERENCE[2 * _axis + 1, _axis] = 0.5, -0.5


def quadratic_force_terms(p_hat: np.ndarray, bias: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Terms of F_hat(dI) = f_0 + L dI + (1/2) sum_a dI_a S_a dI at positions p_hat (n, 3), actuation frame.

    Returns f_0 (n, 3), L (n, 3, 3) and S (n, 3, 3, 3) indexed [n, a, i, c], symmetric in a and c,
    so that the Jacobian is L + sum_a dI_a S_a.
    """
    u = p_hat[:, None, :] - POLE_DIRECTIONS  # (n, 6, 3)
    r2 = (u * u).sum(axis=-1)
    inv_r3 = r2 ** -1.5
    v = u * inv_r3[..., None]  # field per unit charge
    m = np.eye(3) * inv_r3[..., None, None] - (3.0 * inv_r3 / r2)[..., None, None] * (u[..., :, None] * u[..., None, :])  # (n, 6, 3, 3)
    q0 = FLUX_DISTRIBUTION @ np.repeat(np.asarray(bias, dtype=float) / 2.0, 2)
    b0 = q0 @ v  # (n, 3)
    b = 0.5 * (v[:, 0::2] - v[:, 1::2]).transpose(0, 2, 1)  # (n, 3, 3): db/d dI = V^T A
    j0 = (q0 @ m.reshape(-1, 6, 9)).reshape(-1, 3, 3)  # sum_j q_0j M_j
    n_a = 0.5 * (m[:, 0::2] - m[:, 1::2])  # (n, 3, 3, 3): N_a = sum_j A_ja M_j
    f0 = 2.0 * (j0 @ b0[..., None])[..., 0]
    linear = 2.0 * (j0 @ b + (n_a @ b0[:, None, :, None])[..., 0].transpose(0, 2, 1))
    quadratic = 2.0 * n_a @ b[:, None, :, :]  # [n, a, i, c]: the second-order term is sum_{a, c} dI_a P[a, i, c] dI_c
    return f0, linear, quadratic + quadratic.transpose(0, 3, 2, 1)


def _curvature(d_i: np.ndarray, symmetric: np.ndarray) -> np.ndarray:
    """sum_a dI_a S_a (n, 3, 3); matmul rather than einsum, which costs more than the sum for one row."""
    n = d_i.shape[0]
    return (d_i[:, None, :] @ symmetric.reshape(n, 3, 9)).reshape(n, 3, 3)


def _force(terms, d_i: np.ndarray) -> np.ndarray:
    f0, linear, symmetric = terms
    return f0 + ((linear + 0.5 * _curvature(d_i, symmetric)) @ d_i[..., None])[..., 0]


def _force_and_jacobian(terms, d_i: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    f0, linear, symmetric = terms
    curvature = _curvature(d_i, symmetric)
    force = f0 + ((linear + 0.5 * curvature) @ d_i[..., None])[..., 0]
    return force, linear + curvature


class ExactInverseForceModel(InverseForceModel):
    """Currents whose force under the six-pole model equals the desired one, anywhere in the box (eq. 10 without eq. 7)."""

    name = EXACT

    def __init__(self, force_gain_n: float = 0.53e-12, max_current_a: float = 1.2, bias: tuple[float, float, float] = DEFAULT_BIAS,
                 pole_distance_m: float = POLE_DISTANCE_M, workspace_half_width_m=DEFAULT_WORKSPACE_HALF_WIDTH_M) -> None:
        super().__init__(force_gain_n, max_current_a, bias, pole_distance_m)
        self.domain_half_width_m = np.asarray(workspace_half_width_m, dtype=float) + EXACT_DOMAIN_MARGIN_M

    def _allocate_finite(self, force: np.ndarray, position: np.ndarray) -> Allocation:
        """Rows (n, 3) of finite forces and positions, measurement frame."""
        inside = np.all(np.abs(position) <= self.domain_half_width_m, axis=-1)
        fallback = np.where(inside, FALLBACK_NONE, FALLBACK_OUTSIDE_DOMAIN).astype(np.uint8)
        n = force.shape[0]
        d_i, length, ok = np.zeros((n, 3)), np.zeros(n), np.zeros(n, dtype=bool)
        if inside.all():
            d_i, length, ok = self._solve(force, position)
        elif inside.any():
            d_i[inside], length[inside], ok[inside] = self._solve(force[inside], position[inside])
        fallback[inside & ~ok] = FALLBACK_NOT_CONVERGED
        if ok.all():  # the usual case, kept short
            d_i = np.clip(d_i, -self.di_limit, self.di_limit)
            i_hat = self._currents_from_differences(d_i)
            wanted = np.abs(force).max(axis=-1)
            applied_length = np.minimum(wanted, length)
            ratio = np.where(wanted > 0, applied_length / np.where(wanted > 0, wanted, 1.0), 1.0)
            return Allocation(i_hat * self.max_current_a, i_hat, ratio[:, None] * force, ratio, applied_length < wanted, fallback)
        if not ok.all():  # eq. (9) where the exact inverse is not used
            result = super()._allocate_finite(force, position)
            if not ok.any():
                return _with_fallback(result, fallback)
        else:
            result = Allocation(np.empty((n, 6)), np.empty((n, 6)), np.empty((n, 3)), np.empty(n), np.empty(n, dtype=bool))
        d_i, length = np.clip(d_i[ok], -self.di_limit, self.di_limit), length[ok]
        i_hat = self._currents_from_differences(d_i)
        wanted = np.max(np.abs(force[ok]), axis=-1)
        applied_length = np.minimum(wanted, length)
        positive = np.where(wanted > 0, wanted, 1.0)
        result.i_hat[ok] = i_hat
        result.currents_a[ok] = i_hat * self.max_current_a
        result.applied_force_n[ok] = (applied_length / positive)[:, None] * force[ok]
        result.scale[ok] = np.where(wanted > 0, applied_length / positive, 1.0)
        result.saturated[ok] = applied_length < wanted
        return _with_fallback(result, fallback)

    def _solve(self, force: np.ndarray, position: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Difference currents dI (n, 3), the applied length (max-norm, N) and convergence (n,) for finite rows."""
        p_hat = to_actuation(position) / self.pole_distance_m
        terms = quadratic_force_terms(p_hat, self.bias)
        target = to_actuation(force) / self.force_gain_n
        start = (target - self.j_p * p_hat) / self.j_di  # eq. (9)
        # forces far beyond eq. (9)'s capacity are not tried in full: they are beyond capacity anyway
        tried = np.abs(start).max(axis=-1) <= CAPACITY_GUARD * self.di_limit.max()
        wanted = np.abs(force).max(axis=-1)
        if tried.all():
            d_i, ok = self._newton(terms, target, start)
        else:
            d_i, ok = start.copy(), np.zeros(start.shape[0], dtype=bool)
            if tried.any():
                d_i[tried], ok[tried] = self._newton(tuple(t[tried] for t in terms), target[tried], start[tried])
        full = ok & (np.abs(d_i) <= self.di_limit * (1 + 1e-12)).all(axis=-1)
        if full.all():
            return d_i, wanted, full
        length = np.where(full, wanted, 0.0)
        rows = np.flatnonzero(~full)
        direction = to_actuation(force[rows] / np.where(wanted[rows] > 0, wanted[rows], 1.0)[:, None]) / self.force_gain_n  # F_hat per newton
        linear_capacity = self._linear_capacity(direction, p_hat[rows])
        d_c, t_c, ok_c = self._capacity(tuple(t[rows] for t in terms), direction, p_hat[rows], linear_capacity)
        d_i[rows], length[rows], ok = d_c, t_c, full
        ok[rows] = ok_c
        return d_i, length, ok

    def _linear_capacity(self, direction: np.ndarray, p_hat: np.ndarray) -> np.ndarray:
        """Eq. (9)'s largest feasible length along `direction` (F_hat per newton, actuation frame)."""
        slope = direction / self.j_di
        offset = -self.j_p * p_hat / self.j_di
        headroom = self.di_limit - np.sign(slope) * offset
        with np.errstate(divide="ignore", invalid="ignore"):
            per_axis = np.where(np.abs(slope) > 0, headroom / np.abs(slope), np.inf)
        return np.clip(np.min(per_axis, axis=-1), 0.0, None)

    def _newton(self, terms, target: np.ndarray, start: np.ndarray, steps: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        d_i = start
        tolerance = RESIDUAL_TOLERANCE * (1.0 + np.abs(target).max(axis=-1))
        for _ in range(MAX_NEWTON_STEPS if steps is None else min(steps, MAX_NEWTON_STEPS)):
            force, jacobian = _force_and_jacobian(terms, d_i)
            residual = force - target
            done = np.abs(residual).max(axis=-1) <= tolerance
            if done.all():
                return d_i, done
            d_i = d_i - np.linalg.solve(jacobian, residual[..., None])[..., 0]
            if not np.isfinite(d_i).all():
                d_i = np.where(np.isfinite(d_i), d_i, start)
        residual = _force(terms, d_i) - target
        return d_i, np.abs(residual).max(axis=-1) <= tolerance

    def _capacity(self, terms, direction: np.ndarray, p_hat: np.ndarray, linear_capacity: np.ndarray):
        """Largest t with F_hat(dI) = t direction and |dI| <= limit: Newton on (dI, t) with one dI held at its bound."""
        n = direction.shape[0]
        t = linear_capacity.copy()
        # start on the right branch: two Newton steps towards the exact solution for eq. (9)'s capacity
        # (enough to tell which axis it pushes hardest; the bounded solve below converges from there)
        start, _ = self._newton(terms, t[:, None] * direction, (t[:, None] * direction - self.j_p * p_hat) / self.j_di, steps=2)
        active = np.argmax(np.abs(start) / self.di_limit, axis=-1)
        d_i = start.copy()
        ok = np.zeros(n, dtype=bool)
        rows = np.arange(n)
        for _ in range(3):  # the active bound may move to another axis
            sign = np.sign(d_i[rows, active])
            bound = np.where(sign == 0, 1.0, sign) * self.di_limit[active]
            d_i = d_i.copy()
            d_i[rows, active] = bound
            tolerance = RESIDUAL_TOLERANCE * (1.0 + t * np.max(np.abs(direction), axis=-1))
            # unknowns: the two free difference currents and t; the Jacobian is J with the active column replaced by -u
            for _ in range(MAX_NEWTON_STEPS):
                force, jacobian = _force_and_jacobian(terms, d_i)
                residual = force - t[:, None] * direction
                if (np.abs(residual).max(axis=-1) <= tolerance).all():
                    break
                jacobian[rows, :, active] = -direction
                step = np.linalg.solve(jacobian, residual[..., None])[..., 0]
                t = t - step[rows, active]
                step[rows, active] = 0.0
                d_i = d_i - step
            residual = _force(terms, d_i) - t[:, None] * direction
            converged = np.isfinite(d_i).all(axis=-1) & np.isfinite(t) & (np.abs(residual).max(axis=-1) <= tolerance) & (t >= 0)
            worst = np.argmax(np.abs(d_i) / self.di_limit, axis=-1)
            within = np.max(np.abs(d_i) / self.di_limit, axis=-1) <= 1 + 1e-12
            ok = converged & within
            if np.all(ok | ~converged):
                break
            active = np.where(ok, active, worst)
            d_i = np.where(np.isfinite(d_i), d_i, start)
            t = np.where(np.isfinite(t), t, linear_capacity)
        return d_i, np.clip(t, 0.0, None), ok

    def exact_force_n(self, i_hat: np.ndarray, position_m: np.ndarray) -> np.ndarray:
        """The six-pole model's force for normalised currents (..., 6) at positions (..., 3), newtons, measurement frame."""
        p_hat = to_actuation(np.asarray(position_m, dtype=float).reshape(-1, 3)) / self.pole_distance_m
        i_hat = np.asarray(i_hat, dtype=float).reshape(-1, 6)
        d_i = i_hat[:, 0::2] - i_hat[:, 1::2]
        force = _force(quadratic_force_terms(p_hat, self.bias), d_i)
        return to_measurement(self.force_gain_n * force).reshape(np.broadcast_shapes(np.shape(position_m), (3,)))


def _with_fallback(result: Allocation, fallback: np.ndarray) -> Allocation:
    return Allocation(result.currents_a, result.i_hat, result.applied_force_n, result.scale, result.saturated, fallback)


def make_inverse_model(kind: str, force_gain_n: float, max_current_a: float, bias, workspace_half_width_m=DEFAULT_WORKSPACE_HALF_WIDTH_M) -> InverseForceModel:
    """The inverse model named by the controller parameter `inverse_model` ('exact' or 'linearised')."""
    if kind == EXACT:
        return ExactInverseForceModel(force_gain_n, max_current_a, tuple(bias), workspace_half_width_m=workspace_half_width_m)
    if kind == LINEARISED:
        return InverseForceModel(force_gain_n, max_current_a, tuple(bias))
    raise ValueError(f"unknown inverse_model {kind!r}: use one of {INVERSE_MODELS}")
