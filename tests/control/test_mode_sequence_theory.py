"""The exact theory along a known sequence of modes (closed_loop_theory.mode_sequence_mean_second_moment): what a
real-time run's std should be for the late ticks, holds and zeros that really occurred, in their order."""

import numpy as np
import pytest

from hexapole_control import controller_parameters
from hexapole_control.actuator_geometry import ROTATION_ACTUATION_TO_MEASUREMENT
from hexapole_control.closed_loop_theory import (
    COMMAND, HOLD, ZERO, jump_linear_loop, measurement_frame_mode_sequence_statistics, measurement_frame_random_delay_statistics,
    mode_sequence_mean_second_moment, mode_sequence_monte_carlo, output_fault_probabilities, random_delay_statistics,
)
from hexapole_sim.loop_theory import defaults, expected_loop, loop_model

P_SIM, P_CTRL = defaults()
KAPPA = controller_parameters.make_inverse_model(P_CTRL).anti_spring_n_per_m()
MODEL = loop_model(P_SIM, P_CTRL, anti_spring_n_per_m=KAPPA)


def sequence_std_nm(sequence, delay_model="measured"):
    _, cov_x = measurement_frame_mode_sequence_statistics(MODEL, KAPPA, P_SIM["measurement_noise_m"], ROTATION_ACTUATION_TO_MEASUREMENT,
                                                           sequence, delay_model, "applied")
    return np.sqrt(np.diag(cov_x)) * 1e9


def test_a_constant_nominal_sequence_is_the_impulse_response_theory():
    """All three axes at d = 2 against the impulse-response theory (closed_loop_theory.measurement_frame_statistics)."""
    np.testing.assert_allclose(sequence_std_nm([(2, COMMAND)] * 3000), expected_loop(P_SIM, P_CTRL).true_std_m * 1e9, rtol=1e-7)


@pytest.mark.parametrize("delay_model", ["measured", "fixed"])
@pytest.mark.parametrize("delay", [2, 3, 4])
def test_a_constant_sequence_is_the_stationary_theory(delay, delay_model):
    """One axis, a constant delay: the mean along the sequence is the stationary fixed point (random_delay_statistics),
    from a start far from it (zero) once the start has died out, for the delay-aware law and, where it is stable, the paper's."""
    axis = loop_model(P_SIM, P_CTRL)
    loop = jump_linear_loop(axis, {delay}, delay_model, [COMMAND], "applied")
    try:
        expected = random_delay_statistics(axis, {delay: 1.0}, delay_model).true_std_m
    except ValueError:
        assert delay_model == "fixed" and delay > 2  # the paper's law is unstable beyond its design delay
        return
    n = 20000
    mean, _ = mode_sequence_mean_second_moment(loop, [(delay, COMMAND)] * n, np.zeros_like(loop.transitions[(delay, COMMAND)]))
    transient, _ = mode_sequence_mean_second_moment(loop, [(delay, COMMAND)] * 200, np.zeros_like(loop.transitions[(delay, COMMAND)]))
    settled = (mean[0, 0] * n - transient[0, 0] * 200) / (n - 200)
    assert np.sqrt(settled) == pytest.approx(expected, rel=1e-7)


def test_holds_in_one_run_spread_the_bead_more_than_the_same_holds_apart():
    """Ten holds in a row (a stalled controller) against ten holds 200 ticks apart in the same 2000 ticks: the
    frequencies are equal, so the i.i.d. theory cannot tell them apart; the sequence theory can."""
    apart = [(2, HOLD) if k % 200 == 100 else (2, COMMAND) for k in range(2000)]
    run = [(2, HOLD) if 1000 <= k < 1010 else (2, COMMAND) for k in range(2000)]
    assert sum(m == (2, HOLD) for m in apart) == sum(m == (2, HOLD) for m in run) == 10
    nominal, spread, burst = sequence_std_nm([(2, COMMAND)] * 2000), sequence_std_nm(apart), sequence_std_nm(run)
    assert np.all(spread > nominal) and np.all(burst > spread * 1.01)


def test_the_sequence_theory_is_the_monte_carlo_of_that_sequence():
    """One axis: 4000 realizations of the jump-linear loop along one sequence (late frames, a run of holds, zeros);
    the mean over ticks and realizations of x^2 matches the exact mean second moment within 4 standard errors (the
    standard error from the realizations' independent time averages)."""
    rng = np.random.default_rng(20261223)
    sequence = ([(2, COMMAND)] * 60 + [(3, COMMAND), (2, HOLD), (2, COMMAND), (4, COMMAND)] + [(2, HOLD)] * 6 + [(2, COMMAND)] * 30
                + [(2, ZERO)] * 4 + [(2, COMMAND)] * 60)
    loop = jump_linear_loop(MODEL, {2, 3, 4}, "measured", [COMMAND, HOLD, ZERO], "applied")
    stationary = np.zeros_like(loop.transitions[(2, COMMAND)])
    for _ in range(400):  # the stationary state of the nominal mode, to start from
        a, b = loop.transitions[(2, COMMAND)], loop.inputs[(2, COMMAND)]
        stationary = a @ stationary @ a.T + b @ loop.noise_covariance @ b.T
    mean, _ = mode_sequence_mean_second_moment(loop, sequence, stationary)
    realizations = 4000
    x_squared, _ = mode_sequence_monte_carlo(loop, sequence, stationary, realizations, rng)
    standard_error = x_squared.std(ddof=1) / np.sqrt(realizations)
    assert abs(x_squared.mean() - mean[0, 0]) < 4 * standard_error
    assert mean[0, 0] > stationary[0, 0] * 1.02  # the faults matter at this size: the check can fail


def test_bad_sequences_are_refused():
    loop = jump_linear_loop(MODEL, {2}, "measured", [COMMAND], "applied")
    with pytest.raises(ValueError, match="empty"):
        mode_sequence_mean_second_moment(loop, [], np.zeros((loop.transitions[(2, COMMAND)].shape)))
    with pytest.raises(ValueError, match="not modes of the loop"):
        mode_sequence_mean_second_moment(loop, [(3, COMMAND)], np.zeros((loop.transitions[(2, COMMAND)].shape)))
    with pytest.raises(ValueError, match="not stable"):
        measurement_frame_mode_sequence_statistics(MODEL, KAPPA, P_SIM["measurement_noise_m"], ROTATION_ACTUATION_TO_MEASUREMENT,
                                                   [(3, COMMAND)], "fixed", "applied")


def test_iid_faults_are_within_the_iid_theory_for_a_long_sequence():
    """A seeded i.i.d. sequence of 5 % holds (20000 ticks) against the i.i.d. theory: equal in expectation; the
    sequence's own frequency differs from 5 % by its binomial error, so the tolerance is the theory's change for
    4 binomial standard errors of the hold share."""
    rng = np.random.default_rng(5)
    n, p = 20000, 0.05
    sequence = [(2, HOLD) if rng.random() < p else (2, COMMAND) for _ in range(n)]
    def iid(share):
        _, cov_x = measurement_frame_random_delay_statistics(MODEL, KAPPA, P_SIM["measurement_noise_m"], ROTATION_ACTUATION_TO_MEASUREMENT,
                                                             output_fault_probabilities({HOLD: share}, 2), "measured", "applied")
        return np.sqrt(np.diag(cov_x)) * 1e9
    binomial = 4 * np.sqrt(p * (1 - p) / n)
    low, high = iid(p - binomial), iid(p + binomial)
    got = sequence_std_nm(sequence)
    assert np.all(low < got) and np.all(got < high)
