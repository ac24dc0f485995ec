"""Per-frame delays from stamps (measured_delay.py) and the delay-aware servo under bad timing: counted, bounded, safe."""

import numpy as np
import pytest

from hexapole_control import controller_parameters
from hexapole_control.measured_delay import FUTURE, OUT_OF_ORDER, TOO_OLD, DelayMeasurement, FrameDelay

TS_NS = 5_000_000
START_NS = 1_000_000_000


def at(k: int) -> int:
    return START_NS + k * TS_NS


def test_on_time_frames_act_d_ticks_after_their_exposure_and_real_time_latency_within_the_tick_keeps_d():
    delays = DelayMeasurement(0.005, 10)
    # ticks count from the first frame's exposure
    assert delays.measure(at(12), at(10)) == FrameDelay(2, 2)
    assert delays.measure(at(13) + TS_NS * 9 // 10, at(11)) == FrameDelay(3, 2)  # answered late within tick 13: still acts on 13
    assert delays.measure(at(15) + 10, at(12)) == FrameDelay(5, 3)  # a late frame: its command acts three ticks after the exposure


def test_a_frame_from_the_future_is_refused_and_counted():
    delays = DelayMeasurement(0.005, 10)
    assert delays.measure(at(10), at(10) + TS_NS // 2) == FUTURE
    assert delays.measure(at(10), at(11)) == FUTURE
    assert delays.counters.future == 2
    assert delays.measure(at(10), at(10)) == FrameDelay(0, 0)  # a pipeline faster than a tick: answered, nothing in flight


def test_a_burst_of_delayed_frames_keeps_the_delay_bounded():
    """A stall: frames 0..29 all arrive at tick 32; those older than max_delay_steps are refused, the rest answered."""
    delays = DelayMeasurement(0.005, 10)
    results = [delays.measure(at(32), at(n)) for n in range(30)]
    answered = [r for r in results if isinstance(r, FrameDelay)]
    assert results.count(TOO_OLD) == 22 and delays.counters.too_old == 22
    assert all(r.tick == answered[0].tick and 1 <= r.delay_steps <= 10 for r in answered)
    assert [r.delay_steps for r in answered] == list(range(10, 2, -1))
    assert delays.measure(at(32), at(25)) == OUT_OF_ORDER  # older than one answered for the same tick


@pytest.mark.parametrize("jump_ns", [-3 * TS_NS, -10**9, 60 * TS_NS])
def test_clock_jumps_are_counted_and_forget_the_reference(jump_ns):
    """Simulated time reset, wall clock stepped back, or forward by more than max_delay_steps ticks."""
    delays = DelayMeasurement(0.005, 10)
    for k in range(5):
        assert isinstance(delays.measure(at(k + 2), at(k)), FrameDelay)
    now = at(7) + jump_ns
    result = delays.measure(now, now - 2 * TS_NS)
    assert isinstance(result, FrameDelay) and result.jumped and result.delay_steps == 2
    assert delays.counters.clock_jumps == 1


def test_delay_aware_servo_under_bad_timing_gives_only_finite_currents_within_the_limit():
    """Random timing garbage: every refused frame gives no command, every answered one finite currents within the limit."""
    params = dict(controller_parameters.DEFAULTS, delay_model="measured")
    servo = controller_parameters.make_servo(params)
    delays = DelayMeasurement(params["sample_time_s"], params["max_delay_steps"])
    rng = np.random.default_rng(5)
    now = at(100)
    refused = 0
    for _ in range(2000):
        now += int(rng.choice([0, TS_NS, TS_NS, TS_NS, 2 * TS_NS, -50 * TS_NS, 400 * TS_NS], p=[.1, .5, .1, .1, .1, .05, .05]))
        exposure = now - int(rng.integers(-3, 20)) * TS_NS - int(rng.integers(0, TS_NS))
        timing = delays.measure(now, exposure)
        if isinstance(timing, str):
            refused += 1
            continue
        if timing.jumped:
            servo.reset()
        assert 0 <= timing.delay_steps <= params["max_delay_steps"]
        command = servo.update(rng.normal(size=3) * 1e-6, np.zeros(3), timing.tick, timing.delay_steps)
        assert np.all(np.isfinite(command.allocation.currents_a)) and np.all(np.abs(command.allocation.currents_a) <= params["max_current_a"] + 1e-12)
    counters = delays.counters
    assert refused == counters.future + counters.too_old + counters.out_of_order > 0 and counters.clock_jumps > 0


def test_in_lock_step_a_late_frame_behind_a_trailing_clock_still_gets_the_next_tick():
    """/clock shows tick 12 while the frame of tick 13 (one tick late: frame 10) arrives; the frame after tick 12 is tick 13."""
    delays = DelayMeasurement(0.005, 10, lockstep=True)
    assert delays.measure(at(12), at(10)) == FrameDelay(2, 2)
    assert delays.measure(at(12), at(10)) == FrameDelay(3, 3)  # the clock trails: still tick 13, delay 3
    assert delays.measure(at(14), at(12)) == FrameDelay(4, 2)
