"""The camera measurement backend's inputs: the plant's substep means and the camera's own noise stream."""

from __future__ import annotations

import numpy as np

from hexapole_sim.image_backend import CameraBackend
from hexapole_sim.plant import BeadPlant, PlantConfig


def run(plant, ticks, stage_at=None):
    out = []
    for k in range(ticks):
        if stage_at is not None and k == stage_at:
            plant.stage_offset_m = np.array([0.0, 0.0, 1e-6])
        out.append(plant.step(np.zeros((plant.batch, 6))))
    return out


def test_substep_means_average_to_the_frame():
    plant = BeadPlant(batch=3, seed=4)
    delivered = run(plant, 30, stage_at=12)
    plant_noise_free = BeadPlant(PlantConfig(measurement_noise_m=(0.0, 0.0, 0.0)), batch=3, seed=4)
    for m, clean in zip(delivered, run(plant_noise_free, 30, stage_at=12)):
        assert m.substep_means_m.shape == (2, 3, 3)
        np.testing.assert_allclose(m.substep_means_m.mean(axis=0), clean.position_m, rtol=0, atol=1e-18)


def test_substep_means_of_a_point_sample_and_longer_substeps():
    point = BeadPlant(PlantConfig(exposure_time_s=0.0), seed=1)
    m = run(point, 5)[-1]
    assert m.substep_means_m.shape == (1, 1, 3)
    fine = BeadPlant(PlantConfig(substeps=8, measurement_noise_m=(0.0, 0.0, 0.0)), seed=1)
    m = run(fine, 5)[-1]
    assert m.substep_means_m.shape == (8, 1, 3)
    np.testing.assert_allclose(m.substep_means_m.mean(axis=0), m.position_m, rtol=0, atol=1e-18)


def test_recording_leaves_the_trajectory_unchanged():
    """The draws are those of the plant before the record existed: the RNG state after n steps is unchanged in count."""
    plant = BeadPlant(seed=9)
    run(plant, 10)
    reference = np.random.Generator(np.random.PCG64(9))
    reference.standard_normal((1, 3))  # the first delivery's noise
    for _ in range(10):
        for _substep in range(2):
            reference.standard_normal((2, 1, 3))
        reference.standard_normal((1, 3))
    assert plant.rng.bit_generator.state == reference.bit_generator.state


def test_camera_noise_has_its_own_stream():
    a, b = CameraBackend(seed=3), CameraBackend(seed=3)
    positions = np.zeros((2, 3))
    np.testing.assert_array_equal(a.frame(positions), b.frame(positions))
    assert not np.array_equal(a.frame(positions), CameraBackend(seed=4).frame(positions))
    assert a.rng.bit_generator.state != np.random.Generator(np.random.PCG64(3)).bit_generator.state
