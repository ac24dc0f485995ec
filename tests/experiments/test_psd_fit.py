"""PSD models and the force-gain fit (hexapole_experiments.psd_fit) against known truths.

1. The exact discrete spectrum against closed_loop_theory (its variance) and
   against the closed form of the point-sampled loop (eq. 17).
2. The expected periodogram against a brute-force Toeplitz sum.
3. The fit on records drawn from the model itself, and on the project's own
   simulator (hexapole_sim.closed_loop.run_offline_loop, seeded, proportional
   law, beads in a batch). Truth: the commanded K_p. The actuator truth
   saturates only beyond a summed coil current of 4.5 A; the allocation sums
   to 3 I_max = 3.6 A, so the true effective gain is the commanded one.

Tolerances follow from the sample sizes: over R independent records the
z-scores (estimate - truth) / SE have a mean within 3 / sqrt(R) of 0 and a
sample std within 3 / sqrt(2 (R - 1)) of 1; chi2/dof lies within 3 of its
expected spreads of 1 (chi2_per_dof_spread, from the gamma law and the dof).
"""

import dataclasses

import numpy as np
import pytest
from scipy import integrate, linalg, signal

from hexapole_control.actuator_geometry import ROTATION_ACTUATION_TO_MEASUREMENT
from hexapole_control.bead import BeadProperties
from hexapole_control.closed_loop_theory import LoopModel, impulse_responses, measurement_frame_statistics
from hexapole_control.inverse_force_model import InverseForceModel
from hexapole_control.servo import VisualServo
from hexapole_experiments.psd import blocked_psd
from hexapole_experiments.psd_fit import (
    DIFFUSION,
    SampledLoop,
    continuous_spectrum_m2_per_hz,
    discrete_autocovariance_m2,
    discrete_expected_periodogram_m2_per_hz,
    discrete_spectrum_m2_per_hz,
    fit_continuous_psd,
    fit_discrete_psd,
    force_gain_n,
    plot_psd_fits,
)
from hexapole_sim.actuator_truth import ActuatorTruth
from hexapole_sim.closed_loop import run_offline_loop
from hexapole_sim.plant import BeadPlant, PlantConfig

bead = BeadProperties()
inverse = InverseForceModel()
TS = 0.005
NOISE = (3e-9, 3e-9, 8e-9)
GAINS = np.array([0.64e-6, 1.68e-6])  # Fig. 8: low, and the paper's optimum
BEADS, STEPS, SETTLE, BLOCK = 24, 16_384, 200, 1024  # per gain; the loop's cost is per tick, not per bead
FITTED_BEADS = 12  # beads fitted one record at a time (3 axes each: 36 z-scores per gain)


def loop(axis=0, **kw):
    return SampledLoop(
        bead.drag_n_s_per_m, bead.diffusion_m2_per_s, anti_spring_n_per_m=tuple(inverse.anti_spring_n_per_m()),
        measurement_noise_m=NOISE, rotation=ROTATION_ACTUATION_TO_MEASUREMENT, axis=axis, **kw,
    )


# ------------------------------------------------------------------ the models


@pytest.mark.parametrize("gain", [0.32e-6, 1.68e-6, 2.16e-6])
def test_discrete_spectrum_integrates_to_the_closed_loop_theory_variance(gain):
    base = LoopModel("proportional", gain, bead.drag_n_s_per_m, bead.diffusion_m2_per_s)
    cov, _ = measurement_frame_statistics(base, inverse.anti_spring_n_per_m(), NOISE, ROTATION_ACTUATION_TO_MEASUREMENT)
    f = np.linspace(0.0, 0.5 / TS, 2001)
    for axis in range(3):
        spectrum = discrete_spectrum_m2_per_hz(loop(axis), gain, f)
        assert integrate.simpson(spectrum, x=f) == pytest.approx(cov[axis, axis], rel=1e-6)
        assert discrete_autocovariance_m2(loop(axis), gain, 4)[0] == pytest.approx(cov[axis, axis], rel=1e-10)


