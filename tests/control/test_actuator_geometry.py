import itertools

import numpy as np

from hexapole_control.actuator_geometry import ROTATION_ACTUATION_TO_MEASUREMENT as R, pole_positions_m, to_actuation, to_measurement


def test_rotation_is_proper_and_maps_diagonal_to_optical_axis():
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-15)
    assert np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(to_measurement(np.ones(3) / np.sqrt(3)), [0, 0, 1])
    v = np.array([1.0, -2.0, 0.5])
    assert np.allclose(to_actuation(to_measurement(v)), v)


def test_tips_lie_on_two_planes_in_equilateral_triangles():
    tips = pole_positions_m("measurement")
    upper, lower = tips[[0, 2, 4]], tips[[1, 3, 5]]
    assert np.allclose(upper[:, 2], 342.9e-6, atol=0.05e-6)
    assert np.allclose(lower[:, 2], -342.9e-6, atol=0.05e-6)
    for triangle in (upper, lower):
        sides = [np.linalg.norm(a - b) for a, b in itertools.combinations(triangle, 2)]
        assert np.allclose(sides, 840.0e-6, atol=0.1e-6)
    assert np.isclose(upper[0, 2] - lower[0, 2], 686e-6, atol=0.2e-6)  # 685.9 um; the paper's 508 + 178 um rounds it
