"""The sub-pixel radial sampling of the inner bins (RadialProfiler.radius_vector's radial-offset rows, the z model's
amplitudes of them) and the robust z match (ZModel.match's Huber weights); docs/tracking.md, "Sub-pixel radial
sampling" and "Robust z match"."""

import numpy as np
import pytest

from hexapole_tracker.radial_profile import RadialProfiler
from hexapole_tracker.tracker import Tracker, TrackerConfig, TrackStatus

H = 0.25


def test_radial_offset_rows_are_the_pixels_legendre_means():
    """After the angular rows: per inner bin round(r / h), the means of u = 2 (r / h - bin) and (3 u^2 - 1) / 2 over its
    pixels, as numpy computes them, about an off-pixel centre."""
    image = np.random.default_rng(2).normal(5000, 70, (64, 64)).astype(np.float32)
    profiler, centre, bins = RadialProfiler((64, 64), H), (31.3, 32.8), 41
    rr, cc = np.mgrid[:64, :64]
    s = np.hypot(rr - centre[0], cc - centre[1]) / H
    b = np.rint(s).astype(int)
    u = 2 * (s - b)
    expected = np.zeros((2, bins))
    for i in range(bins):
        if np.any(b == i):
            expected[:, i] = u[b == i].mean(), (1.5 * u[b == i] ** 2 - 0.5).mean()
    _, _, angular = profiler.radius_vector(image, centre, None, 3.0, (2, 4), bins, radial_terms=2)
    assert angular.shape == (6, bins)
    np.testing.assert_allclose(angular[4:], expected, atol=1e-12)
    _, _, one = profiler.radius_vector(image, centre, None, 3.0, (), bins, radial_terms=1)
    np.testing.assert_allclose(one, expected[:1], atol=1e-12)
    with pytest.raises(ValueError, match="radial_terms"):
        profiler.radius_vector(image, centre, None, 3.0, (2,), bins, radial_terms=3)


def noise_free_frame(camera, position):
    """The camera's frame of the expected image without noise (gain, offset, rounding)."""
    c = camera.config
    return np.rint(camera.expected_image_e(position) / c.gain_e_per_adu + c.offset_adu).astype(c.dtype)


PHASES_PX = np.linspace(0.0, 0.75, 4)


def phase_errors(camera, tracker, z):
    """z errors (m) of noise-free frames at the 16 sub-pixel positions of a 4 x 4 grid (0.25 px steps), at z."""
    p = camera.config.pixel_size_m
    errors = []
    for fy in PHASES_PX:
        for fx in PHASES_PX:
            result = tracker.track(noise_free_frame(camera, [fx * p, fy * p, z]))
            assert result.status is TrackStatus.TRACKING
            errors.append(result.z_m - z)
    return np.array(errors)


def test_sub_pixel_position_leaves_no_z_bias(camera, tracker, z_model_without_radial_terms):
    """Noise-free frames on a grid of sub-pixel positions at z = +4.5 um (near the focus spot: steep inner profile, few
    pixels per inner bin) and +1.8 um: every z within 4 nm (measured 3.1 nm). The same calibration frames without the
    radial terms (radial_offset_terms = 0) leave more than 5 nm at +4.5 um (measured 6.6 nm; on the foreign-image
    renderer's plain bead, with its calibration, 17.4 nm without and 1.4 nm with). Noise-free frames and a calibration
    of a fixed seed: deterministic."""
    worst = max(np.abs(phase_errors(camera, tracker, z)).max() for z in (4.5e-6, 1.8e-6))
    worst_without = np.abs(phase_errors(camera, Tracker(TrackerConfig(), z_model_without_radial_terms), 4.5e-6)).max()
    print(f"largest z error over the sub-pixel grid {worst * 1e9:.2f} nm, without the radial terms {worst_without * 1e9:.2f} nm")
    assert worst <= 4e-9
    assert worst_without > 5e-9


def test_robust_z_match_ignores_a_few_corrupted_bins(z_model, camera):
    """A radius vector with two inner bins 40 shot-noise stds off (pixels the model cannot predict) moves z by at most
    5 nm with the Huber weights (measured 3.1 nm) and by at least 15 nm without them (robust_k=None; measured 22.5 nm)."""
    z = 4.5e-6
    k = int(np.argmin(np.abs(z_model.z_m - z)))
    profile = z_model.profiles_e[k].copy()
    counts = np.where(z_model.valid, 8.0, 0.0)
    extra = camera.config.read_noise_e**2
    clean = z_model.match(profile, counts, extra)
    inner = np.flatnonzero(z_model.valid)[:2]
    corrupted = profile.copy()
    corrupted[inner] += 40 * np.sqrt((profile[inner] + extra) / counts[inner])
    robust, plain = z_model.match(corrupted, counts, extra), z_model.match(corrupted, counts, extra, robust_k=None)
    print(f"clean {clean.z_m * 1e9:.2f} nm, robust {robust.z_m * 1e9:.2f} nm, plain {plain.z_m * 1e9:.2f} nm")
    assert abs(robust.z_m - clean.z_m) <= 5e-9
    assert abs(plain.z_m - clean.z_m) >= 15e-9