def test_point_sampled_spectrum_is_the_closed_form_of_eq17():
    """E = 0, no noise, no anti-spring: x(k+1) = x(k) - a x(k-2) + eps(k), x_m(k) = x(k-2) (eq. 17),
    so S(f) = 2 t_s var(eps) / |1 - z^-1 + a z^-3|^2 on the unit circle, a = K_p t_s / gamma."""
    gain = 1.2e-6
    point = SampledLoop(bead.drag_n_s_per_m, bead.diffusion_m2_per_s, exposure_time_s=0.0)
    f = np.linspace(0.1, 100.0, 300)
    z_inv = np.exp(-2j * np.pi * f * TS)
    a = gain * TS / bead.drag_n_s_per_m
    expected = 2 * TS * 2 * bead.diffusion_m2_per_s * TS / np.abs(1 - z_inv + a * z_inv**3) ** 2
    assert np.allclose(discrete_spectrum_m2_per_hz(point, gain, f), expected, rtol=1e-9)


def test_expected_periodogram_is_the_toeplitz_sum():
    """E[P_j] = (2 t_s / L) sum_n,m gamma(n - m) exp(-i w_j (n - m)): leakage of a short block, exactly."""
    gain, length = 0.64e-6, 64
    model = loop(2)
    acov = discrete_autocovariance_m2(model, gain, length)
    toeplitz = linalg.toeplitz(acov)
    psd = blocked_psd(np.zeros(length), TS, length, keep_nyquist=True)
    phase = np.exp(-2j * np.pi * np.outer(psd.raw_index, np.arange(length)) / length)
    brute = 2 * TS / length * np.einsum("jn,nm,jm->j", phase, toeplitz, phase.conj()).real
    assert np.allclose(discrete_expected_periodogram_m2_per_hz(model, gain, psd), brute, rtol=1e-10)
    # and leakage matters here: the bare spectrum differs at the lowest frequencies
    bare = discrete_spectrum_m2_per_hz(model, gain, psd.frequency_hz)
    assert abs(bare[0] / brute[0] - 1) > 0.05


def test_continuous_model_is_eq15():
    gain, f = 1.0e-6, np.array([0.0, 10.0, 60.0])
    w = 2 * np.pi * f
    kt = bead.thermal_energy_j
    expected = 4 * bead.drag_n_s_per_m * kt / np.abs(1j * bead.drag_n_s_per_m * w + gain * np.exp(-1j * w * 2.5 * TS)) ** 2
    got = continuous_spectrum_m2_per_hz(f, gain, bead.drag_n_s_per_m, bead.diffusion_m2_per_s, 2.5 * TS)
    assert np.allclose(got, expected, rtol=1e-12)
    assert got[0] == pytest.approx(4 * bead.drag_n_s_per_m * kt / gain**2)  # S(0) = 4 gamma k_B T / K_p^2


# ------------------------------------------------------- fits: the model's own data


def model_records(model, gain, n_samples, records, seed):
    """Gaussian records drawn from the exact model: its six noise channels filtered by closed_loop_theory's impulse responses."""
    responses, _ = impulse_responses(LoopModel("proportional", gain, bead.drag_n_s_per_m, bead.diffusion_m2_per_s, measurement_noise_m=model.measurement_noise_m[0]), 512)
    q = LoopModel("proportional", gain, bead.drag_n_s_per_m, bead.diffusion_m2_per_s, measurement_noise_m=model.measurement_noise_m[0]).noise_covariance()
    values, vectors = np.linalg.eigh(q)
    filters = responses @ (vectors * np.sqrt(np.clip(values, 0, None)))
    rng = np.random.default_rng(seed)
    n = filters.shape[0]
    return sum(signal.fftconvolve(rng.standard_normal((n_samples + n, records)), filters[:, c][:, None], axes=0)[n:n + n_samples] for c in range(6))


