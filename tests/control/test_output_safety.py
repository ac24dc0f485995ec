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


def test_ramps_into_and_out_of_the_safe_state():
    safety = CoilOutputSafety(current_limit_a=1.0, command_timeout_s=0.05, ramp_time_s=0.1)
    command = np.array([0.8, -0.8, 0.4, -0.4, 1.0, -1.0])
    first, _ = safety.on_command(command, now_s=0.0)
    assert np.allclose(first.currents_a, 0.0) and safety.ramping  # leaving the safe state starts at the safe currents
    halfway, _ = safety.on_command(command, now_s=0.05)
    assert np.allclose(halfway.currents_a, 0.5 * command) and not halfway.safe_state
    there, _ = safety.on_command(command, now_s=0.1)
    assert np.allclose(there.currents_a, command) and not safety.ramping
    tripped = safety.on_tick(0.16)  # 60 ms without a command: watchdog
    assert tripped.safe_state and "ramping" in tripped.reason and np.allclose(tripped.currents_a, command)
    assert np.allclose(safety.on_tick(0.21).currents_a, 0.5 * command)
    done = safety.on_tick(0.27)
    assert done.safe_state and np.allclose(done.currents_a, 0.0) and not safety.ramping
    for t in np.linspace(0.3, 0.5, 21):  # a lost bead during a ramp out: back towards zero, never beyond the limit
        decision = safety.on_tracking_lost("LOST", now_s=t) if t > 0.4 else safety.on_command(command * 3, now_s=t)[0]
        assert np.all(np.abs(decision.currents_a) <= 1.0) and np.all(np.isfinite(decision.currents_a))


def test_safe_state_after_tracking_lost_for_the_configured_time():
    safety = CoilOutputSafety(current_limit_a=1.0, command_timeout_s=1.0, tracking_lost_timeout_s=0.02)
    safety.on_command([0.1] * 6, now_s=0.0)
    assert safety.on_tracking_status(False, "LOST", now_s=0.000) is None
    assert safety.on_tracking_status(False, "LOST", now_s=0.015) is None
    assert safety.on_tracking_status(True, "", now_s=0.016) is None  # a good frame resets the clock
    assert safety.on_tracking_status(False, "LOST", now_s=0.020) is None
    tripped = safety.on_tracking_status(False, "LOST", now_s=0.041)
    assert tripped is not None and tripped.safe_state and "0.021 s" in tripped.reason
    assert safety.counters.tracking_lost_trips == 1
    immediate = CoilOutputSafety(current_limit_a=1.0)
    immediate.on_command([0.1] * 6, now_s=0.0)
    assert immediate.on_tracking_status(False, "OUT_OF_RANGE", now_s=0.0).safe_state


def test_a_stale_backlog_never_reaches_the_coils_nor_feeds_the_watchdog():
    safety = CoilOutputSafety(current_limit_a=1.0, command_timeout_s=0.05)
    fresh, why = safety.on_command([0.2] * 6, now_s=1.0, stamp_s=0.999)
    assert why is None and not fresh.safe_state
    for stamp in (0.9, 0.94, 1.2):  # computed 100 ms and 60 ms ago, or 200 ms ahead of this clock
        held, why = safety.on_command([0.9] * 6, now_s=1.0, stamp_s=stamp)
        assert "stale" in why and np.allclose(held.currents_a, 0.2)
    assert safety.counters.rejected_stale == 3 and safety.counters.accepted == 1
    for t in np.arange(1.01, 1.2, 0.01):  # only stale commands keep arriving: the watchdog still trips
        safety.on_command([0.9] * 6, now_s=t, stamp_s=t - 0.2)
        decision = safety.on_tick(t)
    assert decision.safe_state and "watchdog" in decision.reason and np.all(decision.currents_a == 0)
