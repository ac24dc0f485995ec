"""Offline closed loop against the exact theory (closed_loop_theory.py).

The expected std per measurement axis is the exact stationary value of the
linear model the simulator implements: P or minimum-variance law, two-step
delay, exposure averaging over a full frame centred half a tick out of phase,
3/3/8 nm measurement noise, and the residual anti-spring kappa (x - x_m)
that feedback linearisation leaves. The tolerance is 4 standard errors of the
sample std, from the theory's own autocovariance and the number of samples;
the run is long enough that 4 standard errors stay within 3 %.
"""

import numpy as np
import pytest

from hexapole_control.actuator_geometry import ROTATION_ACTUATION_TO_MEASUREMENT
from hexapole_control.bead import BeadProperties
from hexapole_control.closed_loop_theory import LoopModel, loop_statistics, measurement_frame_statistics
from hexapole_control.inverse_force_model import InverseForceModel
from hexapole_control.servo import VisualServo
from hexapole_control.stability import stability_bound_n_per_m
from hexapole_sim.closed_loop import run_offline_loop
from hexapole_sim.plant import BeadPlant, PlantConfig

bead = BeadProperties()
inverse = InverseForceModel()
NOISE = (3e-9, 3e-9, 8e-9)
FIG8_GAINS = np.array([0.32, 0.64, 0.96, 1.28, 1.44, 1.68, 1.92, 2.16]) * 1e-6
SETTLE = 200


def expected_std(law, gain):
    base = LoopModel(law, gain, bead.drag_n_s_per_m, bead.diffusion_m2_per_s)
    cov, _ = measurement_frame_statistics(base, inverse.anti_spring_n_per_m(), NOISE, ROTATION_ACTUATION_TO_MEASUREMENT)
    return np.sqrt(np.diag(cov))


def relative_standard_error(law, gain, n_samples):
    """Per-axis standard error of the sample std (the anti-spring changes it by far less than itself)."""
    return np.array([
        (s := loop_statistics(LoopModel(law, gain, bead.drag_n_s_per_m, bead.diffusion_m2_per_s, measurement_noise_m=n))).std_standard_error(n_samples) / s.measured_std_m
        for n in NOISE
    ])


def run_record(law, gains, beads_per_gain, n_steps, seed, buoyancy=False):
    gain = np.repeat(gains, beads_per_gain)
    plant = BeadPlant(PlantConfig(buoyancy=buoyancy), bead, batch=len(gain), seed=seed)
    return run_offline_loop(plant, VisualServo(law, gain, inverse), n_steps, current_limit_a=inverse.max_current_a)


def run(law, gains, beads_per_gain, n_steps, seed, buoyancy=False):
    """Measured positions after settling, shape (ticks, gains, beads, 3)."""
    record = run_record(law, gains, beads_per_gain, n_steps, seed, buoyancy)
    return record.measured_m[SETTLE:].reshape(n_steps - SETTLE, len(gains), beads_per_gain, 3)


def test_p_gain_sweep_matches_theory_at_fig8_gains():
    beads, n_steps = 12, 16000
    measured = run("proportional", FIG8_GAINS, beads, n_steps, seed=8)
    for i, gain in enumerate(FIG8_GAINS):
        std = measured[:, i].std(axis=(0, 1))
        se = relative_standard_error("proportional", gain, (n_steps - SETTLE) * beads)
        assert np.all(4 * se <= 0.03), "run too short for a 3 % statistical tolerance"
        assert np.all(np.abs(std / expected_std("proportional", gain) - 1) <= 4 * se), (gain, std, expected_std("proportional", gain))


def test_minimum_variance_std_matches_theory():
    gain = bead.drag_n_s_per_m / (3 * 0.005)
    beads, n_steps = 48, 8000
    measured = run("minimum_variance", np.array([gain]), beads, n_steps, seed=18)[:, 0]
    std = measured.std(axis=(0, 1))
    se = relative_standard_error("minimum_variance", gain, (n_steps - SETTLE) * beads)
    assert np.all(4 * se <= 0.03)
    assert np.all(np.abs(std / expected_std("minimum_variance", gain) - 1) <= 4 * se)
    assert 61e-9 < std[0] < 64e-9  # the paper measured 63 nm; point-sampled theory says 68 nm


def test_p_loop_is_lost_above_its_stability_bound():
    """Above the bound the oscillation grows until the force hits capacity: a limit cycle, not a trap."""
    bound = stability_bound_n_per_m("proportional", 2, 0.005, bead.drag_n_s_per_m, exposure_time_s=0.005)
    record = run_record("proportional", np.array([0.9 * bound, 1.1 * bound]), 8, 3000, seed=5)
    below, above = record.measured_m[SETTLE:, :8], record.measured_m[SETTLE:, 8:]
    assert not record.saturated[SETTLE:, :8].any()
    assert below.std() < 2 * expected_std("proportional", 0.9 * bound).max()
    assert record.saturated[SETTLE:, 8:].mean() > 0.5
    assert above.std() > 3 * below.std()


def test_buoyant_weight_leaves_the_predicted_offset():
    """A constant force f leaves x_m = f / K (K the law's static stiffness): -26 nm along z_m under MV."""
    gain = bead.drag_n_s_per_m / (3 * 0.005)
    beads, n_steps = 48, 4000
    measured = run("minimum_variance", np.array([gain]), beads, n_steps, seed=26, buoyancy=True)[:, 0]
    offset = measured[..., 2].mean()
    expected = -bead.buoyant_weight_n / gain
    # standard error of a mean over beads: per-bead time averages are independent
    per_bead = measured[..., 2].mean(axis=0)
    assert offset == pytest.approx(expected, abs=4 * per_bead.std(ddof=1) / np.sqrt(beads))
    assert expected == pytest.approx(-25.7e-9, abs=0.5e-9)
    assert abs(measured[..., 0].mean()) < 4 * measured[..., 0].mean(axis=0).std(ddof=1) / np.sqrt(beads)
