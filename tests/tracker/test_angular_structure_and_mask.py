"""The angular structure of the inner bins (RadialProfiler.radius_vector's angular sampling, the z model's amplitudes)
and the masking of what is not the bead (non_radial_mask); docs/tracking.md, "Angular structure" and "Masking what is
not the bead". Fast checks against direct numpy computations and synthetic cases; the foreign-image scenarios
(tests/tracker/test_foreign_images.py) are the end-to-end ones."""

import numpy as np
import pytest

from hexapole_tracker.non_radial_mask import non_radial_mask
from hexapole_tracker.radial_profile import RadialProfiler
from hexapole_tracker.tracker import Tracker, TrackerConfig, TrackStatus
from hexapole_tracker.z_model import ZModel

H = 0.25


def reference(image, centre, orders, bins, keep=None):
    """Per bin round(r / h) < bins: the means of cos n t, sin n t, and the centred scatter and cross moments, by numpy
    (over the pixels keep marks; None: all)."""
    rr, cc = np.mgrid[: image.shape[0], : image.shape[1]]
    dy, dx = rr - centre[0], cc - centre[1]
    b = np.rint(np.hypot(dy, dx) / H).astype(int)
    if keep is not None:
        b = np.where(keep, b, -1)
    t = np.arctan2(dy, dx)
    features = np.array([f(n * t) for n in orders for f in (np.cos, np.sin)])
    means = np.zeros((features.shape[0], bins))
    scatter, cross = np.zeros((bins, features.shape[0], features.shape[0])), np.zeros((bins, features.shape[0]))
    for i in range(bins):
        f, v = features[:, b == i], image[b == i].astype(float)
        if v.size:
            means[:, i] = f.mean(axis=1)
            fc = f - f.mean(axis=1, keepdims=True)
            scatter[i], cross[i] = fc @ fc.T, fc @ (v - v.mean())
    return means, scatter, cross


@pytest.mark.parametrize("orders", [(2, 4, 8), (1, 3, 4)])
def test_angular_sampling_and_moments_match_numpy(orders):
    """The compiled kernel's angular sampling and moments (even orders from (dx + i dy)^2 / r^2, odd ones from the unit
    vector) equal the direct computation, here about an off-pixel centre of a noise image."""
    image = np.random.default_rng(0).normal(5000, 70, (64, 64)).astype(np.float32)
    profiler, centre, bins = RadialProfiler((64, 64), H), (31.3, 32.8), 41
    means, scatter, cross = reference(image, centre, orders, bins)
    _, _, angular = profiler.radius_vector(image, centre, None, 3.0, orders, bins)
    np.testing.assert_allclose(angular, means, atol=1e-12)
    got_scatter, got_cross, got_means = profiler.angular_moments(image, centre, None, 3.0, orders, bins)
    np.testing.assert_allclose(got_means, means, atol=1e-12)
    np.testing.assert_allclose(got_scatter, scatter, atol=1e-9)
    np.testing.assert_allclose(got_cross, cross, rtol=1e-9, atol=1e-6)


@pytest.mark.parametrize("outliers", [[], [(33, 30)], [(20, 44), (2, 61)], [(0, 0), (31, 33), (63, 63)]])
def test_sigma_clipping_matches_numpy(outliers):
    """One pass of 6-sigma clipping, as numpy computes it: the bins' means over all pixels, then every pixel beyond
    6 shot-noise stds of its bin's mean left out of the values, counts, angular sampling and moments. Outliers (none; in
    an inner bin; mid-field and near a corner; at both corners and the centre) exercise the kernel's shortcuts: the
    sums of a bin without one are kept, and only the disc of the flagged bins is summed again."""
    rng = np.random.default_rng(4)
    image = rng.normal(5000, 70, (64, 64)).astype(np.float32)
    for row, col in outliers:
        image[row, col] += 3000.0
    image[10, 12] = np.nan  # a masked pixel too
    profiler, centre, orders, bins, ev = RadialProfiler((64, 64), H), (31.4, 32.7), (2, 4, 8), 41, 3.0
    rr, cc = np.mgrid[:64, :64]
    b = np.rint(np.hypot(rr - centre[0], cc - centre[1]) / H).astype(int)
    valid = ~np.isnan(image)
    n = np.bincount(b[valid], minlength=profiler.n_bins)
    mean = np.bincount(b[valid], image[valid].astype(float), minlength=profiler.n_bins) / np.maximum(n, 1)
    limit = 6.0 * np.sqrt(np.maximum(mean, 0) + ev)
    keep = valid & (np.abs(image - mean[b]) <= limit[b])
    assert np.any(valid & ~keep) == bool(outliers)  # (an outlier in a bin of a few pixels can take its neighbours with it)
    kept_n = np.bincount(b[keep], minlength=profiler.n_bins)
    kept_mean = np.bincount(b[keep], image[keep].astype(float), minlength=profiler.n_bins) / np.maximum(kept_n, 1)
    values, counts, angular = profiler.radius_vector(image, centre, 6.0, ev, orders, bins)
    np.testing.assert_array_equal(counts, kept_n)
    np.testing.assert_allclose(values, kept_mean, rtol=1e-12)
    means, scatter, cross = reference(image, centre, orders, bins, keep)
    np.testing.assert_allclose(angular, means, atol=1e-12)
    got_scatter, got_cross, got_means = profiler.angular_moments(image, centre, 6.0, ev, orders, bins)
    np.testing.assert_allclose(got_means, means, atol=1e-12)
    np.testing.assert_allclose(got_scatter, scatter, atol=1e-9)
    np.testing.assert_allclose(got_cross, cross, rtol=1e-9, atol=1e-6)


