"""The naive centroid's bias and its removal by the symmetric refinement."""

import numpy as np
import pytest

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
