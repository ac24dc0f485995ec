"""Disturbance rejection (the minimum-variance law plus the disturbance observer): theory and offline loop.

The exact theory (closed_loop_theory.py) gives the std, the steady offset of a
constant force and the mean response to a force step; the offline loop
(hexapole_sim.closed_loop) is held to it with tolerances from the number of
independent beads (per-bead averages are independent).
"""

from __future__ import annotations

import numpy as np
import pytest

from hexapole_control import controller_parameters
from hexapole_control.actuator_geometry import ROTATION_ACTUATION_TO_MEASUREMENT
from hexapole_control.bead import BeadProperties
from hexapole_control.closed_loop_theory import (
    LoopModel, constant_force_offset_m, force_step_response, loop_statistics, measurement_frame_statistics,
    measurement_frame_step_response, settling_time_s,
)
from hexapole_control.exact_inverse_force_model import ExactInverseForceModel
from hexapole_control.servo import VisualServo
from hexapole_control.stability import spectral_radius
from hexapole_sim.closed_loop import run_offline_loop
from hexapole_sim.plant import BeadPlant, PlantConfig

bead = BeadProperties()
inverse = ExactInverseForceModel()
KAPPA = inverse.anti_spring_n_per_m()
NOISE = (3e-9, 3e-9, 8e-9)
TS = 0.005
GAIN = bead.drag_n_s_per_m / (3 * TS)
TAU = controller_parameters.DEFAULTS["disturbance_observer_time_constant_s"]
SETTLE = 400  # ticks: 10 observer time constants


def model(tau=0.0, **kw):
    return LoopModel("minimum_variance", GAIN, bead.drag_n_s_per_m, bead.diffusion_m2_per_s, observer_time_constant_s=tau, **kw)


def expected_std(tau):
    cov, _ = measurement_frame_statistics(model(tau), KAPPA, NOISE, ROTATION_ACTUATION_TO_MEASUREMENT)
    return np.sqrt(np.diag(cov))


def servo(tau):
    return VisualServo("minimum_variance", GAIN, inverse, observer_time_constant_s=tau, drag_n_s_per_m=bead.drag_n_s_per_m, sample_time_s=TS)


class PushedPlant(BeadPlant):
    """The simulated bead plus a constant force (N, measurement frame) from tick `start_tick` on."""

    def __init__(self, force_n, start_tick, **kw):
        super().__init__(**kw)
        self.push_n, self.start_tick = np.asarray(force_n, dtype=float), int(start_tick)

    def force_n(self, position_m, currents_a):
        return super().force_n(position_m, currents_a) + (self.push_n if self.tick >= self.start_tick else 0.0)


def test_theory_plain_law_leaves_f_over_k_and_the_observer_none():
    f = 0.05e-12
    assert constant_force_offset_m(model(), f) == pytest.approx(f / GAIN, rel=1e-9)
    assert abs(constant_force_offset_m(model(TAU), f)) < 1e-6 * f / GAIN


def test_theory_std_rises_by_less_than_three_percent_at_the_default_time_constant():
    rise = expected_std(TAU) / expected_std(0.0) - 1
    assert np.all(rise > 0) and np.all(rise < 0.03), rise
    faster = expected_std(0.05) / expected_std(0.0) - 1  # the trade-off is real: a fast observer costs more than 3 %
    assert np.all(faster > 0.03)


def test_stability_polynomial_agrees_with_the_recursion():
    """The slowest pole of the characteristic polynomial is the decay rate of the recursion's step response."""
    m = model(TAU, exposure_time_s=TS)
    radius = spectral_radius("minimum_variance", GAIN, 2, TS, bead.drag_n_s_per_m, TS, m.observer_gain)
    measured, _ = force_step_response(m, 600)
    tail = np.abs(measured - measured[-1])[100:400]
    rate = (tail[-1] / tail[0]) ** (1 / (len(tail) - 1))
    assert rate == pytest.approx(radius, abs=2e-3)
    assert radius < 1


def _per_bead_mean_and_se(values):
    """Mean over beads of per-bead time averages (ticks, beads) and its standard error."""
    per_bead = values.mean(axis=0)
    return per_bead.mean(), per_bead.std(ddof=1) / np.sqrt(per_bead.size)


def test_buoyant_weight_leaves_no_offset_with_the_observer():
    beads, n_steps = 32, 3000
    record = run_offline_loop(BeadPlant(PlantConfig(buoyancy=True), bead, batch=beads, seed=41), servo(TAU), n_steps, inverse.max_current_a)
    z = record.measured_m[SETTLE:, :, 2]
    offset, se = _per_bead_mean_and_se(z)
    assert abs(offset) <= 3 * se, (offset, se)
    plain_offset = -bead.buoyant_weight_n / GAIN  # what the plain law leaves (-25.7 nm): far outside that tolerance
    assert abs(plain_offset) > 20 * se
    std = record.measured_m[SETTLE:].std(axis=(0, 1))
    rel_se = np.array([(s := loop_statistics(model(TAU, measurement_noise_m=n))).std_standard_error((n_steps - SETTLE) * beads) / s.measured_std_m
                       for n in NOISE])
    assert np.all(np.abs(std / expected_std(TAU) - 1) <= 4 * rel_se), (std, expected_std(TAU))


def test_force_step_follows_the_theory_and_is_gone_within_the_settling_time():
    """0.05 pN along x_m from tick k0: the mean response matches the exact step response, and after the
    predicted 2 % settling time the offset is within 3 SE of zero (while the plain law keeps f / K)."""
    f = np.array([0.05e-12, 0.0, 0.0])
    beads, k0 = 96, 200
    settle_ticks = int(round(settling_time_s(model(TAU)) / TS))
    window = 200
    n_steps = k0 + settle_ticks + window
    plant = PushedPlant(f, k0, config=PlantConfig(buoyancy=False), bead=bead, batch=beads, seed=43)
    record = run_offline_loop(plant, servo(TAU), n_steps, inverse.max_current_a)
    x = record.measured_m[:, :, 0]
    theory = measurement_frame_step_response(model(TAU), KAPPA, ROTATION_ACTUATION_TO_MEASUREMENT, f, n_steps - k0)[:, 0]
    # the transient: means over 20-tick windows against the theory's
    peak = theory.argmax()
    early = slice(k0 + max(peak - 40, 0), k0 + peak + 40)
    early_mean, early_se = _per_bead_mean_and_se(x[early])
    assert early_mean == pytest.approx(theory[early.start - k0:early.stop - k0].mean(), abs=4 * early_se)
    assert early_mean > 5 * early_se  # the step is seen at all
    late_mean, late_se = _per_bead_mean_and_se(x[k0 + settle_ticks:])
    assert abs(late_mean) <= 3 * late_se, (late_mean, late_se)
    assert f[0] / GAIN > 10 * late_se  # the plain law's offset (28 nm) would be far outside
