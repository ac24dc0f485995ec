"""The delay-aware law reads what the coil output really applied (law_history 'applied'): history logic, servo, offline loop, theory."""

import numpy as np
import pytest

from hexapole_control import controller_parameters
from hexapole_control.applied_force_history import AS_COMMANDED, HELD, OTHER, AppliedForceHistory
from hexapole_control.closed_loop_theory import (
    HOLD, ZERO, mean_square_spectral_radius, output_fault_probabilities, random_delay_statistics,
)
from hexapole_control.measured_delay import FUTURE, NO_FRAME, DelayMeasurement
from hexapole_sim import simulator_parameters
from hexapole_sim.closed_loop import run_offline_loop
from hexapole_sim.loop_theory import defaults, expected_random_delay_loop, loop_model
from hexapole_sim.output_faults import OutputFaults

CURRENTS = np.array([0.6, 0.6, 0.6, 0.6, -0.6, -0.6])


def never(_currents):
    raise AssertionError("the force model must not be needed here")


def test_a_report_of_our_command_keeps_its_force_and_zero_replaces_it():
    history = AppliedForceHistory(max_delay_steps=4)
    history.command(10, np.array([1.0, 2.0, 3.0]), CURRENTS, frame=8)
    assert history.report(10, CURRENTS.copy(), 8, never) == AS_COMMANDED
    assert np.array_equal(history.held_force_n(12), [1.0, 2.0, 3.0])
    history.command(11, np.array([5.0, 5.0, 5.0]), CURRENTS * 0.5, frame=9)
    assert history.report(11, np.zeros(6), None, lambda c: np.zeros(3)) == OTHER  # the watchdog's safe state
    assert np.array_equal(history.held_force_n(11), np.zeros(3))
    assert np.array_equal(history.forces_in_flight_n(12, 2), [1.0, 2.0, 3.0])  # ticks 10 (our command) and 11 (zero)


def test_a_late_command_acts_from_the_tick_it_was_applied_and_a_held_one_keeps_its_force():
    history = AppliedForceHistory(max_delay_steps=4)
    history.command(10, np.array([1.0]), CURRENTS, frame=8)
    history.report(10, CURRENTS, 8, never)
    history.command(11, np.array([7.0]), CURRENTS * 0.5, frame=9)
    # the output held the currents of tick 10 over tick 11 (the command came late), then applied ours from tick 12
    assert history.report(11, CURRENTS, 9, never) == HELD
    assert history.held_force_n(11) == pytest.approx(1.0)
    assert history.report(12, CURRENTS * 0.5, 9, never) == AS_COMMANDED
    assert [float(history.held_force_n(t)[0]) for t in (10, 11, 12, 13)] == [1.0, 1.0, 7.0, 7.0]
    assert history.reports == {AS_COMMANDED: 2, HELD: 1, OTHER: 0}


def test_an_early_stamp_of_our_command_never_moves_it_before_its_tick():
    history = AppliedForceHistory(max_delay_steps=4)
    history.command(10, np.array([1.0]), CURRENTS, frame=8)
    history.report(10, CURRENTS, 8, never)
    history.command(11, np.array([3.0]), CURRENTS * 0.5, frame=9)
    history.report(10, CURRENTS * 0.5, 9, never)  # stamped a tick early (clock jitter): still from tick 11
    assert [float(history.held_force_n(t)[0]) for t in (10, 11)] == [1.0, 3.0]


def test_the_history_stays_bounded():
    history = AppliedForceHistory(max_delay_steps=3)
    for tick in range(100):
        history.command(tick, np.array([float(tick)]), CURRENTS * (1 + tick % 2), frame=tick - 2)
        history.report(tick, np.zeros(6) if tick % 7 == 0 else CURRENTS * (1 + tick % 2), tick - 2, lambda c: np.zeros(1))
    assert len(history._reported) + len(history._commanded) <= 3 + 2  # ticks 96 .. 99 and the one held at 96
    assert history.forces_in_flight_n(100, 3) == pytest.approx(97.0 + 0.0 + 99.0)  # tick 98 = 7 * 14: zero applied
    assert history.reports[OTHER] == 15


