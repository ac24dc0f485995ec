"""Issue 10, item 3: the precomputed-table renderer (BeadCamera.expected_image_e) is statistically the reference
renderer (expected_image_supersampled_e, the optics' I(r; z) averaged over 3 x 3 samples per pixel, the model of
every earlier run).

Acceptance: the Cramer-Rao bound of the new renderer within 2 % of the old one at every z, the mean images within
0.5 %. The mean image is compared pixel by pixel against the background level (the noise of one pixel is
sqrt(7000) e- = 1.2 % of it), and by its rms over the ROI relative to the image's rms contrast. The frames drawn
from it: the shot noise is Gaussian N(mu, mu) at and above 1000 e- (Poisson below), so per pixel the mean and
variance of many frames match mu / g + offset and (mu + read^2) / g^2 + 1/12 within their standard errors.
"""

from __future__ import annotations

import numpy as np
import pytest

from hexapole_sim.camera import BeadCamera
from hexapole_tracker.cramer_rao import cramer_rao_std, fisher_information

Z_M = np.arange(-9e-6, 9.01e-6, 1e-6)
CRB_STEPS_M = (1e-9, 1e-9, 5e-9)


@pytest.fixture(scope="module")
def camera():
    return BeadCamera()


@pytest.mark.parametrize("z_m", Z_M)
def test_mean_image_and_cramer_rao_bound_match_the_reference(camera, z_m):
    c = camera.config
    blur = np.array([[23e-9, -37e-9, z_m], [31e-9, -29e-9, z_m + 15e-9]])  # two sub-steps of a moving bead
    new, old = camera.expected_image_e(blur), camera.expected_image_supersampled_e(blur)
    assert np.max(np.abs(new - old)) <= 0.005 * c.background_e
    contrast = np.sqrt(np.mean((old - c.background_e) ** 2))
    assert np.sqrt(np.mean((new - old) ** 2)) <= 0.005 * contrast
    extra = c.read_noise_e**2 + c.gain_e_per_adu**2 / 12
    offset = blur - blur[0]

    def crb(render) -> np.ndarray:
        return cramer_rao_std(fisher_information(lambda theta: render(theta + offset), blur[0], CRB_STEPS_M, extra))

    assert np.all(np.abs(crb(camera.expected_image_e) / crb(camera.expected_image_supersampled_e) - 1) <= 0.02)


def test_frames_have_the_mean_and_variance_of_the_model(camera):
    """2000 frames of a bead in focus (mu from about 120 e- in the dark centre to 8400 e-): both noise branches."""
    c = camera.config
    mu = camera.expected_image_e([0.0, 0.0, 1e-6])
    assert (mu < c.poisson_below_e).any() and (mu >= c.poisson_below_e).any()
    count = 2000
    frames = camera.sample_frames(mu, count, np.random.default_rng(7)).astype(float)
    mean, var = frames.mean(axis=0), frames.var(axis=0, ddof=1)
    expected_mean = mu / c.gain_e_per_adu + c.offset_adu
    expected_var = (mu + c.read_noise_e**2) / c.gain_e_per_adu**2 + 1 / 12
    z_mean = (mean - expected_mean) / np.sqrt(expected_var / count)
    z_var = (var - expected_var) / (expected_var * np.sqrt(2 / (count - 1)))
    # 16384 pixels: |z| of a standard normal exceeds 4.5 about once in 100000 draws
    assert np.abs(z_mean).max() < 4.5 and np.abs(z_var).max() < 5.0
    assert abs(z_mean.mean()) * np.sqrt(z_mean.size) < 4 and abs(z_var.mean()) * np.sqrt(z_var.size) < 4


def test_outside_the_table_the_reference_renderer_is_used(camera):
    z = camera.table.range_m[1] + 1e-6
    np.testing.assert_array_equal(camera.expected_image_e([0.0, 0.0, z]), camera.expected_image_supersampled_e([0.0, 0.0, z]))


