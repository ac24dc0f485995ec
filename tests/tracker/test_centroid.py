"""The naive centroid's bias and its removal by the symmetric refinement."""

import numpy as np

from hexapole_tracker.centroid import naive_centroid, refine_symmetric, thresholded_centroid
from hexapole_tracker.cramer_rao import cramer_rao_std, fisher_information
from hexapole_tracker.radial_profile import RadialProfiler


def test_naive_centroid_is_biased_and_the_refinement_is_not(camera):
    """Noise-free images (mu) at an off-centre bead: the naive centroid misses by pixels, the refined centre by < 1 nm (0.01 px; measured <= 0.4 nm, largest near the ball-lens focus at z = +3 um)."""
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
    geometry = profiler.geometry(centre)
    image = 3.0 + 2.0 * geometry.r_px  # linear in r: each bin is a weighted mean of radii within one bin width
    values, counts = profiler.profile(image, geometry)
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