def test_fit_on_the_models_own_records_is_unbiased_with_honest_errors():
    gain, records = 1.0e-6, 24
    model = SampledLoop(bead.drag_n_s_per_m, bead.diffusion_m2_per_s, measurement_noise_m=(3e-9, 0.0, 0.0))
    x = model_records(model, gain, 8192, records, seed=40)
    fits = [fit_discrete_psd(blocked_psd(x[:, r], TS, BLOCK), model) for r in range(records)]
    z = np.array([(f.gain_n_per_m - gain) / f.gain_se_n_per_m for f in fits])
    assert abs(z.mean()) < 3 / np.sqrt(records)
    assert abs(z.std(ddof=1) - 1) < 3 / np.sqrt(2 * (records - 1))
    chi = np.array([f.chi2_per_dof for f in fits])
    assert abs(chi.mean() - 1) < 3 * fits[0].chi2_per_dof_spread / np.sqrt(records)


# ------------------------------------------------------------ fits: the simulator


@pytest.fixture(scope="module")
def simulated():
    """Measured positions (ticks, gains, beads, 3) of the offline loop, proportional law, no buoyancy."""
    assert np.sum(np.abs(inverse.bias)) * inverse.max_current_a < ActuatorTruth().saturation_knee_a  # linear actuator
    gain = np.repeat(GAINS, BEADS)
    plant = BeadPlant(PlantConfig(buoyancy=False, measurement_noise_m=NOISE), bead, batch=gain.size, seed=15)
    record = run_offline_loop(plant, VisualServo("proportional", gain, inverse), STEPS + SETTLE, current_limit_a=inverse.max_current_a)
    assert not record.saturated.any() and not record.clamped.any()
    return record.measured_m[SETTLE:].reshape(STEPS, GAINS.size, BEADS, 3)


@pytest.fixture(scope="module")
def fits(simulated):
    """Per-record discrete fits: one record per bead and measurement axis (the axes of a bead are
    independent to O(kappa / K_p): the actuation axes differ only in their small anti-spring)."""
    out = {}
    for g, gain in enumerate(GAINS):
        out[g] = [fit_discrete_psd(blocked_psd(simulated[:, g, b, axis], TS, BLOCK), loop(axis)) for b in range(FITTED_BEADS) for axis in range(3)]
    return out


def pooled(simulated, g, axis):
    return blocked_psd(simulated[:, g, :, axis], TS, BLOCK)


@pytest.fixture(scope="module")
def pooled_fits(simulated):
    """Discrete fits of the PSD pooled over the beads, per gain and measurement axis (D free on x_m)."""
    return {(g, axis): fit_discrete_psd(pooled(simulated, g, axis), loop(axis), fit_diffusion=axis == 0) for g in range(GAINS.size) for axis in range(3)}


def test_discrete_fit_z_scores_are_standard_normal(fits):
    for g, gain in enumerate(GAINS):
        z = np.array([(f.gain_n_per_m - gain) / f.gain_se_n_per_m for f in fits[g]])
        r = z.size
        assert abs(z.mean()) < 3 / np.sqrt(r), (gain, z.mean())
        assert abs(z.std(ddof=1) - 1) < 3 / np.sqrt(2 * (r - 1)), (gain, z.std(ddof=1))
        assert all(f.converged for f in fits[g])


def test_discrete_fit_chi2_per_dof_is_consistent_with_one(fits, pooled_fits):
    for g in range(GAINS.size):
        chi = np.array([f.chi2_per_dof for f in fits[g]])
        spread = fits[g][0].chi2_per_dof_spread
        assert spread == pytest.approx(np.sqrt(511 * (2 + 6 / 16)) / 509)  # 511 points, K_p and sigma^2 fitted
        assert abs(chi.mean() - 1) < 3 * spread / np.sqrt(chi.size), chi.mean()
        for axis in range(3):
            fit = pooled_fits[g, axis]
            assert abs(fit.chi2_per_dof - 1) < 3 * fit.chi2_per_dof_spread, (g, axis, fit.chi2_per_dof)