def test_report_ticks_and_frames_from_the_stamps():
    ts = 5_000_000
    delays = DelayMeasurement(0.005, 10)
    assert delays.tick_of(123) == NO_FRAME
    delays.measure(now_ns=1_000 * ts + 2 * ts + 100_000, exposure_ns=1_000 * ts)  # frame 0, tick 2
    assert delays.frame_of(1_000 * ts) == 0
    assert delays.tick_of(1_000 * ts + 2 * ts + 900_000) == 2  # applied within tick 2
    assert delays.tick_of(1_000 * ts + 3 * ts + 100_000) == 3  # applied a tick late
    assert delays.tick_of(1_000 * ts + 40 * ts) == FUTURE
    assert delays.counters.future_reports == 1


def servo_params(law_history: str, **changes) -> dict:
    _, p_ctrl = defaults()
    return {**p_ctrl, "delay_model": "measured", "law_history": law_history, **changes}


def test_the_servo_takes_reports_only_with_the_delay_aware_law_and_law_history_applied():
    assert controller_parameters.make_servo(servo_params("applied")).reads_applied
    assert not controller_parameters.make_servo(servo_params("commanded")).reads_applied
    assert not controller_parameters.make_servo(servo_params("applied", delay_model="fixed")).reads_applied
    assert controller_parameters.check(servo_params("neither")) is not None
    servo = controller_parameters.make_servo(servo_params("applied"))
    command = servo.update(np.array([1e-7, 0.0, 0.0]), np.zeros(3), tick=5, delay_steps=2)
    assert servo.report_applied(5, command.allocation.currents_a, 3) == AS_COMMANDED
    assert servo.report_applied(6, np.zeros(6), None) == OTHER
    assert np.array_equal(servo.controller.held_force_n(6), np.zeros(3))  # zero current: zero force, exactly


def test_force_of_currents_is_the_forward_model_of_the_exact_inverse():
    model = controller_parameters.make_inverse_model(servo_params("applied"))
    position = np.array([2e-6, -1e-6, 0.5e-6])
    allocation = model.allocate(np.array([0.3e-12, -0.2e-12, 0.4e-12]), position)
    assert np.allclose(model.force_of_currents_n(allocation.currents_a, position), allocation.applied_force_n, rtol=1e-9, atol=1e-24)
    assert np.array_equal(model.force_of_currents_n(np.zeros(6), position), np.zeros(3))


def run(law_history: str, faults: OutputFaults | None, steps: int, seed: int = 7):
    p_sim, _ = defaults()
    p_sim["seed"] = seed
    # the linearised inverse: four times faster per tick, and the history logic does not depend on the inverse model
    p_ctrl = servo_params(law_history, inverse_model="linearised")
    return p_sim, p_ctrl, run_offline_loop(simulator_parameters.make_plant(p_sim), controller_parameters.make_servo(p_ctrl), steps, 1.2,
                                           output_faults=faults)


def test_without_faults_reading_the_reports_changes_nothing_bit_for_bit():
    _, _, applied = run("applied", OutputFaults(), 300)
    _, _, commanded = run("commanded", None, 300)
    assert np.array_equal(applied.currents_a, commanded.currents_a)


@pytest.mark.slow
@pytest.mark.parametrize("faults", [{ZERO: 0.2}, {HOLD: 0.1}])
def test_offline_loop_with_output_faults_matches_the_theory_of_each_history(faults):
    """Every fifth command replaced i.i.d. by zero current (or every tenth by the currents held from the tick before): each
    history's std per axis within 4 standard errors of its exact jump-linear theory (fixed seed), and that theory lower for
    the applied history than for the commanded one on every axis (exact: 65.6 against 70.0 nm for zero, 64.9 against
    68.5 nm held). The standard error is the Gaussian approximation's; random faults make the sample std spread up to
    17 % wider (a Monte Carlo of the jump-linear model, 300 runs of this length), so 4 of them are at least 3.4 true
    standard errors. (Holds with probability 0.2 spread three times wider: near the edge of the fourth moment's stability.)
    About 12 s per run: 5000 ticks for a standard error of 1.1 nm."""
    steps, warmup = 5400, 400
    p = output_fault_probabilities(faults, 2)
    expected = {}
    for law_history in ("applied", "commanded"):
        p_sim, p_ctrl, record = run(law_history, OutputFaults(seed=3, **faults), steps)
        expected[law_history] = e = expected_random_delay_loop(p_sim, p_ctrl, p)
        se = e.std_standard_error_m(steps - warmup)
        std = record.measured_m[warmup:, 0].std(axis=0)
        assert np.all(np.abs(std - e.measured_std_m) < 4 * se), (law_history, std, e.measured_std_m, se)
    assert np.all(expected["commanded"].measured_std_m > expected["applied"].measured_std_m), expected


