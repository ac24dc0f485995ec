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


def heavy_bead_on_the_wall(batch, seed, steps=200):
    """A bead whose buoyant weight is 0.5 pN (the z calibration's pull-down force) on a coverslip at -radius."""
    heavy = BeadProperties(density_kg_m3=5434.0)
    config = PlantConfig(coverslip_z_m=-heavy.radius_m, measurement_noise_m=(0, 0, 0))
    return heavy, BeadPlant(config, heavy, batch=batch, seed=seed)


def test_coverslip_wall_gives_the_boltzmann_layer():
    """On the wall under a constant force F the heights above contact are exponential with mean and std k_B T / F
    (8.1 nm at 0.5 pN), exactly at the substep ends even though each substep's drift (47 nm) is six times that."""
    heavy, plant = heavy_bead_on_the_wall(batch=2000, seed=2)
    scale = heavy.thermal_energy_j / heavy.buoyant_weight_n
    heights, lowest = [], np.inf
    for k in range(160):
        plant.step(np.zeros(6))
        lowest = min(lowest, plant.position_m[:, 2].min(), plant.measurement.position_m[:, 2].min(),
                     plant.measurement.substep_means_m[..., 2].min())
        if k >= 40 and k % 4 == 0:  # the layer relaxes in gamma k_B T / F^2 = 0.4 ms: every sample is independent
            heights.append(plant.position_m[:, 2].copy())
    assert lowest >= 0.0  # the centre never below contact, neither the bead nor its exposure averages
    h = np.concatenate(heights)
    standard_error = scale / np.sqrt(h.size)
    assert abs(h.mean() - scale) < 4 * standard_error
    assert abs(h.std() - scale) < 4 * standard_error * np.sqrt(2)  # exponential: var(s^2) = 8 s^4 / n, so se(s) ~ sqrt(2) s / sqrt(n)


def test_far_coverslip_leaves_the_seeded_run_unchanged():
    """Free diffusion far from the wall: the default coverslip (100 um below) and no wall give the same run, bit for bit."""
    runs = []
    for coverslip in (PlantConfig().coverslip_z_m, -np.inf):
        plant = BeadPlant(PlantConfig(coverslip_z_m=coverslip), batch=20, seed=4)
        for _ in range(300):
            plant.step(np.zeros(6))
        runs.append((plant.position_m.copy(), plant.measurement.position_m.copy()))
    assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][1], runs[1][1])


def test_coverslip_refuses_nan_and_a_bead_below_it():
    with pytest.raises(ValueError):
        PlantConfig(coverslip_z_m=np.nan)
    with pytest.raises(ValueError):
        BeadPlant(PlantConfig(coverslip_z_m=-1e-6), initial_position_m=(0.0, 0.0, 0.0))  # centre 0.4 um inside the glass


def test_measurement_carries_the_stage_offset_of_its_frame():
    plant = BeadPlant(PlantConfig(), seed=1)
    offsets = []
    for k in range(5):
        plant.stage_offset_m = np.array([0.0, 0.0, k * 1e-7])
        offsets.append(plant.stage_offset_m)
        plant.step(np.zeros(6))
    assert np.array_equal(plant.measurement.stage_offset_m, offsets[3])  # frame 3 (tick 5 - 2), completed by the step from tick 3


@pytest.mark.parametrize("delay", [2, 3])
def test_upcoming_exposure_is_the_next_ticks_frame_whatever_the_currents(delay):
    """The camera backend renders the next tick's frame a tick ahead: at tick k, upcoming_exposure() must be what
    `measurement` carries at tick k + 1 (same substep means, stage offset, index, exposure centre), for any currents
    applied over [k, k + 1] and a stage move meanwhile."""
    rng = np.random.default_rng(5)
    plant = BeadPlant(PlantConfig(measurement_delay_steps=delay), seed=9)
    for tick in range(12):
        upcoming = plant.upcoming_exposure()
        if tick == 6:
            plant.stage_offset_m = np.array([0.0, 0.0, 1e-6])
        plant.step(rng.uniform(-1.5, 1.5, 6))
        delivered = plant.measurement
        assert upcoming.frame_index == delivered.frame_index == tick + 1 - delay
        assert upcoming.exposure_centre_s == delivered.exposure_centre_s
        np.testing.assert_array_equal(upcoming.substep_means_m, delivered.substep_means_m)
        np.testing.assert_array_equal(upcoming.stage_offset_m, delivered.stage_offset_m)
        assert np.all(np.abs(delivered.position_m - upcoming.position_m) < 6 * np.array(PlantConfig().measurement_noise_m))  # only the noise


def test_upcoming_exposure_is_unknown_with_a_one_frame_delay():
    assert BeadPlant(PlantConfig(measurement_delay_steps=1)).upcoming_exposure() is None
