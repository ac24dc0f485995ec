"""Property-based: the inverse model and the output safety never give a non-finite or out-of-limit current."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from hexapole_control.inverse_force_model import InverseForceModel
from hexapole_control.output_safety import N_COILS, CoilOutputSafety
from hexapole_control.setpoint_gate import DEFAULT_WORKSPACE_HALF_WIDTH_M

MAX_CURRENT_A = 1.2
signed_magnitude = st.builds(lambda sign, exponent: sign * 10.0 ** exponent, st.sampled_from((-1.0, 1.0)), st.floats(-20.0, -6.0))
force_component_n = st.one_of(signed_magnitude, st.just(0.0), st.floats(allow_nan=False, allow_infinity=False))  # any finite float, subnormals included
position_m = st.tuples(*(st.floats(-h, h) for h in DEFAULT_WORKSPACE_HALF_WIDTH_M))


@pytest.mark.filterwarnings("ignore:overflow encountered in divide")  # subnormal forces: headroom / |slope| = inf, scale 1, right
@settings(max_examples=500)
@given(force=st.tuples(force_component_n, force_component_n, force_component_n), position=position_m)
def test_allocation_is_finite_and_within_the_current_limit(force, position):
    allocation = InverseForceModel(max_current_a=MAX_CURRENT_A).allocate(np.array(force), np.array(position))
    assert allocation.currents_a.shape == (N_COILS,)
    assert np.all(np.isfinite(allocation.currents_a))
    assert np.all(np.abs(allocation.currents_a) <= MAX_CURRENT_A)  # exact: i_hat is clipped to [-1, 1] before scaling


def test_allocation_of_an_overflowing_force_is_finite():
    """F / k_Ihat overflowed for |F| > ~1e295 N before allocate() worked with direction and length (found by hypothesis)."""
    allocation = InverseForceModel(max_current_a=MAX_CURRENT_A).allocate(np.array([0.0, 0.0, 1e300]), np.zeros(3))
    assert np.all(np.isfinite(allocation.currents_a))


any_float = st.floats(allow_nan=True, allow_infinity=True)
command = st.one_of(st.lists(any_float, min_size=N_COILS, max_size=N_COILS),
                    st.lists(any_float, min_size=0, max_size=2 * N_COILS))  # mostly six, sometimes the wrong count
step = st.tuples(st.sampled_from(("command", "tick", "lost")), command, st.floats(0.0, 0.2))  # action, values, dt_s


@settings(max_examples=500)
@given(limit_a=st.floats(1e-3, 100.0), steps=st.lists(step, max_size=40))
def test_safety_output_is_always_finite_and_within_the_limit(limit_a, steps):
    safety = CoilOutputSafety(current_limit_a=limit_a, command_timeout_s=0.05)
    now_s = 0.0
    for action, values, dt_s in steps:
        now_s += dt_s
        if action == "command":
            decision, _ = safety.on_command(values, now_s)
        elif action == "tick":
            decision = safety.on_tick(now_s)
        else:
            decision = safety.on_tracking_lost("test")
        for output in (decision, safety.output):
            assert output.currents_a.shape == (N_COILS,)
            assert np.all(np.isfinite(output.currents_a))
            assert np.all(np.abs(output.currents_a) <= limit_a)
