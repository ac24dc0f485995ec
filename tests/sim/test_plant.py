"""The plant's Brownian motion and exposure averaging against exact results."""

import numpy as np
import pytest

from hexapole_control.bead import BeadProperties
from hexapole_sim.plant import BeadPlant, PlantConfig

bead = BeadProperties()
D = bead.diffusion_m2_per_s
TS = 0.005


def free_run(config, n_steps, batch, seed):
    plant = BeadPlant(config, batch=batch, seed=seed)
    true, frames = np.zeros((n_steps, batch, 3)), np.zeros((n_steps, batch, 3))
    for k in range(n_steps):
        true[k], frames[k] = plant.position_m, plant.measurement.position_m
        plant.step(np.zeros(6))
    return true, frames


def test_free_diffusion_msd_slope_is_2d():
    """Controller off, gravity off, zero current: MSD(lag) = 2 D lag per axis.

    Displacements over non-overlapping windows of L steps are independent
    N(0, 2 D L t_s); their mean square over n samples has relative std sqrt(2/n).
    """
    n_steps, batch, lag = 2000, 200, 10
    true, _ = free_run(PlantConfig(buoyancy=False, measurement_noise_m=(0, 0, 0)), n_steps + 1, batch, seed=11)
    steps = true[lag::lag] - true[:-lag:lag]
    n = steps.shape[0] * batch
    for axis in range(3):
        msd = np.mean(steps[..., axis] ** 2)
        assert msd / (2 * D * lag * TS) == pytest.approx(1.0, abs=4 * np.sqrt(2 / n))


@pytest.mark.parametrize("substeps", [2, 10])
def test_exposure_averaged_frames_have_the_blurred_msd(substeps):
    """For full-frame exposure, consecutive frame averages differ by var 2 D t_s (1 - 1/3): exact for any substeps."""
    n_steps, batch = 1000, 200
    _, frames = free_run(PlantConfig(buoyancy=False, substeps=substeps, measurement_noise_m=(0, 0, 0)), n_steps, batch, seed=substeps)
    diffs = np.diff(frames[10:], axis=0)[::2]  # every other difference: nearly independent
    n = diffs.shape[0] * batch
    for axis in range(3):
        ratio = np.mean(diffs[..., axis] ** 2) / (2 * D * TS * 2 / 3)
        assert ratio == pytest.approx(1.0, abs=4 * np.sqrt(2 / n) * 1.2)


def test_buoyant_weight_drifts_the_free_bead_down():
    n_steps, batch = 400, 200
    true, _ = free_run(PlantConfig(buoyancy=True), n_steps + 1, batch, seed=3)
    drift = np.mean(true[-1, :, 2] - true[0, :, 2])
    expected = -bead.buoyant_weight_n / bead.drag_n_s_per_m * n_steps * TS
    assert drift == pytest.approx(expected, abs=4 * np.sqrt(2 * D * n_steps * TS / batch))


def test_delivered_frame_lags_by_the_configured_delay():
    plant = BeadPlant(PlantConfig(measurement_noise_m=(0, 0, 0), exposure_time_s=0.0, buoyancy=False), seed=1)
    history = []
    for _ in range(5):
        history.append(plant.position_m.copy())
        assert plant.measurement.frame_index == plant.tick - 2
        plant.step(np.zeros(6))
    assert plant.tick == 5
    assert np.array_equal(plant.measurement.position_m, history[3])  # point-sampled frame k - 2


def test_refuses_bad_configuration():
    with pytest.raises(ValueError):
        PlantConfig(substeps=3)
    with pytest.raises(ValueError):
        PlantConfig(exposure_time_s=0.003)
    with pytest.raises(ValueError):
        BeadPlant().step([np.nan] * 6)


def test_stage_offset_moves_the_measurement_not_the_bead():
    config = PlantConfig(measurement_noise_m=(0, 0, 0), buoyancy=False)
    still, moved = BeadPlant(config, seed=9), BeadPlant(config, seed=9)
    moved.stage_offset_m = np.array([0.0, 0.0, 2e-6])
    for _ in range(4):
        still.step(np.zeros(6))
        moved.step(np.zeros(6))
    assert np.array_equal(still.position_m, moved.position_m)
    # frames exposed after the stage moved (frame 0 onward) carry the offset; delivered with the 2-frame delay
    assert np.allclose(moved.measurement.position_m - still.measurement.position_m, [0.0, 0.0, 2e-6], atol=1e-18)
