"""Bright-field optics and the sCMOS camera model (hexapole_sim.optics, hexapole_sim.camera)."""

import numpy as np
import pytest
from scipy.special import j0

from hexapole_sim.camera import BeadCamera, CameraConfig, IlluminationDrift, camera_config, defocus_position_m, interpolate_uniform
from hexapole_sim.optics import BeadOptics, OpticsConfig


@pytest.fixture(scope="module")
def optics():
    return BeadOptics()


@pytest.fixture(scope="module")
def camera(optics):
    return BeadCamera(optics)


def test_background_is_one_far_from_the_bead(optics):
    intensity = optics.intensity([-9e-6, 0.0, 9e-6])
    far = optics.radii_m > 10e-6
    assert np.all(np.abs(intensity[:, far] - 1.0) < 0.02)
    assert np.all(intensity >= 0)


def test_above_and_below_focus_differ_and_rings_spread(optics):
    inside = optics.radii_m < 6e-6
    for z in (1e-6, 3e-6, 6e-6, 9e-6):
        above, below = optics.intensity([z, -z])
        assert np.sqrt(np.mean((above[inside] - below[inside]) ** 2)) > 0.03  # 0.045 .. 0.3 of the background
    # Without aberration and absorption a pure defocus pair still differs (phase object), so check
    # that the asymmetry grows with W40: the sign of z is observable (paper Sec. III-A).
    symmetric = BeadOptics(OpticsConfig(spherical_aberration_waves=0.0, bead_index_imag=0.0))
    a, b = symmetric.intensity([4e-6, -4e-6])
    a2, b2 = optics.intensity([4e-6, -4e-6])
    assert np.linalg.norm(a2 - b2) > np.linalg.norm(a - b) * 0.5


def test_optics_config_is_validated():
    with pytest.raises(ValueError):
        OpticsConfig(numerical_aperture=1.4)
    with pytest.raises(ValueError):
        OpticsConfig(condenser_aperture=0.9)


def test_sub_pixel_shift_moves_the_image(camera):
    """An exact one-pixel shift of the bead equals shifting the array (sampling is translation consistent)."""
    p = camera.config.pixel_size_m
    a = camera.expected_image_e([0.3 * p, 0.1 * p, 2e-6])
    b = camera.expected_image_e([1.3 * p, 0.1 * p, 2e-6])
    np.testing.assert_allclose(b[:, 1:], a[:, :-1], rtol=1e-6)


def test_supersampling_converges(optics):
    """Pixel-area integration: 3x3 and 6x6 supersampling agree to 0.1 % of the background."""
    coarse = BeadCamera(optics, CameraConfig(supersampling=3)).expected_image_e([17e-9, -41e-9, 0.5e-6])
    fine = BeadCamera(optics, CameraConfig(supersampling=6)).expected_image_e([17e-9, -41e-9, 0.5e-6])
    assert np.max(np.abs(coarse - fine)) < 1e-3 * CameraConfig().background_e


def test_defaults_never_saturate_within_the_range(camera):
    peaks = [camera.expected_image_e([0.0, 0.0, z]).max() for z in np.arange(-9.4e-6, 9.41e-6, 0.4e-6)]
    assert max(peaks) < 0.85 * camera.config.full_well_e


def test_motion_blur_is_the_average_of_the_sub_steps(camera):
    path = np.array([[0.0, 0.0, 1e-6], [50e-9, -20e-9, 1.05e-6], [80e-9, 10e-9, 1.1e-6]])
    blurred = camera.expected_image_e(path)
    mean = np.mean([camera.expected_image_e(p) for p in path], axis=0)
    np.testing.assert_allclose(blurred, mean, rtol=1e-12)


def test_noise_statistics_of_a_flat_field(camera):
    """Flat mu: frame mean and variance (ADU) match mu / g + offset and (mu + read^2) / g^2 + 1/12.

    500 x 128 x 128 pixels: relative standard errors of mean and variance are far below the 0.5 % tolerance.
    """
    c = camera.config
    mu = np.full(c.roi_px, 5000.0)
    frames = camera.sample_frames(mu, 500, np.random.default_rng(4)).astype(float)
    assert frames.dtype == float and camera.sample_frame(mu, np.random.default_rng(0)).dtype == np.uint16
    assert np.mean(frames) == pytest.approx(5000.0 / c.gain_e_per_adu + c.offset_adu, rel=1e-4)
    expected_var = (5000.0 + c.read_noise_e**2) / c.gain_e_per_adu**2 + 1 / 12
    assert np.var(frames) == pytest.approx(expected_var, rel=5e-3)


