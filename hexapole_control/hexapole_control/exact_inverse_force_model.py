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
started from eq. (9), converges in 3-5 steps inside the box to a residual of
RESIDUAL_TOLERANCE. A desired force beyond capacity is replaced by the
largest feasible force along its own direction: Newton on (dI, t) with
F_hat(dI) = t u and one difference current held at its bound (tried first on
the axis that two Newton steps towards the exact solution at eq. 9's capacity
push hardest, then on the others, until the other two currents are within
their limits); where that start is too far off, a bisection on t along the
solution path from zero force brackets the capacity first
(_capacity_by_continuation).

The solve is compiled (numba, one loop over the rows, scalar 3 x 3
arithmetic): the controller calls it with one row per tick, and as numpy
expressions the beyond-capacity path was some 500 small array operations
whose call overhead, not the arithmetic, set its time (docs/inverse-model.md,
"Cost"). Compiled on first use (about 7 s of CPU) and cached on disk beside
the module (numba's cache=True), so a later process loads it in about 0.3 s
of CPU. The module's constants are read by the kernels when they compile,
except MAX_NEWTON_STEPS, RESIDUAL_TOLERANCE and CAPACITY_GUARD, which every
call passes.

Domain: the workspace box widened by EXACT_DOMAIN_MARGIN_M on every side, so
that a bead trapped at the edge of the box, with its Brownian excursions and
transients, is never switched between models. Outside it, or where Newton
does not converge, the allocation falls back to eq. (9) and says so
(Allocation.fallback, carried by ControllerStatus.inverse_fallback).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .actuator_geometry import POLE_DIRECTIONS, POLE_DISTANCE_M, to_actuation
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
PRELIMINARY_STEPS = 2
"""Newton steps towards the exact solution at eq. (9)'s capacity that pick the limiting axis beyond capacity."""
CONTINUATION_BRACKET = 1e-3
"""Relative width of the bisection bracket on the capacity before the bounded Newton solve (_capacity_by_continuation)."""
CONTINUATION_EXPANSIONS = 8
"""Doublings of eq. (9)'s capacity tried for a first infeasible force (_capacity_by_continuation)."""
CACHE = True


def pole_charges_at_bias(bias) -> np.ndarray:
    """q_0 = K_I i_0 (6,): the pole charges of the bias alone (normalised currents c / 2 in each coil of a pair)."""
    return FLUX_DISTRIBUTION @ np.repeat(np.asarray(bias, dtype=float) / 2.0, 2)


@njit(cache=CACHE, nogil=True)
def _row_terms(p_hat, q0):
    """f_0 (3,), L (3, 3) and S (3, 3, 3) [a, i, c] of F_hat(dI) = f_0 + L dI + (1/2) sum_a dI_a S_a dI at one p_hat (3,)."""
    b0 = np.zeros(3)
    big_b = np.zeros((3, 3))  # db/d dI = V^T A, [i, a]
    j0 = np.zeros((3, 3))  # sum_j q_0j M_j
    n_a = np.zeros((3, 3, 3))  # N_a = sum_j A_ja M_j, [a, i, k]
    u = np.empty(3)
    for j in range(6):
        r2 = 0.0
        for i in range(3):
            u[i] = p_hat[i] - POLE_DIRECTIONS[j, i]
            r2 += u[i] * u[i]
        inv_r3 = r2 ** -1.5
        inv_r5 = 3.0 * inv_r3 / r2
        half = 0.5 if j % 2 == 0 else -0.5  # A: I_1,2 = (c_x +- dI_x) / 2 and so on (eq. 5)
        axis = j // 2
        for i in range(3):
            v = u[i] * inv_r3  # field per unit charge
            b0[i] += q0[j] * v
            big_b[i, axis] += half * v
            for k in range(3):
                m = (inv_r3 if i == k else 0.0) - inv_r5 * u[i] * u[k]
                j0[i, k] += q0[j] * m
                n_a[axis, i, k] += half * m
    f0 = np.zeros(3)
    linear = np.zeros((3, 3))
    product = np.zeros((3, 3, 3))  # P_a = 2 N_a B: the second-order term is sum_{a, c} dI_a P[a, i, c] dI_c
    for i in range(3):
        for k in range(3):
            f0[i] += 2.0 * j0[i, k] * b0[k]
        for a in range(3):
            s = 0.0
            for k in range(3):
                s += j0[i, k] * big_b[k, a] + n_a[a, i, k] * b0[k]
            linear[i, a] = 2.0 * s
            for c in range(3):
                s = 0.0
                for k in range(3):
                    s += n_a[a, i, k] * big_b[k, c]
                product[a, i, c] = 2.0 * s
    symmetric = np.empty((3, 3, 3))
    for a in range(3):
        for i in range(3):
            for c in range(3):
                symmetric[a, i, c] = product[a, i, c] + product[c, i, a]
    return f0, linear, symmetric


@njit(cache=CACHE, nogil=True)
def _force_and_jacobian(f0, linear, symmetric, d_i):
    """F_hat(dI) (3,) and its Jacobian L + sum_a dI_a S_a (3, 3)."""
    force = np.empty(3)
    jacobian = np.empty((3, 3))
    for i in range(3):
        f = f0[i]
        for c in range(3):
            curvature = 0.0
            for a in range(3):
                curvature += d_i[a] * symmetric[a, i, c]
            jacobian[i, c] = linear[i, c] + curvature
            f += (linear[i, c] + 0.5 * curvature) * d_i[c]
        force[i] = f
    return force, jacobian


@njit(cache=CACHE, nogil=True)
def _solve3(matrix, rhs):
    """x with matrix x = rhs (3 x 3), Gaussian elimination with partial pivoting; non-finite when singular."""
    a = matrix.copy()
    x = rhs.copy()
    for col in range(3):
        pivot = col
        for row in range(col + 1, 3):
            if abs(a[row, col]) > abs(a[pivot, col]):
                pivot = row
        if pivot != col:
            for k in range(3):
                a[col, k], a[pivot, k] = a[pivot, k], a[col, k]
            x[col], x[pivot] = x[pivot], x[col]
        for row in range(col + 1, 3):
            factor = a[row, col] / a[col, col]
            for k in range(col, 3):
                a[row, k] -= factor * a[col, k]
            x[row] -= factor * x[col]
    for col in range(2, -1, -1):
        s = x[col]
        for k in range(col + 1, 3):
            s -= a[col, k] * x[k]
        x[col] = s / a[col, col]
    return x


@njit(cache=CACHE, nogil=True)
def _within(residual, tolerance):
    """Every |residual_i| <= tolerance (False for NaN)."""
    for i in range(3):
        if not abs(residual[i]) <= tolerance:
            return False
    return True


@njit(cache=CACHE, nogil=True)
def _largest_ratio(d_i, limit):
    """(axis, value) of the largest |dI_i| / limit_i; the first NaN wins, as numpy's argmax."""
    best, value = 0, abs(d_i[0]) / limit[0]
    for i in range(1, 3):
        r = abs(d_i[i]) / limit[i]
        if not value != value and (r > value or r != r):
            best, value = i, r
    return best, value


@njit(cache=CACHE, nogil=True)
def _residual(force, scale, vector):
    """force - scale vector (3,)."""
    out = np.empty(3)
    for i in range(3):
        out[i] = force[i] - scale * vector[i]
    return out


@njit(cache=CACHE, nogil=True)
def _scaled(vector, scale):
    """scale vector (3,)."""
    out = np.empty(3)
    for i in range(3):
        out[i] = scale * vector[i]
    return out


@njit(cache=CACHE, nogil=True)
def _eq9(force, scale, p_hat, j_di, j_p):
    """Eq. (9)'s difference currents (3,) for the normalised force scale * force at p_hat."""
    out = np.empty(3)
    for i in range(3):
        out[i] = (scale * force[i] - j_p[i] * p_hat[i]) / j_di[i]
    return out


@njit(cache=CACHE, nogil=True)
def _newton(f0, linear, symmetric, target, start, steps, residual_tolerance):
    """Newton on F_hat(dI) = target from start, at most `steps` steps: (dI, converged)."""
    d_i = start.copy()
    tolerance = residual_tolerance * (1.0 + max(abs(target[0]), abs(target[1]), abs(target[2])))
    for _ in range(steps):
        force, jacobian = _force_and_jacobian(f0, linear, symmetric, d_i)
        residual = _residual(force, 1.0, target)
        if _within(residual, tolerance):
            return d_i, True
        step = _solve3(jacobian, residual)
        for i in range(3):
            d_i[i] -= step[i]
            if not math.isfinite(d_i[i]):
                d_i[i] = start[i]
    force, _ = _force_and_jacobian(f0, linear, symmetric, d_i)
    return d_i, _within(_residual(force, 1.0, target), tolerance)


@njit(cache=CACHE, nogil=True)
def _linear_capacity(direction, p_hat, j_di, j_p, limit):
    """Eq. (9)'s largest feasible length along `direction` (F_hat per newton, actuation frame)."""
    capacity = np.inf
    for i in range(3):
        slope = direction[i] / j_di[i]
        if abs(slope) > 0:
            offset = -j_p[i] * p_hat[i] / j_di[i]
            headroom = limit[i] - (1.0 if slope > 0 else -1.0) * offset
            capacity = min(capacity, headroom / abs(slope))
    return max(capacity, 0.0)


@njit(cache=CACHE, nogil=True)
def _bounded_newton(f0, linear, symmetric, direction, start, t, active, bound, steps, tolerance):
    """Newton on (dI, t) for F_hat(dI) = t direction with dI[active] held at `bound`: (dI, t, converged with t >= 0).

    The unknowns are the two free difference currents and t; the Jacobian is J with the active column replaced by -direction."""
    d_i = start.copy()
    d_i[active] = bound
    for _ in range(steps):
        force, jacobian = _force_and_jacobian(f0, linear, symmetric, d_i)
        residual = _residual(force, t, direction)
        if _within(residual, tolerance):
            break
        for i in range(3):
            jacobian[i, active] = -direction[i]
        step = _solve3(jacobian, residual)
        t = t - step[active]
        for i in range(3):
            if i != active:
                d_i[i] -= step[i]
    force, _ = _force_and_jacobian(f0, linear, symmetric, d_i)
    finite = math.isfinite(t) and math.isfinite(d_i[0]) and math.isfinite(d_i[1]) and math.isfinite(d_i[2])
    return d_i, t, finite and t >= 0 and _within(_residual(force, t, direction), tolerance)


@njit(cache=CACHE, nogil=True)
def _capacity(f0, linear, symmetric, direction, p_hat, j_di, j_p, limit, steps, residual_tolerance):
    """Largest t with F_hat(dI) = t direction and |dI| <= limit, and its dI: (dI, t >= 0, ok).

    Within the box F_hat is nearly linear in dI (its curvature S grows with |p_hat| <= 0.1), so F_hat(dI) = t u
    has one solution with |dI| <= limit for each feasible t, and a solution with one |dI_a| at its bound and the
    others within is the capacity. It is looked for with each axis held at its bound in turn, the axes in the
    order of |dI_a| / limit_a two Newton steps towards the exact solution at eq. (9)'s capacity (the limiting
    axis first), each with that solution's sign, then with the other sign; the first solution within the limits
    is the capacity."""
    linear_capacity = _linear_capacity(direction, p_hat, j_di, j_p, limit)
    start, _ = _newton(f0, linear, symmetric, _scaled(direction, linear_capacity), _eq9(direction, linear_capacity, p_hat, j_di, j_p), min(PRELIMINARY_STEPS, steps),
                       residual_tolerance)
    tolerance = residual_tolerance * (1.0 + linear_capacity * max(abs(direction[0]), abs(direction[1]), abs(direction[2])))
    first, _ = _largest_ratio(start, limit)  # the axes by decreasing |dI_a| / limit_a
    second, third = (first + 1) % 3, (first + 2) % 3
    if abs(start[third]) / limit[third] > abs(start[second]) / limit[second]:
        second, third = third, second
    for flip in (1.0, -1.0):
        for active in (first, second, third):
            sign = 1.0 if not start[active] < 0 else -1.0  # +1 for 0 or NaN (NaN does not converge)
            d_i, t, converged = _bounded_newton(f0, linear, symmetric, direction, start, linear_capacity, active,
                                                flip * sign * limit[active], steps, tolerance)
            if converged and _largest_ratio(d_i, limit)[1] <= 1 + 1e-12:
                return d_i, t, True
    return _capacity_by_continuation(f0, linear, symmetric, direction, p_hat, j_di, j_p, limit, linear_capacity, steps, residual_tolerance)


@njit(cache=CACHE, nogil=True)
def _feasible(f0, linear, symmetric, target, start, limit, steps, residual_tolerance):
    """(dI, whether F_hat(dI) = target has a solution within the limits that Newton from start finds)."""
    d_i, converged = _newton(f0, linear, symmetric, target, start, steps, residual_tolerance)
    return d_i, converged and _largest_ratio(d_i, limit)[1] <= 1 + 1e-12


@njit(cache=CACHE, nogil=True)
def _capacity_by_continuation(f0, linear, symmetric, direction, p_hat, j_di, j_p, limit, linear_capacity, steps, residual_tolerance):
    """The capacity where the two-step start of _capacity is too far off (near the corners of the domain, where eq. 9 is
    far from the exact model): bisection on t along the solution path from zero force, each Newton solve warm-started
    from the last feasible one, to CONTINUATION_BRACKET relative, then the bounded Newton from there on the axis closest
    to its bound. (dI, t, ok)."""
    zero = np.zeros(3)
    low_d, ok = _feasible(f0, linear, symmetric, zero, _eq9(zero, 0.0, p_hat, j_di, j_p), limit, steps, residual_tolerance)
    if not ok:
        return low_d, 0.0, False
    low, high = 0.0, linear_capacity
    for _ in range(CONTINUATION_EXPANSIONS):  # a bracket [feasible, infeasible]
        d_i, ok = _feasible(f0, linear, symmetric, _scaled(direction, high), low_d, limit, steps, residual_tolerance)
        if not ok:
            break
        low, low_d, high = high, d_i, 2.0 * high
    else:
        return low_d, low, False
    while high - low > CONTINUATION_BRACKET * high:
        middle = 0.5 * (low + high)
        d_i, ok = _feasible(f0, linear, symmetric, _scaled(direction, middle), low_d, limit, steps, residual_tolerance)
        if ok:
            low, low_d = middle, d_i
        else:
            high = middle
    active, _ = _largest_ratio(low_d, limit)
    sign = 1.0 if low_d[active] >= 0 else -1.0
    tolerance = residual_tolerance * (1.0 + low * max(abs(direction[0]), abs(direction[1]), abs(direction[2])))
    d_i, t, converged = _bounded_newton(f0, linear, symmetric, direction, low_d, low, active, sign * limit[active], steps, tolerance)
    return d_i, t, converged and _largest_ratio(d_i, limit)[1] <= 1 + 1e-12


@njit(cache=CACHE, nogil=True)
def _solve_rows(p_hat, target, direction, wanted, q0, j_di, j_p, limit, steps, residual_tolerance, capacity_guard):
    """Difference currents dI (n, 3), the applied length (n,) and convergence (n,) for rows of p_hat and
    target F_hat (actuation frame); direction is F_hat per newton of the desired force's max-norm `wanted` (N)."""
    n = p_hat.shape[0]
    out_d = np.empty((n, 3))
    out_length = np.empty(n)
    out_ok = np.empty(n, dtype=np.bool_)
    largest_limit = max(limit[0], limit[1], limit[2])
    for row in range(n):
        f0, linear, symmetric = _row_terms(p_hat[row], q0)
        start = _eq9(target[row], 1.0, p_hat[row], j_di, j_p)
        # forces far beyond eq. (9)'s capacity are not tried in full: they are beyond capacity anyway
        if max(abs(start[0]), abs(start[1]), abs(start[2])) <= capacity_guard * largest_limit:
            d_i, ok = _newton(f0, linear, symmetric, target[row], start, steps, residual_tolerance)
            full = ok
            for i in range(3):
                full = full and abs(d_i[i]) <= limit[i] * (1 + 1e-12)
            if full:
                out_d[row], out_length[row], out_ok[row] = d_i, wanted[row], True
                continue
        d_i, t, ok = _capacity(f0, linear, symmetric, direction[row], p_hat[row], j_di, j_p, limit, steps, residual_tolerance)
        if ok and t >= wanted[row]:  # feasible after all (Newton from eq. 9 had not found it): from the capacity's solution
            d_i, ok = _feasible(f0, linear, symmetric, target[row], d_i, limit, steps, residual_tolerance)
            t = wanted[row]
        out_d[row], out_length[row], out_ok[row] = d_i, t, ok
    return out_d, out_length, out_ok


@njit(cache=CACHE, nogil=True)
def _terms_rows(p_hat, q0):
    n = p_hat.shape[0]
    f0, linear, symmetric = np.empty((n, 3)), np.empty((n, 3, 3)), np.empty((n, 3, 3, 3))
    for row in range(n):
        f0[row], linear[row], symmetric[row] = _row_terms(p_hat[row], q0)
    return f0, linear, symmetric


def quadratic_force_terms(p_hat: np.ndarray, bias) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Terms of F_hat(dI) = f_0 + L dI + (1/2) sum_a dI_a S_a dI at positions p_hat (n, 3), actuation frame.

    Returns f_0 (n, 3), L (n, 3, 3) and S (n, 3, 3, 3) indexed [n, a, i, c], symmetric in a and c,
    so that the Jacobian is L + sum_a dI_a S_a.
    """
    return _terms_rows(np.ascontiguousarray(p_hat, dtype=float).reshape(-1, 3), pole_charges_at_bias(bias))


class ExactInverseForceModel(InverseForceModel):
    """Currents whose force under the six-pole model equals the desired one, anywhere in the box (eq. 10 without eq. 7)."""

    name = EXACT

    def __init__(self, force_gain_n: float = 0.53e-12, max_current_a: float = 1.2, bias: tuple[float, float, float] = DEFAULT_BIAS,
                 pole_distance_m: float = POLE_DISTANCE_M, workspace_half_width_m=DEFAULT_WORKSPACE_HALF_WIDTH_M) -> None:
        super().__init__(force_gain_n, max_current_a, bias, pole_distance_m)
        self.domain_half_width_m = np.asarray(workspace_half_width_m, dtype=float) + EXACT_DOMAIN_MARGIN_M
        self.bias_charges = pole_charges_at_bias(self.bias)

    def _allocate_finite(self, force: np.ndarray, position: np.ndarray) -> Allocation:
        """Rows (n, 3) of finite forces and positions, measurement frame."""
        inside = np.all(np.abs(position) <= self.domain_half_width_m, axis=-1)
        n = force.shape[0]
        if inside.all():
            d_i, length, ok = self._solve(force, position)
        else:
            d_i, length, ok = np.zeros((n, 3)), np.zeros(n), np.zeros(n, dtype=bool)
            if inside.any():
                d_i[inside], length[inside], ok[inside] = self._solve(force[inside], position[inside])
        if ok.all():  # the usual case, kept short
            return self._allocation(force, d_i, length, np.zeros(n, dtype=np.uint8))
        fallback = np.where(inside, FALLBACK_NONE, FALLBACK_OUTSIDE_DOMAIN).astype(np.uint8)
        fallback[inside & ~ok] = FALLBACK_NOT_CONVERGED
        result = super()._allocate_finite(force, position)  # eq. (9) where the exact inverse is not used
        if ok.any():
            exact = self._allocation(force[ok], d_i[ok], length[ok], fallback[ok])
            for name in ("currents_a", "i_hat", "applied_force_n", "scale", "saturated"):
                getattr(result, name)[ok] = getattr(exact, name)
        return Allocation(result.currents_a, result.i_hat, result.applied_force_n, result.scale, result.saturated, fallback)

    def _allocation(self, force: np.ndarray, d_i: np.ndarray, length: np.ndarray, fallback: np.ndarray) -> Allocation:
        """The allocation of solved rows: currents from dI, the desired force scaled to the applied length."""
        i_hat = self._currents_from_differences(np.clip(d_i, -self.di_limit, self.di_limit))
        wanted = np.abs(force).max(axis=-1)
        applied_length = np.minimum(wanted, length)
        scale = np.where(wanted > 0, applied_length / np.where(wanted > 0, wanted, 1.0), 1.0)
        return Allocation(i_hat * self.max_current_a, i_hat, scale[:, None] * force, scale, applied_length < wanted, fallback)

    def _solve(self, force: np.ndarray, position: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Difference currents dI (n, 3), the applied length (max-norm, N) and convergence (n,) for finite rows."""
        p_hat = to_actuation(position) / self.pole_distance_m
        target = to_actuation(force) / self.force_gain_n
        wanted = np.abs(force).max(axis=-1)
        direction = to_actuation(force / np.where(wanted > 0, wanted, 1.0)[:, None]) / self.force_gain_n  # F_hat per newton of the max-norm
        return _solve_rows(p_hat, target, direction, wanted, self.bias_charges, self.j_di, self.j_p, self.di_limit,
                           MAX_NEWTON_STEPS, RESIDUAL_TOLERANCE, CAPACITY_GUARD)


def make_inverse_model(kind: str, force_gain_n: float, max_current_a: float, bias, workspace_half_width_m=DEFAULT_WORKSPACE_HALF_WIDTH_M) -> InverseForceModel:
    """The inverse model named by the controller parameter `inverse_model` ('exact' or 'linearised')."""
    if kind == EXACT:
        return ExactInverseForceModel(force_gain_n, max_current_a, tuple(bias), workspace_half_width_m=workspace_half_width_m)
    if kind == LINEARISED:
        return InverseForceModel(force_gain_n, max_current_a, tuple(bias))
    raise ValueError(f"unknown inverse_model {kind!r}: use one of {INVERSE_MODELS}")
