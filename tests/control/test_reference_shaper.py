"""The reference shaper: straight moves at the speed limit, exact arrival, no shaping at infinite speed."""

import numpy as np
import pytest

from hexapole_control.reference_shaper import ReferenceShaper


def test_moves_in_a_straight_line_at_the_speed_limit_and_arrives_exactly():
    shaper = ReferenceShaper(40e-6, 0.005)
    target = np.array([20e-6, -10e-6, 5e-6])
    path = [shaper.step(target).copy() for _ in range(200)]
    steps = np.linalg.norm(np.diff([np.zeros(3)] + path, axis=0), axis=1)
    assert steps.max() <= 40e-6 * 0.005 * (1 + 1e-12)
    n_move = int(np.ceil(np.linalg.norm(target) / (40e-6 * 0.005)))
    assert np.array_equal(path[n_move - 1], target) and not np.array_equal(path[n_move - 2], target)
    direction = target / np.linalg.norm(target)
    for point in path[:n_move]:  # on the segment from the origin to the target
        assert np.linalg.norm(point - np.dot(point, direction) * direction) < 1e-18
    assert shaper.arrived(target)


def test_infinite_speed_jumps_and_a_new_target_mid_move_turns_toward_it():
    jumper = ReferenceShaper(float("inf"), 0.005)
    assert np.array_equal(jumper.step([1e-6, 2e-6, 3e-6]), [1e-6, 2e-6, 3e-6])
    shaper = ReferenceShaper(1e-3, 0.005)  # 5 um per tick
    shaper.step([20e-6, 0, 0])
    now = shaper.step([0, 20e-6, 0]).copy()
    assert np.isclose(np.linalg.norm(now - [5e-6, 0, 0]), 5e-6)


@pytest.mark.parametrize("speed", [0.0, -1.0, float("nan")])
def test_refuses_a_speed_that_is_not_positive(speed):
    with pytest.raises(ValueError, match="speed limit"):
        ReferenceShaper(speed, 0.005)
