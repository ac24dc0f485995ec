import numpy as np
import pytest

from hexapole_control.output_safety import CoilOutputSafety


def test_clamps_rejects_and_watchdog():
    safety = CoilOutputSafety(current_limit_a=1.0, command_timeout_s=0.05)
    assert safety.output.safe_state
    decision, why = safety.on_command([0.5, -0.5, 2.0, -3.0, 0.0, 0.1], now_s=1.0)
    assert why is None and decision.clamped and not decision.safe_state
    assert np.allclose(decision.currents_a, [0.5, -0.5, 1.0, -1.0, 0.0, 0.1])
    held, why = safety.on_command([np.nan, 0, 0, 0, 0, 0], now_s=1.01)
    assert why and "non-finite" in why and np.allclose(held.currents_a, decision.currents_a)
    _, why = safety.on_command([np.inf, 0, 0, 0, 0, 0], now_s=1.01)
    _, why_shape = safety.on_command([0.1] * 5, now_s=1.01)
    assert why and why_shape and safety.counters.rejected_non_finite == 2 and safety.counters.rejected_shape == 1
    assert not safety.on_tick(1.04).safe_state
    tripped = safety.on_tick(1.06)
    assert tripped.safe_state and "watchdog" in tripped.reason and np.all(tripped.currents_a == 0)
    assert safety.counters.watchdog_trips == 1
    assert not safety.on_command([0.1] * 6, now_s=1.07)[0].safe_state
    lost = safety.on_tracking_lost("bead LOST")
    assert lost.safe_state and np.all(lost.currents_a == 0)


def test_refuses_unsafe_configuration():
    with pytest.raises(ValueError):
        CoilOutputSafety(current_limit_a=float("nan"))
    with pytest.raises(ValueError):
        CoilOutputSafety(current_limit_a=1.0, safe_currents_a=(2.0,) * 6)