def test_masked_pixels_are_in_no_bin():
    """A NaN pixel (masked) is left out of the radius vector, its counts and its angular sampling."""
    image = np.random.default_rng(1).normal(5000, 70, (64, 64)).astype(np.float32)
    profiler, centre = RadialProfiler((64, 64), H), (31.6, 32.2)
    masked = image.copy()
    masked[30:34, 36:40] = np.nan
    values, counts, angular = profiler.radius_vector(masked, centre, 6.0, 3.0, (4,), 41)
    kept = ~np.isnan(masked)
    rr, cc = np.mgrid[:64, :64]
    b = np.rint(np.hypot(rr - centre[0], cc - centre[1]) / H).astype(int)
    np.testing.assert_array_equal(counts[:200], np.bincount(b[kept], minlength=200)[:200])
    assert np.all(np.isfinite(values)) and np.all(np.isfinite(angular))


def test_the_match_predicts_the_frame_s_angular_sampling(z_model):
    """A model with angular amplitudes H: a radius vector made as S(z0) + H(z0) g for one frame's sampling g is matched at
    z0 with that g, and not without it (the inner bins then carry a bias the uniform model does not explain)."""
    rng = np.random.default_rng(3)
    bins, orders = 41, (4,)
    amplitudes = 300.0 * np.sin(np.linspace(0, 6, z_model.z_m.size))[:, None, None] * rng.uniform(0.5, 1.0, (1, 2, bins))
    model = ZModel(z_model.z_m, z_model.profiles_e, z_model.valid, z_model.bin_width_px, z_model.pixel_size_m, z_model.roi_px,
                   angular_orders=orders, angular_e=amplitudes)
    z0 = 1.234e-6
    g = rng.uniform(-0.6, 0.6, (2, bins))
    k = int(np.searchsorted(model.z_m, z0))
    f = (z0 - model.z_m[k - 1]) / (model.z_m[k] - model.z_m[k - 1])
    profile = np.zeros(model.valid.size)
    profile[model.valid] = model.evaluate(z0)[0]
    profile[:bins] += np.einsum("jb,jb->b", (1 - f) * amplitudes[k - 1] + f * amplitudes[k], g) * model.valid[:bins]
    counts = np.full(model.valid.size, 50.0)
    with_sampling = model.match(profile, counts, 3.0, angular=g)
    without = model.match(profile, counts, 3.0)
    assert abs(with_sampling.z_m - z0) < 2e-9  # the spline of H between knots against its linear interpolation here
    assert abs(without.z_m - z0) > 10 * abs(with_sampling.z_m - z0)


def test_model_file_keeps_the_angular_structure_and_the_mask(z_model, tmp_path):
    amplitudes = np.random.default_rng(4).normal(0, 20, (z_model.z_m.size, 6, 41))
    model = ZModel(z_model.z_m, z_model.profiles_e, z_model.valid, z_model.bin_width_px, z_model.pixel_size_m, z_model.roi_px,
                   angular_orders=(2, 4, 8), angular_e=amplitudes, mask_sigma=6.0)
    model.save(tmp_path / "m.npz")
    back = ZModel.load(tmp_path / "m.npz")
    assert back.angular_orders == (2, 4, 8) and back.angular_bins == 41 and back.mask_sigma == 6.0
    np.testing.assert_array_equal(back.angular_e, amplitudes)
    assert Tracker(TrackerConfig(), back).angular == ((2, 4, 8), 41, 0)  # a file without radial terms: none
    with pytest.raises(ValueError, match="angular_e"):
        ZModel(z_model.z_m, z_model.profiles_e, z_model.valid, z_model.bin_width_px, z_model.pixel_size_m, z_model.roi_px,
               angular_orders=(2, 4), angular_e=amplitudes)
    # with the two radial-offset rows after the angular ones (docs/tracking.md "Sub-pixel radial sampling")
    radial = np.random.default_rng(5).normal(0, 20, (z_model.z_m.size, 8, 41))
    ZModel(z_model.z_m, z_model.profiles_e, z_model.valid, z_model.bin_width_px, z_model.pixel_size_m, z_model.roi_px,
           angular_orders=(2, 4, 8), angular_e=radial, radial_terms=2).save(tmp_path / "r.npz")
    back = ZModel.load(tmp_path / "r.npz")
    assert back.radial_terms == 2 and Tracker(TrackerConfig(), back).angular == ((2, 4, 8), 41, 2)
    np.testing.assert_array_equal(back.angular_e, radial)
    with pytest.raises(ValueError, match="angular_e"):
        ZModel(z_model.z_m, z_model.profiles_e, z_model.valid, z_model.bin_width_px, z_model.pixel_size_m, z_model.roi_px,
               angular_orders=(2, 4, 8), angular_e=radial)


