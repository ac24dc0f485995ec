"""The exact inverse force model: forward(inverse(F, p)) = F anywhere in the workspace box, within the current limit."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from hexapole_control.actuator_geometry import POLE_DISTANCE_M, to_actuation, to_measurement
from hexapole_control.exact_inverse_force_model import EXACT_DOMAIN_MARGIN_M, ExactInverseForceModel, quadratic_force_terms
from hexapole_control.force_model import force_n
from hexapole_control.inverse_force_model import (
    FALLBACK_NONE, FALLBACK_NONFINITE_FORCE, FALLBACK_INVALID_POSITION, FALLBACK_NOT_CONVERGED, FALLBACK_OUTSIDE_DOMAIN, InverseForceModel,
)
from hexapole_control.setpoint_gate import DEFAULT_WORKSPACE_HALF_WIDTH_M
from hexapole_sim.actuator_truth import ActuatorTruth

MODEL = ExactInverseForceModel()
BOX_M = np.array(DEFAULT_WORKSPACE_HALF_WIDTH_M)
ABSOLUTE_FLOOR_N = 1e-12 * MODEL.force_gain_n  # below this the relative check means nothing (rounding of the bias force)


def forward(i_hat, position_m):
    """The six-pole model by force_model.py (not the exact inverse's own quadratic form)."""
    return to_measurement(force_n(to_actuation(position_m), i_hat, MODEL.force_gain_n, POLE_DISTANCE_M))


position_m = st.tuples(*(st.floats(-h, h) for h in DEFAULT_WORKSPACE_HALF_WIDTH_M))
unit = st.tuples(*(st.floats(-1.0, 1.0) for _ in range(3))).filter(lambda v: np.linalg.norm(v) > 1e-3)
magnitude_n = st.one_of(st.floats(0.0, 6e-12), st.builds(lambda e: 10.0 ** e, st.floats(-30.0, 0.0)))


@settings(max_examples=400, deadline=None)
@given(direction=unit, magnitude=magnitude_n, position=position_m)
def test_forward_of_inverse_is_the_desired_force_or_its_capacity_limited_part(direction, magnitude, position):
    """For any force at any position in the box: the six-pole force of the currents is the applied
    force to 1e-6 relative; the applied force is the desired one, or (flagged) its largest feasible
    part along the same direction, which then touches the current limit."""
    force = magnitude * np.asarray(direction) / np.linalg.norm(direction)
    position = np.asarray(position)
    allocation = MODEL.allocate(force, position)
    assert allocation.fallback == FALLBACK_NONE
    assert np.all(np.isfinite(allocation.currents_a)) and np.all(np.abs(allocation.currents_a) <= MODEL.max_current_a)
    applied = allocation.applied_force_n
    achieved = forward(allocation.i_hat, position)
    assert np.linalg.norm(achieved - applied) <= 1e-6 * np.linalg.norm(applied) + ABSOLUTE_FLOOR_N
    assert np.allclose(applied, allocation.scale * force, rtol=1e-12, atol=0)  # same direction, scaled
    if allocation.saturated:
        assert 0 <= allocation.scale < 1
        assert np.max(np.abs(allocation.i_hat)) == pytest.approx(1.0, abs=1e-9)  # the largest feasible force touches a limit
    else:
        assert allocation.scale == 1.0


def test_capacity_is_the_largest_feasible_force():
    """Just below the flagged capacity the full force is feasible; just above it is not."""
    rng = np.random.default_rng(3)
    for _ in range(50):
        position = rng.uniform(-1, 1, 3) * BOX_M
        direction = rng.normal(size=3)
        allocation = MODEL.allocate(20e-12 * direction / np.linalg.norm(direction), position)
        assert allocation.saturated
        capacity = allocation.applied_force_n
        assert not MODEL.allocate(capacity * (1 - 1e-6), position).saturated
        assert MODEL.allocate(capacity * (1 + 1e-6), position).saturated


def test_the_simulators_truth_is_the_controllers_model_under_the_redundancy_constraint():
    """With the common parts fixed and |dI| <= |c|, the summed |current| is 3 I_max for every command,
    below the yoke's knee at the default 1.2 A, so the truth's force is the model's exactly."""
    rng = np.random.default_rng(4)
    truth = ActuatorTruth()
    positions = rng.uniform(-1, 1, (500, 3)) * BOX_M
    forces = rng.normal(size=(500, 3)) * 1e-12
    allocation = MODEL.allocate(forces, positions)
    assert np.allclose(np.abs(allocation.currents_a).sum(axis=-1), 3 * MODEL.max_current_a)
    assert np.allclose(truth.force_n(positions, allocation.currents_a), allocation.applied_force_n, rtol=1e-9, atol=1e-24)


def test_quadratic_form_matches_the_force_model_and_its_jacobian():
    rng = np.random.default_rng(5)
    p_hat = to_actuation(rng.uniform(-1, 1, (20, 3)) * BOX_M) / POLE_DISTANCE_M
    d_i = rng.uniform(-1, 1, (20, 3))
    f0, linear, symmetric = quadratic_force_terms(p_hat, MODEL.bias)
    i_hat = MODEL._currents_from_differences(d_i)
    from hexapole_control.force_model import normalised_force
    expected = normalised_force(p_hat, i_hat)
    assert np.allclose(f0 + np.einsum("nic,nc->ni", linear + 0.5 * np.einsum("na,naic->nic", d_i, symmetric), d_i), expected, rtol=1e-12, atol=1e-15)
    assert np.allclose(linear[0 if np.allclose(p_hat[0], 0) else 0], linear[0])  # shape sanity
    centre = quadratic_force_terms(np.zeros((1, 3)), MODEL.bias)
    assert np.allclose(centre[0], 0.0, atol=1e-15) and np.allclose(centre[1][0], np.diag(MODEL.j_di))  # eq. (6) at the centre
    step = 1e-7
    for axis in range(3):
        shifted = d_i.copy()
        shifted[:, axis] += step
        numeric = (normalised_force(p_hat, MODEL._currents_from_differences(shifted)) - expected) / step
        analytic = linear[:, :, axis] + np.einsum("na,nai->ni", d_i, symmetric[:, :, :, axis])
        assert np.allclose(numeric, analytic, rtol=1e-5, atol=1e-6)


def test_exact_inverse_is_exact_where_eq9_is_off():
    """At a far corner eq. (9) misses by several per cent; the exact inverse by nothing."""
    position = np.array([50e-6, -50e-6, 9e-6])
    force = np.array([0.6e-12, 0.3e-12, -0.8e-12])
    linear = InverseForceModel().allocate(force, position)
    exact = MODEL.allocate(force, position)
    linear_error = np.linalg.norm(forward(linear.i_hat, position) - force) / np.linalg.norm(force)
    exact_error = np.linalg.norm(forward(exact.i_hat, position) - force) / np.linalg.norm(force)
    assert linear_error > 0.02 and exact_error < 1e-9


def test_zero_force_is_zero_force_off_centre():
    """Eq. (9) leaves the bias's own force off centre (second order in p); the exact inverse cancels it."""
    position = np.array([45e-6, 30e-6, -8e-6])
    assert np.linalg.norm(forward(MODEL.allocate(np.zeros(3), position).i_hat, position)) < ABSOLUTE_FLOOR_N
    assert np.linalg.norm(forward(InverseForceModel().allocate(np.zeros(3), position).i_hat, position)) > 1e-14


any_float = st.floats(allow_nan=True, allow_infinity=True)


@pytest.mark.filterwarnings("ignore:overflow encountered")
@settings(max_examples=400, deadline=None)
@given(force=st.tuples(any_float, any_float, any_float), position=st.tuples(any_float, any_float, any_float))
def test_any_input_gives_finite_currents_within_the_limit_and_says_why(force, position):
    force, position = np.array(force), np.array(position)
    allocation = MODEL.allocate(force, position)
    assert np.all(np.isfinite(allocation.currents_a)) and np.all(np.abs(allocation.currents_a) <= MODEL.max_current_a)
    assert np.all(np.isfinite(allocation.applied_force_n))
    if not np.all(np.abs(position) < POLE_DISTANCE_M):  # NaN included
        assert allocation.fallback == FALLBACK_INVALID_POSITION and np.all(allocation.currents_a == 0)
    elif not np.all(np.isfinite(force)):
        assert allocation.fallback in (FALLBACK_NONFINITE_FORCE,)
        assert np.all(allocation.applied_force_n == 0)
    elif np.any(np.abs(position) > BOX_M + EXACT_DOMAIN_MARGIN_M):
        assert allocation.fallback == FALLBACK_OUTSIDE_DOMAIN
    else:
        assert allocation.fallback in (FALLBACK_NONE, FALLBACK_NOT_CONVERGED)


def test_outside_the_domain_eq9_is_used_and_flagged():
    position = np.array([0.0, 0.0, 30e-6])
    force = np.array([0.1e-12, 0.0, 0.0])
    allocation = MODEL.allocate(force, position)
    assert allocation.fallback == FALLBACK_OUTSIDE_DOMAIN
    assert np.array_equal(allocation.currents_a, InverseForceModel().allocate(force, position).currents_a)


def test_non_convergence_falls_back_to_eq9(monkeypatch):
    """A Newton iteration that cannot converge (forced here: no steps allowed) gives eq. (9), flagged."""
    import hexapole_control.exact_inverse_force_model as exact
    monkeypatch.setattr(exact, "MAX_NEWTON_STEPS", 0)
    position, force = np.array([40e-6, 10e-6, 2e-6]), np.array([0.2e-12, -0.1e-12, 0.3e-12])
    allocation = MODEL.allocate(force, position)
    assert allocation.fallback == FALLBACK_NOT_CONVERGED
    assert np.array_equal(allocation.currents_a, InverseForceModel().allocate(force, position).currents_a)


def test_batches_mix_good_and_bad_rows():
    forces = np.array([[0.1e-12, 0, 0], [np.nan, 0, 0], [0.1e-12, 0, 0], [30e-12, 0, 0]])
    positions = np.array([[10e-6, 0, 0], [0, 0, 0], [np.inf, 0, 0], [0, 0, 70e-6]])
    allocation = MODEL.allocate(forces, positions)
    assert allocation.fallback.tolist() == [FALLBACK_NONE, FALLBACK_NONFINITE_FORCE, FALLBACK_INVALID_POSITION, FALLBACK_OUTSIDE_DOMAIN]
    assert allocation.currents_a.shape == (4, 6) and np.all(np.isfinite(allocation.currents_a))
    assert allocation.saturated.tolist() == [False, False, False, True]


CORNERS_WHERE_EQ9_IS_FAR_M = [np.array([sx * 50e-6, -sx * 50e-6, sz * 9e-6]) for sx in (-1, 1) for sz in (-1, 1)]


@pytest.mark.parametrize("corner", CORNERS_WHERE_EQ9_IS_FAR_M, ids=lambda c: "({:+.0f},{:+.0f},{:+.0f}) um".format(*(c * 1e6)))
def test_beyond_capacity_at_the_corners_where_eq9_is_far_off(corner):
    """At the (-x, +y) and (+x, -y) corners eq. (9)'s capacity is a poor start (the search from it alone left 2-3 % of
    beyond-capacity forces to eq. 9): every one is exact, along its direction, at the limit, and the largest feasible."""
    rng = np.random.default_rng(11)
    directions = rng.normal(size=(300, 3))
    forces = rng.uniform(2e-12, 20e-12, (300, 1)) * directions / np.linalg.norm(directions, axis=-1, keepdims=True)
    positions = np.broadcast_to(corner, forces.shape)
    allocation = MODEL.allocate(forces, positions)
    assert np.all(allocation.fallback == FALLBACK_NONE)
    applied = allocation.applied_force_n
    error = np.linalg.norm(forward(allocation.i_hat, positions) - applied, axis=-1)
    assert np.all(error <= 1e-6 * np.linalg.norm(applied, axis=-1) + ABSOLUTE_FLOOR_N)
    assert np.allclose(applied, allocation.scale[:, None] * forces, rtol=1e-12, atol=0)
    saturated = allocation.saturated
    assert saturated.mean() > 0.5  # the case under test
    assert np.allclose(np.abs(allocation.i_hat[saturated]).max(axis=-1), 1.0, atol=1e-9)
    assert not MODEL.allocate(applied[saturated] * (1 - 1e-6), positions[saturated]).saturated.any()
    assert MODEL.allocate(applied[saturated] * (1 + 1e-6), positions[saturated]).saturated.all()


def test_capacity_by_continuation_agrees_with_the_bounded_search():
    """The two ways to the capacity (bounded Newton from eq. 9's capacity, bisection along the solution path from
    zero force) are independent; where both converge they give the same capacity and currents."""
    import hexapole_control.exact_inverse_force_model as exact
    rng = np.random.default_rng(12)
    agreed = 0
    for _ in range(200):
        p_hat = to_actuation(rng.uniform(-1, 1, 3) * (BOX_M + EXACT_DOMAIN_MARGIN_M)) / POLE_DISTANCE_M
        direction = to_actuation(rng.normal(size=3)) / MODEL.force_gain_n
        terms = exact._row_terms(p_hat, MODEL.bias_charges)
        args = (direction, p_hat, MODEL.j_di, MODEL.j_p, MODEL.di_limit)
        d_search, t_search, ok_search = exact._capacity(*terms, *args, exact.MAX_NEWTON_STEPS, exact.RESIDUAL_TOLERANCE)
        linear_capacity = exact._linear_capacity(*args)
        d_path, t_path, ok_path = exact._capacity_by_continuation(*terms, *args, linear_capacity, exact.MAX_NEWTON_STEPS, exact.RESIDUAL_TOLERANCE)
        assert ok_path
        if ok_search:
            assert t_path == pytest.approx(t_search, rel=1e-9) and np.allclose(d_path, d_search, rtol=0, atol=1e-9)
            agreed += 1
    assert agreed == 200
