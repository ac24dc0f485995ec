"""The blocked PSD estimator (hexapole_experiments.psd) on records whose spectrum is known.

Statistical tolerances are derived from the sample sizes: a point averaging n
exponential values is gamma(n) about its mean, so (P - mu) sqrt(n) / mu has unit
variance and (P - mu)^2 n / mu^2 has variance 2 + 6 / n.
"""

import numpy as np
import pytest

from hexapole_experiments.psd import blocked_psd

TS = 0.005


def white(shape, sigma_m=50e-9, seed=0):
    return np.random.default_rng(seed).standard_normal(shape) * sigma_m


def test_psd_integrates_to_the_mean_block_variance():
    """Parseval: sum P df over 0 < f <= f_s / 2 equals the blocks' sample variance (DC is the removed mean)."""
    x = np.cumsum(white(10_000, seed=1))  # a random walk: far from white, strong leakage
    psd = blocked_psd(x, TS, 1000, keep_nyquist=True)
    blocks = x.reshape(10, 1000)
    assert psd.variance_m2() == pytest.approx(blocks.var(axis=1).mean(), rel=1e-12)
    whole = blocked_psd(x, TS, x.size, keep_nyquist=True)
    assert whole.variance_m2() == pytest.approx(x.var(), rel=1e-12)
    binned = blocked_psd(x, TS, 1000, bins_per_decade=10, keep_nyquist=True)
    # each point stands for gamma_shape / n_blocks bins (the Nyquist one for half a bin)
    assert np.sum(binned.psd_m2_per_hz * binned.gamma_shape / binned.n_blocks) * binned.resolution_hz == pytest.approx(x.reshape(10, 1000).var(axis=1).mean(), rel=1e-12)


def test_white_noise_psd_is_flat_at_two_ts_sigma2_with_gamma_scatter():
    """E[P] = 2 t_s sigma^2 at every frequency; the Pearson chi-square over the points has the gamma law's spread."""
    sigma = 50e-9
    psd = blocked_psd(white((65_536, 4), sigma, seed=2), TS, 256)
    expected = 2 * TS * sigma**2
    assert psd.n_blocks == 4 * 256 and np.all(psd.n_averaged == psd.n_blocks)
    assert psd.frequency_hz[0] == pytest.approx(1 / (256 * TS)) and psd.frequency_hz[-1] < 100.0
    z = (psd.psd_m2_per_hz - expected) / expected * np.sqrt(psd.gamma_shape)
    assert abs(z.mean()) < 3 / np.sqrt(z.size)  # the level: mean of unit-variance values
    chi2 = np.sum(z**2)
    assert abs(chi2 - z.size) < 3 * np.sqrt(np.sum(2 + 6 / psd.gamma_shape))


def test_each_point_has_the_variance_of_its_gamma_shape_including_nyquist():
    """Across independent records, E[P] = 2 t_s sigma^2 and var(P) = mu^2 / shape everywhere:
    shape n_blocks inside, n_blocks / 2 at Nyquist."""
    sigma, records = 30e-9, 400
    x = white((2048, records), sigma, seed=3)
    per_record = [blocked_psd(x[:, r], TS, 64, keep_nyquist=True) for r in range(records)]
    values = np.array([p.psd_m2_per_hz for p in per_record])
    shape = per_record[0].gamma_shape
    assert shape[-1] == pytest.approx(shape[0] / 2) and per_record[0].frequency_hz[-1] == pytest.approx(100.0)
    ratio = values.var(axis=0, ddof=1) / (2 * TS * sigma**2) ** 2 * shape
    relative_se = np.sqrt(2 / (records - 1) + 6 / shape / records)  # of a sample variance of gamma values
    # white Gaussian noise: distinct Fourier frequencies are exactly independent
    assert abs(ratio[:-1].mean() - 1) < 3 * relative_se[0] / np.sqrt(ratio.size - 1)
    assert abs(ratio[-1] - 1) < 3 * relative_se[-1]
    level = values.mean(axis=0) / (2 * TS * sigma**2)
    assert abs(level[-1] - 1) < 3 / np.sqrt(records * shape[-1])


def test_log_binning_averages_the_member_frequencies():
    x = white((20_000, 2), seed=4)
    fine = blocked_psd(x, TS, 1000)
    binned = blocked_psd(x, TS, 1000, bins_per_decade=8)
    assert binned.frequency_hz.size < fine.frequency_hz.size
    assert np.all(np.diff(binned.frequency_hz) > 0)
    assert binned.n_averaged.sum() == fine.n_averaged.sum()
    assert np.allclose(binned.psd_m2_per_hz, binned.average_over_points(fine.psd_m2_per_hz))
    assert np.allclose(binned.frequency_hz, binned.average_over_points(fine.frequency_hz))
    assert binned.n_averaged[0] == fine.n_blocks  # the lowest decade keeps one Fourier frequency per point
    assert binned.n_averaged[-1] > 10 * fine.n_blocks


def test_records_are_pooled_block_by_block():
    x = white((4096, 3), seed=5)
    pooled = blocked_psd(x, TS, 512)
    separate = [blocked_psd(x[:, r], TS, 512) for r in range(3)]
    assert pooled.n_blocks == 24
    assert np.allclose(pooled.psd_m2_per_hz, np.mean([p.psd_m2_per_hz for p in separate], axis=0))


def test_hann_window_is_unbiased_on_white_noise_but_correlates_neighbours():
    """Why the likelihood wants no window: adjacent Hann periodogram values correlate by (2/3)^2 = 0.44."""
    sigma, records = 40e-9, 300
    x = white((1024, records), sigma, seed=6)
    expected = 2 * TS * sigma**2

    def normalised(window):
        return np.array([blocked_psd(x[:, r], TS, 1024, window=window).psd_m2_per_hz for r in range(records)]) / expected - 1

    for window, correlation, lag2 in (("boxcar", 0.0, 0.0), ("hann", 4 / 9, 1 / 36)):
        z = normalised(window)[:, 2:-2]  # Hann: leave the lowest bins, touched by the removed mean
        n = z.size
        inflation = np.sqrt(1 + 2 * (correlation + lag2))  # error of a mean of correlated neighbours
        assert abs(z.mean()) < 3 * inflation / np.sqrt(n)
        measured = np.mean(z[:, :-1] * z[:, 1:]) / np.mean(z**2)
        assert measured == pytest.approx(correlation, abs=4 / np.sqrt(n))


def test_band_keeps_points_and_their_members():
    psd = blocked_psd(white(20_000, seed=7), TS, 1000, bins_per_decade=10)
    band = psd.band(5.0, 50.0)
    assert band.frequency_hz.min() >= 5.0 and band.frequency_hz.max() <= 50.0
    assert np.allclose(band.psd_m2_per_hz, band.average_over_points(band.raw_psd_m2_per_hz))
    with pytest.raises(ValueError, match="no PSD point"):
        psd.band(200.0, 300.0)


@pytest.mark.parametrize("kwargs, message", [
    (dict(block_length=4096), "shorter than one block"),
    (dict(block_length=256, window="flattop"), "window"),
    (dict(block_length=256, bins_per_decade=0.0), "bins_per_decade"),
])
def test_bad_arguments_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        blocked_psd(white(1000), TS, **kwargs)