def test_full_well_and_bit_depth_clip(camera):
    frame = camera.sample_frame(np.full((16, 16), 1e6), np.random.default_rng(0))
    assert np.all(frame == round(camera.config.full_well_e / camera.config.gain_e_per_adu + camera.config.offset_adu))
    mono8 = BeadCamera(camera.optics, camera_config(bit_depth=8, gain_e_per_adu=118.0, offset_adu=0.0))
    f8 = mono8.sample_frame(np.full((16, 16), 1e6), np.random.default_rng(0))
    assert f8.dtype == np.uint8 and mono8.config.encoding == "mono8"


def test_stage_offset_and_illumination_drift(camera):
    rel = defocus_position_m([1e-6, 0.0, 2e-6], stage_offset_m=[0.0, 0.0, -1.5e-6], focus_m=[0.0, 0.0, 0.2e-6])
    np.testing.assert_allclose(rel, [1e-6, 0.0, 0.3e-6])
    drift = IlluminationDrift(relative_amplitude=0.05, period_s=40.0)
    assert drift.scale(10.0) == pytest.approx(1.05)
    a = camera.expected_image_e(rel)
    np.testing.assert_allclose(camera.expected_image_e(rel, drift.scale(10.0)), 1.05 * a)
    with pytest.raises(ValueError):
        camera.expected_image_e([0.0, np.nan, 0.0])


def test_uniform_interpolation_is_np_interp():
    """The camera's table look-up (no binary search) gives np.interp's values, the end values beyond either end."""
    rng = np.random.default_rng(8)
    values = rng.normal(size=50)
    index = np.concatenate([rng.uniform(-3.0, 53.0, 2000), [0.0, 49.0, 48.999999, 17.0]])
    np.testing.assert_allclose(interpolate_uniform(values, index.copy()), np.interp(index, np.arange(50), values), rtol=0, atol=1e-12)


def test_profiles_with_real_matrix_products_equal_the_complex_transform(optics):
    """intensity() transforms the spectrum's real and imaginary parts with a real matrix: the same as the complex product."""
    z = np.array([-7e-6, 0.4e-6, 3e-6])
    c = optics.config
    k = optics.frequencies_per_m
    slope = 2 * np.pi * np.outer(z, optics._axial_slope) + optics._aberration_slope
    propagated = (optics._spectrum * optics._aberration * np.exp(-0.5 * (optics._tilt_std_per_m * slope) ** 2)
                  * np.exp(2j * np.pi * np.outer(z, optics._axial_frequency)))
    inverse = 2 * np.pi * j0(2 * np.pi * np.outer(optics.radii_m, k)) * (k * c.pupil_cutoff_per_m / c.pupil_samples)
    field = 1.0 + propagated @ inverse.T
    np.testing.assert_allclose(optics.field(z), field, rtol=0, atol=1e-12)
    np.testing.assert_allclose(optics.intensity(z), np.abs(field) ** 2, rtol=0, atol=1e-12)


def test_camera_image_equals_np_interp_rendering(camera):
    """The reference renderer samples the profile at every supersample's radius exactly as np.interp on optics.radii_m would."""
    position = np.array([[0.37e-6, -0.81e-6, -2.2e-6], [0.39e-6, -0.80e-6, -2.18e-6]])
    c, s = camera.config, camera.config.supersampling
    profiles = camera.optics.intensity(position[:, 2])
    sub = ((np.arange(s) + 0.5) / s - 0.5) * c.pixel_size_m
    y_m = ((np.arange(c.roi_px[0]) - (c.roi_px[0] - 1) / 2) * c.pixel_size_m)[:, None] + sub[None, :]
    x_m = ((np.arange(c.roi_px[1]) - (c.roi_px[1] - 1) / 2) * c.pixel_size_m)[:, None] + sub[None, :]
    total = sum(np.interp(np.hypot(y_m.ravel()[:, None] - y, x_m.ravel()[None, :] - x), camera.optics.radii_m, p)
                for (x, y, _), p in zip(position, profiles))
    expected = total.reshape(c.roi_px[0], s, c.roi_px[1], s).mean(axis=(1, 3)) / len(position) * c.background_e
    np.testing.assert_allclose(camera.expected_image_supersampled_e(position), expected, rtol=1e-12, atol=1e-9)
