"""The naive centroid's bias and its removal by the symmetric refinement."""

import numpy as np
import pytest

from hexapole_tracker import radial_kernels
from hexapole_tracker.centroid import coarse_centre, naive_centroid, refine_symmetric, thresholded_centroid
from hexapole_tracker.cramer_rao import cramer_rao_std, fisher_information
from hexapole_tracker.radial_profile import RadialProfiler


def test_naive_centroid_is_biased_and_the_refinement_is_not(camera):
    """Noise-free images (mu) at an off-centre bead: the naive centroid misses by pixels, the refined centre by < 1 nm
    (0.01 px; measured <= 0.4 nm, largest near the ball-lens focus at z = +3 um)."""
    c = camera.config
    profiler = RadialProfiler(c.roi_px, 0.25)
    for z in (-6e-6, 0.0, 3e-6, 8e-6):
        x, y = 1.234e-6, -0.567e-6
        mu = camera.expected_image_e([x, y, z])
        truth = np.array([(c.roi_px[0] - 1) / 2 + y / c.pixel_size_m, (c.roi_px[1] - 1) / 2 + x / c.pixel_size_m])
        naive_error = np.abs(np.subtract(naive_centroid(mu), truth))
        assert naive_error.max() > 1.0  # pixels: pulled towards the ROI centre by the background
        start = thresholded_centroid(mu - c.background_e, 0.02 * c.background_e)
        fit = refine_symmetric(mu.ravel(), profiler, start, c.read_noise_e**2)
        assert fit.converged
        assert np.abs(np.subtract(fit.centre_rc, truth)).max() * c.pixel_size_m < 1e-9


def test_radial_profile_of_a_radial_function():
    profiler = RadialProfiler((64, 64), 0.25)
    centre = (31.3, 32.7)
    r_px = np.hypot(*np.meshgrid(np.arange(64) - centre[0], np.arange(64) - centre[1], indexing="ij"))
    image = 3.0 + 2.0 * r_px  # linear in r: each bin is a weighted mean of radii within one bin width
    values, counts = profiler.profile(image, centre)
    filled = counts > 0.5
    np.testing.assert_allclose(values[filled], 3.0 + 2.0 * profiler.radii_px[filled], rtol=0, atol=2.0 * 0.25)
    assert np.isclose(counts.sum(), 64 * 64)


def test_fisher_information_of_a_gaussian_spot():
    """A Gaussian spot of N photons, width s, no background, no read noise: CRB = s / sqrt(N) per axis (approximately, pixelised)."""
    n, s, grid = 1e4, 3.0, np.arange(64.0)

    def model(theta):
        g = np.exp(-((grid[:, None] - theta[0]) ** 2 + (grid[None, :] - theta[1]) ** 2) / (2 * s * s))
        return n * g / (2 * np.pi * s * s) + 1e-12

    bound = cramer_rao_std(fisher_information(model, [31.6, 32.2], [1e-4, 1e-4], 0.0))
    np.testing.assert_allclose(bound, s / np.sqrt(n), rtol=0.01)


def test_profile_is_the_linear_splat_of_the_pixels():
    """RadialProfiler.profile (the compiled loop) equals splatting each pixel by hand: (1 - f) to bin i, f to bin i + 1;
    over a window, the same for the window's pixels alone."""
    profiler = RadialProfiler((40, 48), 0.25)
    image = np.random.default_rng(5).uniform(100.0, 9000.0, 40 * 48)
    sums, counts = np.zeros(profiler.n_bins), np.zeros(profiler.n_bins)
    r = np.hypot(*np.meshgrid(np.arange(40) - 19.37, np.arange(48) - 23.81, indexing="ij")).ravel() / 0.25
    i, f = np.floor(r).astype(int), r - np.floor(r)
    np.add.at(sums, i, (1 - f) * image)
    np.add.at(sums, i + 1, f * image)
    np.add.at(counts, i, 1 - f)
    np.add.at(counts, i + 1, f)
    values, got_counts = profiler.profile(image, (19.37, 23.81))
    np.testing.assert_allclose(got_counts, counts, rtol=0, atol=1e-9)
    filled = counts > 0.5
    np.testing.assert_allclose(values[filled], sums[filled] / counts[filled], rtol=1e-12)
    window = (5, 30, 11, 40)
    inside = np.zeros((40, 48), dtype=bool)
    inside[5:30, 11:40] = True
    sums, counts = np.zeros(profiler.n_bins), np.zeros(profiler.n_bins)
    keep = inside.ravel()
    np.add.at(sums, i[keep], (1 - f[keep]) * image[keep])
    np.add.at(sums, i[keep] + 1, f[keep] * image[keep])
    np.add.at(counts, i[keep], 1 - f[keep])
    np.add.at(counts, i[keep] + 1, f[keep])
    values, got_counts = profiler.profile(image, (19.37, 23.81), window)
    np.testing.assert_allclose(got_counts, counts, rtol=0, atol=1e-9)
    filled = counts > 0.5
    np.testing.assert_allclose(values[filled], sums[filled] / counts[filled], rtol=1e-12)


