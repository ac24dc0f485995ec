"""The delay-aware minimum-variance law (delay_model 'measured') and its exact jump-linear theory."""

import dataclasses

import numpy as np
import pytest

from hexapole_control.bead import BeadProperties
from hexapole_control.closed_loop_theory import (
    LoopModel, loop_statistics, mean_square_spectral_radius, random_delay_statistics,
)
from hexapole_control.controllers import DelayAwareMinimumVarianceController, MinimumVarianceController
from hexapole_control import controller_parameters
from hexapole_sim import simulator_parameters
from hexapole_sim.closed_loop import run_offline_loop
from hexapole_sim.late_frames import LateFrames
from hexapole_sim.loop_theory import defaults, expected_random_delay_loop, loop_model

bead = BeadProperties()
MIX = {2: 0.9, 3: 0.08, 4: 0.02}
CASES = {"d=2": (0,), "d=3": (1,), "d=4": (2,)}  # late-frame patterns on the d = 2 plant: constant extra delays


def default_model() -> LoopModel:
    p_sim, p_ctrl = defaults()
    return loop_model(p_sim, p_ctrl)


@pytest.mark.parametrize("law", ["fixed", "measured"])
def test_constant_delay_two_is_the_impulse_response_theory(law):
    model = default_model()
    exact = loop_statistics(model)
    jump = random_delay_statistics(model, {2: 1.0}, law)
    assert jump.measured_std_m == pytest.approx(exact.measured_std_m, rel=1e-9)
    assert jump.true_std_m == pytest.approx(exact.true_std_m, rel=1e-9)
    assert np.allclose(jump.measured_autocovariance_m2[:64], exact.measured_autocovariance_m2[:64], rtol=0, atol=1e-9 * exact.measured_autocovariance_m2[0])


def test_point_sample_delay_aware_law_is_dead_beat_for_any_delay_mix():
    """x(k+1) = eps(k - d_k) + ... + eps(k): var = E[d + 1] 2 D t_s exactly."""
    model = dataclasses.replace(default_model(), exposure_time_s=0.0, measurement_noise_m=0.0, anti_spring_n_per_m=0.0)
    for mix in ({3: 1.0}, {4: 1.0}, MIX):
        mean_d = sum(d * p for d, p in mix.items())
        expected = np.sqrt((mean_d + 1) * 2 * bead.diffusion_m2_per_s * model.sample_time_s)
        assert random_delay_statistics(model, mix).true_std_m == pytest.approx(expected, rel=1e-9)


def test_paper_law_is_unstable_at_three_and_the_delay_aware_law_is_not():
    model = default_model()
    assert mean_square_spectral_radius(model, {3: 1.0}, "fixed") > 1.0
    with pytest.raises(ValueError, match="not mean-square stable"):
        random_delay_statistics(model, {3: 1.0}, "fixed")
    for mix in ({3: 1.0}, {4: 1.0}, MIX):
        assert mean_square_spectral_radius(model, mix, "measured") < 1.0


def test_at_the_nominal_delay_the_delay_aware_law_is_the_papers():
    rng = np.random.default_rng(3)
    paper, aware = MinimumVarianceController(1.76e-6, 2), DelayAwareMinimumVarianceController(1.76e-6, 2)
    for k in range(50):
        error = rng.normal(size=3) * 1e-7
        aware.at(100 + k, 2)
        f_paper, f_aware = paper.desired_force(error), aware.desired_force(error)
        assert np.allclose(f_paper, f_aware, rtol=1e-12, atol=0)
        applied = f_paper * rng.uniform(0.5, 1.0)  # scaled to capacity now and then
        paper.commit(applied)
        aware.commit(applied)


def test_a_skipped_tick_holds_the_previous_force_and_a_newer_command_replaces_an_older():
    law = DelayAwareMinimumVarianceController(1.0, 2, max_delay_steps=4)
    law.at(10, 2)
    law.desired_force(np.zeros(1))
    law.commit(np.array([1.0]))
    law.at(12, 3)  # tick 11 had no command: the force of tick 10 held over it
    assert law.forces_in_flight_n(12, 3) == pytest.approx(2.0)  # ticks 9 (nothing yet), 10, 11
    law.desired_force(np.zeros(1))
    law.commit(np.array([5.0]))
    law.at(12, 2)  # a fresher frame for the same tick replaces that command
    law.desired_force(np.zeros(1))
    law.commit(np.array([7.0]))
    assert law.held_force_n(12) == pytest.approx(7.0)
    with pytest.raises(ValueError):
        law.at(11, 2)  # never a tick before the last
    with pytest.raises(ValueError):
        law.at(13, 5)  # the delay is bounded


def run_with_late_frames(delay_model: str, late: LateFrames, steps: int, seed: int = 7):
    p_sim, p_ctrl = defaults()
    p_ctrl["delay_model"] = delay_model
    p_sim["seed"] = seed
    plant = simulator_parameters.make_plant(p_sim)
    servo = controller_parameters.make_servo(p_ctrl)
    record = run_offline_loop(plant, servo, steps, p_ctrl["max_current_a"], late_frames=late)
    return p_sim, p_ctrl, record


@pytest.mark.parametrize("name, mix", [("d=2", {2: 1.0}), pytest.param("d=3", {3: 1.0}, marks=pytest.mark.slow),
                                       pytest.param("d=4", {4: 1.0}, marks=pytest.mark.slow), pytest.param("mix", MIX, marks=pytest.mark.slow)])
def test_offline_delay_aware_loop_matches_its_theory(name, mix):
    """The real plant and servo under late frames; the std of the measured and the true position per axis
    within 4 standard errors of the jump-linear theory (fixed seed; Gaussian approximation of the error)."""
    steps, warmup = 8400, 400
    late = LateFrames(pattern=CASES[name]) if name in CASES else LateFrames(probabilities=(MIX[3], MIX[4]), seed=11)
    p_sim, p_ctrl, record = run_with_late_frames("measured", late, steps)
    expected = expected_random_delay_loop(p_sim, p_ctrl, mix)
    n = steps - warmup
    se = expected.std_standard_error_m(n)
    measured = record.measured_m[warmup:, 0].std(axis=0)
    true = record.true_m[warmup:, 0].std(axis=0)
    assert np.all(np.abs(measured - expected.measured_std_m) < 4 * se), (measured, expected.measured_std_m, se)
    assert np.all(np.abs(true - expected.true_std_m) < 4 * se * expected.true_std_m / expected.measured_std_m), (true, expected.true_std_m)