def test_pooled_discrete_fit_recovers_k_ihat_within_3_percent(pooled_fits):
    """The acceptance of issue 4: k_Ihat within 3 % of the simulator's truth, covered by its standard error."""
    truth = ActuatorTruth().force_gain_n  # the controller's model uses the same value: 0.53 pN
    for g, gain in enumerate(GAINS):
        for axis in range(3):
            fit = pooled_fits[g, axis]
            k_ihat, se = force_gain_n(fit, gain, inverse.force_gain_n)
            assert abs(k_ihat / truth - 1) < 0.03
            assert abs(k_ihat - truth) < 3 * se, (gain, axis, k_ihat, se)
            assert se / truth < 0.01
            assert fit.noise_std_m == pytest.approx(NOISE[axis], rel=0.15)
            if axis == 0:
                assert fit.parameters[DIFFUSION] == pytest.approx(bead.diffusion_m2_per_s, abs=3 * fit.standard_errors[DIFFUSION])


def test_continuous_eq15_fit_is_biased_by_what_its_approximations_predict(simulated, pooled_fits):
    """Eq. (15) misses exposure blur, aliasing and the sampled delay: fitted to exact discrete
    spectra (no noise: the asymptotic value) it is off by +0.7 % at 0.64 uN/m and -1.5 % at
    1.68 uN/m (x_m); on the simulated records it is off by the same, well outside its own
    standard error at 1.68 uN/m, and its chi2/dof is far from 1."""
    reference = blocked_psd(np.zeros(STEPS), TS, BLOCK)
    asymptotic_expected = {0: 0.0066, 1: -0.0152}
    for g, gain in enumerate(GAINS):
        exact = discrete_expected_periodogram_m2_per_hz(loop(0), gain, reference)
        noiseless = dataclasses.replace(reference, psd_m2_per_hz=exact, raw_psd_m2_per_hz=exact)
        asymptotic = fit_continuous_psd(noiseless, bead.drag_n_s_per_m, bead.diffusion_m2_per_s).gain_n_per_m / gain - 1
        assert asymptotic == pytest.approx(asymptotic_expected[g], abs=5e-4)
        fit = fit_continuous_psd(pooled(simulated, g, 0), bead.drag_n_s_per_m, bead.diffusion_m2_per_s)
        discrete = pooled_fits[g, 0]
        bias, se = fit.gain_n_per_m / gain - 1, fit.gain_se_n_per_m / gain
        assert abs(bias - asymptotic) < 3 * se, (gain, bias, asymptotic, se)
        assert fit.chi2_per_dof > 1 + 10 * fit.chi2_per_dof_spread
        assert discrete.chi2_per_dof < 1 + 3 * discrete.chi2_per_dof_spread
    # at the optimal gain the bias is many standard errors: the paper's model cannot be used at this precision
    fit = fit_continuous_psd(pooled(simulated, 1, 0), bead.drag_n_s_per_m, bead.diffusion_m2_per_s)
    assert (fit.gain_n_per_m - GAINS[1]) / fit.gain_se_n_per_m < -3


def test_force_gain_from_a_fit():
    loop = SampledLoop(bead.drag_n_s_per_m, bead.diffusion_m2_per_s)
    fit = fit_discrete_psd(blocked_psd(model_records(loop, 1e-6, 4096, 1, seed=3)[:, 0], TS, BLOCK), loop)
    k_ihat, se = force_gain_n(fit, commanded_gain_n_per_m=1e-6, model_force_gain_n=0.5e-12)
    assert k_ihat == pytest.approx(fit.gain_n_per_m * 0.5e-12 / 1e-6)
    assert se == pytest.approx(fit.gain_se_n_per_m * 0.5e-12 / 1e-6)


def test_fit_refuses_a_windowed_psd():
    psd = blocked_psd(np.random.default_rng(0).standard_normal(4096) * 1e-7, TS, 1024, window="hann")
    with pytest.raises(ValueError, match="no window"):
        fit_discrete_psd(psd, loop())


def test_plot_writes_a_png(simulated, tmp_path):
    psd = pooled(simulated, 1, 0)
    fits = [fit_discrete_psd(psd, loop(0)), fit_continuous_psd(psd, bead.drag_n_s_per_m, bead.diffusion_m2_per_s)]
    path = tmp_path / "psd.png"
    plot_psd_fits(fits, path, title="x_m, K_p = 1.68 uN/m")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
