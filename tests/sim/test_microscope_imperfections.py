"""The imperfect-microscope renderer: without imperfections it is the project's camera; each parameter does what
its documentation says."""

import numpy as np
import pytest

from hexapole_sim.camera import BeadCamera, CameraConfig
from hexapole_sim.microscope_imperfections import DOCUMENTED, ImperfectScene, Imperfections, documented_scene


def test_without_imperfections_it_is_the_project_s_camera():
    """Equal to the project's reference renderer (the optics at every pixel), and to its fast table renderer within
    its measured agreement with the reference (1.8e-4 of the background; tests/sim/test_fast_renderer.py allows 0.5 %)."""
    reference, fast, scene = BeadCamera(config=CameraConfig(renderer="reference")), BeadCamera(), ImperfectScene()
    for position in ([0.0123e-6, -0.4e-6, 1e-6], [0.7e-6, 0.2e-6, -8e-6]):
        image = scene.expected_image_e(position)
        np.testing.assert_allclose(image, reference.expected_image_e(position), rtol=0, atol=0.01)
        np.testing.assert_allclose(image, fast.expected_image_e(position), rtol=0, atol=2e-4 * fast.config.background_e)


def test_every_documented_imperfection_changes_the_image():
    position = [0.1e-6, 0.0, 3e-6]
    for name in DOCUMENTED:
        scene = documented_scene(name)
        plain = ImperfectScene(camera=scene.camera_config, optics=scene.optics.config).expected_image_e(position)
        if name == "other_objective":
            assert scene.camera_config.pixel_size_m == 130e-9 and scene.optics.config.numerical_aperture == 0.5
            assert np.abs(plain - BeadCamera().expected_image_e(position)).max() > 1000  # another objective, another image
        else:
            assert np.abs(scene.expected_image_e(position) - plain).max() > 0.005 * scene.camera_config.background_e, name


def test_ring_modulation_amplitude_gradient_and_hot_pixels_as_documented():
    background = 7000.0
    z = 5e-6
    plain = ImperfectScene().expected_image_e([0.0, 0.0, z])
    for m in (0.01, 0.05):
        modulated = ImperfectScene(Imperfections(ring_modulation_4=m)).expected_image_e([0.0, 0.0, z])
        peak = np.abs(modulated - plain).max() / background
        assert 0.7 * m < peak <= 1.001 * m  # the peak of the angular structure, as a fraction of the background (pixel averaging lowers it a little)
    gradient = ImperfectScene(Imperfections(illumination_gradient=0.02, gradient_angle_rad=0.0)).expected_image_e([0.0, 0.0, z])
    left, right = gradient[:, :4].mean() / plain[:, :4].mean(), gradient[:, -4:].mean() / plain[:, -4:].mean()
    assert right - left == pytest.approx(0.02 * 124 / 128, rel=0.02)  # columns 2 and 125 (centres of the 4-column strips)
    hot = ImperfectScene(Imperfections(hot_pixels=20, hot_pixel_e=3000.0)).expected_image_e([0.0, 0.0, z]) - plain
    assert np.count_nonzero(hot > 1.0) == 20 and hot.max() <= 3000.0 + 1e-6


def test_bad_parameters_are_refused():
    for bad in (dict(astigmatism_m=-1e-7), dict(dust_depth=1.5), dict(hot_pixels=-1), dict(second_bead_m=(1e-6, 0.0)),
                dict(ring_modulation_4=float("nan"))):
        with pytest.raises(ValueError):
            Imperfections(**bad)