def test_the_project_s_calibration_stores_angular_structure_and_no_mask(z_model):
    """The default calibration measures the angular orders (2, 4, 8) within 10 px, and on the project's radially symmetric
    renderer it finds no structure to mask: its trackers do not pay for the mask."""
    assert z_model.angular_orders == (2, 4, 8) and z_model.angular_bins == int(10.0 / H) + 1 and z_model.radial_terms == 2
    assert z_model.mask_sigma == 0.0 and Tracker(TrackerConfig(), z_model).mask_sigma == 0.0


def test_a_speck_of_dust_is_masked_and_nothing_else(camera, tracker):
    """A speck darkening the background by 3 % (2.5 stds of one pixel's noise at its centre) 25 px from the bead: the mask
    holds its centre and lies within 3 speck widths of it; the same frame without the speck has no mask."""
    rng = np.random.default_rng(5)
    mu = camera.expected_image_e([30e-9, -20e-9, -4e-6])
    rr, cc = np.mgrid[: mu.shape[0], : mu.shape[1]]
    speck_rc, width_px = (40.0, 85.0), 3.0
    speck = 1.0 - 0.03 * np.exp(-((rr - speck_rc[0]) ** 2 + (cc - speck_rc[1]) ** 2) / (2 * width_px**2))
    masked_tracker = Tracker(TrackerConfig(mask_sigma=6.0), tracker.z_model)
    frames = {"clean": camera.sample_frame(mu, rng), "speck": camera.sample_frame(mu * speck, rng)}
    for name, frame in frames.items():
        lateral = masked_tracker.lateral(frame)
        if name == "clean":
            image = masked_tracker.photoelectrons(frame)[0]
            assert non_radial_mask(image, lateral.fit, H, masked_tracker.config.extra_variance_e2, 6.0, 5) is None
            assert lateral.mask is None and lateral.masked_px == 0
        else:
            mask = lateral.mask
            assert mask is not None and mask[int(speck_rc[0]), int(speck_rc[1])] and lateral.masked_px == np.count_nonzero(mask)
            distance = np.hypot(rr[mask] - speck_rc[0], cc[mask] - speck_rc[1])
            assert distance.max() <= 3 * width_px + 5
            assert masked_tracker.track(frame).status is TrackStatus.TRACKING


def test_the_bead_s_own_point_symmetric_structure_is_not_masked(camera, tracker):
    """A 2-fold angular modulation of the bead's rings (astigmatism-like, point-symmetric about the bead: the z model's
    angular structure describes it) is left alone; the same amplitude as a 1-fold one (no twin at the mirror point) is
    masked."""
    rng = np.random.default_rng(6)
    centre_m = np.array([30e-9, -20e-9, 2e-6])
    mu = camera.expected_image_e(centre_m)
    rows, cols = mu.shape
    rr, cc = np.mgrid[:rows, :cols]
    p = camera.config.pixel_size_m
    dy, dx = rr - (rows - 1) / 2 - centre_m[1] / p, cc - (cols - 1) / 2 - centre_m[0] / p
    t, ring = np.arctan2(dy, dx), np.exp(-np.hypot(dy, dx) ** 2 / (2 * 15.0**2))
    masked_tracker = Tracker(TrackerConfig(mask_sigma=6.0), tracker.z_model)
    two_fold = masked_tracker.lateral(camera.sample_frame(mu * (1 + 0.03 * np.cos(2 * t) * ring), rng))
    one_fold = masked_tracker.lateral(camera.sample_frame(mu * (1 + 0.03 * np.cos(t) * ring), rng))
    assert two_fold.masked_px == 0
    assert one_fold.masked_px > 0