def test_a_wide_roi_far_from_the_bead_is_background(camera):
    """A search ROI larger than the optics' 12 um reach: pixels beyond it take the profile's last value (the background to 2 %)."""
    mu = camera.expected_image_e([15e-6, 0.0, 0.0], shape_px=(64, 384))  # columns 0-39: 30-34 um from the bead
    assert np.all(np.abs(mu[:, :40] / camera.config.background_e - 1) < 0.02)
    assert np.abs(mu / camera.config.background_e - 1).max() > 0.2  # and the bead is there


def _numpy_frame(camera, mu_e, rng):
    """sample_frame as numpy passes (its formula, the implementation before the compiled loop): the oracle below."""
    c = camera.config
    mu = np.maximum(mu_e, 0.0)
    noise = rng.standard_normal(mu.shape)
    low = mu < c.poisson_below_e
    electrons = mu + noise * np.sqrt(mu + c.read_noise_e**2)
    if low.any():
        electrons[low] = rng.poisson(mu[low]) + noise[low] * c.read_noise_e
    np.minimum(electrons, c.full_well_e, out=electrons)
    electrons *= 1.0 / c.gain_e_per_adu
    electrons += c.offset_adu
    np.rint(electrons, out=electrons)
    np.clip(electrons, 0, c.max_adu, out=electrons)
    return electrons.astype(c.dtype)


def _numpy_expected_image(camera, positions, shape_px):
    """expected_image_e's table path as numpy passes (outer sum, sqrt, offset, integer part, fraction times slope)."""
    rows, cols = shape_px
    step = camera._radial_step_m
    pixel_steps = camera.config.pixel_size_m / step
    y_steps = (np.arange(rows) - (rows - 1) / 2) * pixel_steps
    x_steps = (np.arange(cols) - (cols - 1) / 2) * pixel_steps
    total = 0.0
    for x, y, z in positions:
        dy, dx = y_steps - y / step, x_steps - x / step
        reach = np.sqrt(max(dy[0] ** 2, dy[-1] ** 2) + max(dx[0] ** 2, dx[-1] ** 2))
        n = int(reach - camera._first_radius_steps) + 3
        profile = camera.table.profile(float(z), n)
        if profile.size < n:
            profile = np.concatenate((profile, np.full(n - profile.size, profile[-1])))
        padded = np.concatenate((profile[:1], profile, profile[-1:]))
        index = np.sqrt(np.add.outer(dy * dy, dx * dx)) + (1.0 - camera._first_radius_steps)
        lower = index.astype(np.intp)
        total = total + (padded.take(lower) + (index - lower) * np.diff(padded).take(lower))
    return total * (camera.config.background_e / len(positions))


@pytest.mark.parametrize("bit_depth, gain", [(16, 0.5), (8, 118.0)])
def test_compiled_loops_give_the_numpy_formulas_to_the_bit(bit_depth, gain):
    """The table renderer and the noise are per-pixel compiled loops (camera.py): the same arithmetic in the same order
    as the numpy passes they replaced, so a seeded run's images are those of before to the last bit (beads in and out
    of focus, off centre, a wide ROI beyond the optics' reach, a saturated full well, pixels below the Poisson limit and
    below zero)."""
    from hexapole_sim.camera import camera_config

    camera = BeadCamera(config=camera_config(bit_depth=bit_depth, gain_e_per_adu=gain))
    draw = np.random.default_rng(21)
    for case in range(12):
        shape = [(128, 128), (64, 64), (96, 112), (384, 384)][case % 4]
        positions = np.column_stack([draw.uniform(-3e-6, 3e-6, 2), draw.uniform(-3e-6, 3e-6, 2), draw.uniform(-9e-6, 9e-6, 2)])
        mu = camera.expected_image_e(positions, shape_px=shape)
        assert np.array_equal(mu, _numpy_expected_image(camera, positions, shape))
        mu = mu * [1.0, 12.0, 1.0][case % 3] - [0.0, 0.0, 6500.0][case % 3]  # plain, beyond the full well, low and negative
        assert np.array_equal(camera.sample_frame(mu, np.random.default_rng(case)), _numpy_frame(camera, mu, np.random.default_rng(case)))