def test_theory_zero_current_costs_the_applied_history_less_and_repeated_holds_cost_it_stability():
    """Exact: against zero current (the safe state) the applied history is better at every rate and keeps a wide margin;
    against holds (a command never applied, the previous one repeated) it is better while holds are rare, but a dead-beat
    correction held for n ticks overshoots n-fold, so beyond about 28 % holds it is not mean-square stable while the
    commanded history, which reacts less, still is (docs/realtime.md)."""
    p_sim, p_ctrl = defaults()
    model = loop_model(p_sim, servo_params("applied"))
    base = random_delay_statistics(model, {2: 1.0}).measured_std_m
    for faults in ({ZERO: 0.05}, {ZERO: 0.3}, {ZERO: 0.7}, {HOLD: 0.05}, {HOLD: 0.1}, {HOLD: 0.2}):
        p = output_fault_probabilities(faults, 2)
        applied = random_delay_statistics(model, p, law_history="applied").measured_std_m
        commanded = random_delay_statistics(model, p, law_history="commanded").measured_std_m
        assert base < applied < commanded, (faults, base, applied, commanded)
    for rate in (0.3, 0.5, 0.7):
        p = output_fault_probabilities({ZERO: rate}, 2)
        assert mean_square_spectral_radius(model, p, law_history="applied") < mean_square_spectral_radius(model, p, law_history="commanded") < 1.0
    p = output_fault_probabilities({HOLD: 0.3}, 2)
    assert mean_square_spectral_radius(model, p, law_history="commanded") < 1.0 < mean_square_spectral_radius(model, p, law_history="applied")


def test_after_a_lost_bead_the_law_counts_the_zero_current_the_output_applied():
    """A LOST episode (no command; the output holds 3 frames, then zero): at the first command after it the law with the
    applied history has nothing in flight, so its force is G (x_d - m) exactly; the commanded history still counts the
    last command as held over the episode's last ticks."""
    start, length, hold = 300, 12, 3
    faults = lambda: OutputFaults(lost_ticks=range(start, start + length), lost_hold_frames=hold)  # noqa: E731
    _, p_ctrl, applied = run("applied", faults(), start + length + 20)
    _, _, commanded = run("commanded", faults(), start + length + 20)
    assert np.array_equal(applied.currents_a[:start], commanded.currents_a[:start])
    assert np.all(applied.currents_a[start + hold:start + length] == 0.0)
    gain = p_ctrl["minimum_variance_gain_n_per_m"] * 3
    first = start + length
    assert np.allclose(applied.applied_force_n[first, 0], gain * -applied.measured_m[first, 0], rtol=1e-12, atol=0)
    last_command = commanded.applied_force_n[start - 1, 0]
    assert np.allclose(commanded.applied_force_n[first, 0], gain * -commanded.measured_m[first, 0] - 2 * last_command, rtol=1e-9, atol=0)


def test_a_frame_answered_twice_has_both_commands_recognised():
    """A late frame is handed over at two ticks and answered twice; the first command's report may come after the second
    command: it is still ours (as commanded, at its own tick), and does not overrule the second."""
    history = AppliedForceHistory(max_delay_steps=4)
    history.command(10, np.array([1.0]), CURRENTS, frame=8)
    history.command(11, np.array([2.0]), CURRENTS * 0.5, frame=8)
    assert history.report(10, CURRENTS, 8, never) == AS_COMMANDED
    assert [float(history.held_force_n(t)[0]) for t in (10, 11)] == [1.0, 2.0]
    assert history.report(11, CURRENTS * 0.5, 8, never) == AS_COMMANDED
    # in real time two answers to one frame can fall on the same tick (the newer replaces the older)
    history.command(12, np.array([3.0]), CURRENTS * 0.25, frame=9)
    history.command(12, np.array([4.0]), CURRENTS * 0.75, frame=9)
    assert history.report(12, CURRENTS * 0.75, 9, never) == AS_COMMANDED
    assert history.report(12, CURRENTS * 0.25, 9, never) == AS_COMMANDED  # the older one's report, late: the output applied it last
    assert float(history.held_force_n(12)[0]) == 3.0