@pytest.mark.parametrize("z", [-9e-6, 0.0, 3.5e-6, 9e-6])
def test_the_tracker_s_refinement_stops_at_its_fixed_point(camera, tracker, z):
    """The stopping rule (stop when the estimated distance to the fixed point is below 0.002 px) ends,
    within four steps (three in most frames), at most 0.004 px from the fixed point that twelve steps on the same windows reach;
    the precision is 0.017 px at focus and 0.07 px at |z| = 9 um."""
    c = tracker.config
    rng = np.random.default_rng(int(100 + z * 1e7))
    for _ in range(10):
        frame = camera.sample_frame(camera.expected_image_e([rng.uniform(-1e-6, 1e-6), rng.uniform(-1e-6, 1e-6), z]), rng)
        fit = tracker.lateral(frame).fit
        assert fit.converged and fit.iterations <= 4
        image = (frame.astype(float) - c.offset_adu) * c.gain_e_per_adu
        binned = image.reshape(32, 4, 32, 4).mean(axis=(1, 3))
        start = coarse_centre(binned - np.median(binned))
        reference = refine_symmetric(image.ravel(), tracker.profiler, start, c.extra_variance_e2, 12, 0.0,
                                     first_window_px=c.first_step_half_width_px, window_px=c.lateral_half_width_px,
                                     cycle_tolerance_px=0.0)
        assert np.abs(np.subtract(fit.centre_rc, reference.centre_rc)).max() < 4e-3


def symmetric_step_reference(image, window, centre, h, n_bins, extra_variance_e2, robust_k):
    """radial_kernels.symmetric_step by numpy: the window's linear-splat profile about centre, interpolated back with its
    slope, Huber weights, and the sums of the normal equations (NaN pixels left out)."""
    r0, r1, c0, c1 = window
    block = image[r0:r1, c0:c1].astype(float)
    dy, dx = np.meshgrid(np.arange(r0, r1) - centre[0], np.arange(c0, c1) - centre[1], indexing="ij")
    s = np.clip(np.sqrt((dy / h) ** 2 + (dx / h) ** 2), 1e-6 / h, n_bins - 2.0)  # (rounded as the kernel: a pixel on a bin's edge keeps its bin)
    i, valid = s.astype(int), ~np.isnan(block)
    f, v = s - i, np.where(valid, block, 0.0)
    sums = np.bincount(i[valid], ((1 - f) * v)[valid], n_bins) + np.bincount(i[valid] + 1, (f * v)[valid], n_bins)
    counts = np.bincount(i[valid], (1 - f)[valid], n_bins) + np.bincount(i[valid] + 1, f[valid], n_bins)
    values = np.where(counts > 1e-9, sums / np.where(counts > 1e-9, counts, 1), 0.0)
    step = values[i + 1] - values[i]
    model = values[i] + f * step
    weight = 1 / (np.maximum(model, 0) + extra_variance_e2)
    residual = np.where(valid, block - model, 0.0)
    z = np.abs(residual) * np.sqrt(weight)
    weight = np.where(valid, weight, 0.0) * np.where(z > robust_k, robust_k / np.maximum(z, 1e-300), 1.0)
    q = step / (h * h * s)
    wq, wqq = weight * q, weight * q * q
    return ((wqq * dy * dy).sum(), (wqq * dx * dy).sum(), (wqq * dx * dx).sum(), (wq * residual * dy).sum(),
            (wq * residual * dx).sum(), (weight * residual**2).sum(), int(valid.sum()))


@pytest.mark.parametrize("window", [(0, 64, 0, 64), (7, 56, 9, 58), (0, 30, 40, 64)])
def test_symmetric_step_matches_numpy(camera, window):
    """The compiled step (a vectorised loop whose sums the compiler may reorder) equals the numpy sums to 1e-12 of their
    size, on a noisy bead image with a hot pixel (beyond the Huber limit) and masked (NaN) pixels."""
    rng = np.random.default_rng(6)
    image = camera.sample_frame(camera.expected_image_e([0.3e-6, -0.2e-6, 1e-6]), rng).astype(np.float32) * 2.0
    image[33, 30] += 4000.0
    image[20:22, 40:43] = np.nan
    profiler = RadialProfiler(image.shape, 0.25)
    centre = (image.shape[0] - 1) / 2 - 2.1, (image.shape[1] - 1) / 2 + 3.3
    got = radial_kernels.symmetric_step(image, *window, *centre, 0.25, profiler.n_bins, 3.0, 4.0)
    expected = symmetric_step_reference(image, window, centre, 0.25, profiler.n_bins, 3.0, 4.0)
    assert got[6] == expected[6]
    scale = np.abs(np.array(expected[:6]))
    np.testing.assert_allclose(got[:6], expected[:6], rtol=0, atol=1e-12 * scale.max())


def test_coarse_centre_of_a_background_and_its_deviation_agree():
    """coarse_centre(binned, background=b) is coarse_centre(binned - b), and background_and_bead_bins is numpy's median
    and count of the blocks beyond the threshold."""
    rng = np.random.default_rng(7)
    rr, cc = np.mgrid[:16, :16]
    binned = (3000 + 800 * np.exp(-((rr - 6.3) ** 2 + (cc - 9.6) ** 2) / 4) + rng.normal(0, 15, (16, 16))).astype(np.float32)
    background = float(np.median(binned.astype(float)))  # (the mean of the two middle blocks in float64)
    assert coarse_centre(binned, background=background) == coarse_centre(binned - background)
    row, col = coarse_centre(binned, background=background)
    assert abs(row - (4 * 6.3 + 1.5)) < 1.0 and abs(col - (4 * 9.6 + 1.5)) < 1.0  # pixels of the 4 x 4 blocks
    got_background, got_bins = radial_kernels.background_and_bead_bins(binned, 1.5, 2.5)
    assert got_background == background
    assert got_bins == np.count_nonzero(np.abs(binned.astype(float) - background) > 1.5 * np.sqrt(background + 2.5))
    assert coarse_centre(np.zeros((16, 16), np.float32)) is None
