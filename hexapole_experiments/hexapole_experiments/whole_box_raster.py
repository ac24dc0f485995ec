"""The closed loop over the whole workspace box, offline: both inverse models, with and without disturbance rejection.

A 5 x 5 x 3 grid across +-50 um lateral and +-9 um axial (the Fig. 11 raster
widened to the whole box); each point is one bead of a batched offline loop
(hexapole_sim.closed_loop) held at its setpoint by the minimum-variance law
at the optimal gain. Per configuration: the largest |mean offset| over the
points against eq. (9)'s predicted one (inverse_model_error.steady_offset_m)
and against the standard error of one point's mean, and the range of the
per-point std against the exact theory.

    python -m hexapole_experiments.whole_box_raster             # the table of docs/inverse-model.md (about 1 min)
    python -m hexapole_experiments.whole_box_raster --steps 4000 --seed 3

The same raster through the lock-step graph: hexapole_bringup.whole_box_graph_raster.
"""

from __future__ import annotations

import argparse

import numpy as np

from hexapole_control.actuator_geometry import ROTATION_ACTUATION_TO_MEASUREMENT
from hexapole_control.bead import BeadProperties
from hexapole_control.closed_loop_theory import LoopModel, loop_statistics, measurement_frame_statistics
from hexapole_control.exact_inverse_force_model import ExactInverseForceModel
from hexapole_control.inverse_force_model import InverseForceModel
from hexapole_control.inverse_model_error import box_grid_m, steady_offset_m
from hexapole_control.servo import VisualServo
from hexapole_sim.closed_loop import run_offline_loop
from hexapole_sim.plant import BeadPlant, PlantConfig

BEAD = BeadProperties()
NOISE_M = PlantConfig().measurement_noise_m
SAMPLE_TIME_S = PlantConfig().sample_time_s
GAIN_N_PER_M = BEAD.drag_n_s_per_m / (3 * SAMPLE_TIME_S)
GRID_M = box_grid_m(points=(5, 5, 3))
SETTLE_STEPS = 100
OBSERVER_TIME_CONSTANT_S = 0.2


def raster_deviation_m(inverse, n_steps: int, seed: int, buoyancy: bool = False, observer_time_constant_s: float = 0.0) -> np.ndarray:
    """Measured minus set position (ticks after settling, points, 3), metres; every point one bead."""
    settle = SETTLE_STEPS + (int(10 * observer_time_constant_s / SAMPLE_TIME_S) if observer_time_constant_s else 0)
    plant = BeadPlant(PlantConfig(buoyancy=buoyancy), BEAD, batch=len(GRID_M), seed=seed, initial_position_m=GRID_M)
    servo = VisualServo("minimum_variance", GAIN_N_PER_M, inverse, observer_time_constant_s=observer_time_constant_s,
                        drag_n_s_per_m=BEAD.drag_n_s_per_m, sample_time_s=SAMPLE_TIME_S)
    record = run_offline_loop(plant, servo, settle + n_steps, inverse.max_current_a, setpoint=GRID_M)
    if record.saturated[settle:].any() or record.clamped[settle:].any():
        raise RuntimeError("a raster point saturated the actuator: the trap is not a linear loop there")
    return record.measured_m[settle:] - GRID_M


def expected(inverse, n_samples: int, observer_time_constant_s: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact std per measurement axis (3,), the relative standard error of one point's std and the
    standard error (m) of one point's mean over n_samples (axis-mean models, per-axis noise)."""
    base = LoopModel("minimum_variance", GAIN_N_PER_M, BEAD.drag_n_s_per_m, BEAD.diffusion_m2_per_s,
                     observer_time_constant_s=observer_time_constant_s)
    cov, _ = measurement_frame_statistics(base, inverse.anti_spring_n_per_m(), NOISE_M, ROTATION_ACTUATION_TO_MEASUREMENT)
    per_axis = [loop_statistics(LoopModel(**{**base.__dict__, "measurement_noise_m": n})) for n in NOISE_M]
    return (np.sqrt(np.diag(cov)), np.array([s.std_standard_error(n_samples) / s.measured_std_m for s in per_axis]),
            np.array([s.mean_standard_error(n_samples) for s in per_axis]))


def predicted_offsets_m(inverse) -> np.ndarray:
    """Steady offset (points, 3) the plain law leaves at each grid point under this inverse model (no buoyancy)."""
    return np.array([steady_offset_m(inverse, p, GAIN_N_PER_M) for p in GRID_M])


def table_markdown(n_steps: int = 2000, seed: int = 81) -> str:
    rows = ["| inverse model | disturbance observer | buoyancy | largest mean offset (nm) | predicted (nm) | SE of one point's mean (nm) "
            "| largest deviation from the prediction (SE) | std over the points, z_m (nm) | theory z_m (nm) |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, inverse in (("eq. 9", InverseForceModel()), ("exact", ExactInverseForceModel())):
        for tau, buoyancy in ((0.0, False), (0.0, True), (OBSERVER_TIME_CONSTANT_S, True)):
            deviation = raster_deviation_m(inverse, n_steps, seed, buoyancy, tau)
            std_expected, _, mean_se = expected(inverse, n_steps, tau)
            mean = deviation.mean(axis=0)
            predicted = predicted_offsets_m(inverse) if tau == 0.0 else np.zeros_like(GRID_M)
            if buoyancy and tau == 0.0:
                predicted = predicted + np.array([0.0, 0.0, -BEAD.buoyant_weight_n / GAIN_N_PER_M])  # plus f / K along -z_m
            std_z = deviation.std(axis=0)[:, 2]
            rows.append(f"| {name} | {'tau = %g s' % tau if tau else 'off'} | {'on' if buoyancy else 'off'} | "
                        f"{np.linalg.norm(mean, axis=1).max() * 1e9:.1f} | {np.linalg.norm(predicted, axis=1).max() * 1e9:.1f} | "
                        f"{mean_se.max() * 1e9:.2f} | {np.max(np.abs(mean - predicted) / mean_se):.1f} | "
                        f"{std_z.min() * 1e9:.1f} - {std_z.max() * 1e9:.1f} | {std_expected[2] * 1e9:.1f} |")
    return "\n".join(rows)


def beyond_the_paper_markdown(n_steps: int = 2000, seed: int = 81) -> str:
    """The report section 'beyond the paper' (scripts/reproduce-paper --beyond-paper)."""
    return "\n".join([
        "## Beyond the paper: the whole workspace, and disturbances rejected",
        "",
        f"Offline loop (hexapole_sim.closed_loop, not through the graph), one bead per point of a 5 x 5 x 3 raster across "
        f"+-50 um lateral and +-9 um axial, minimum variance at gamma / (3 t_s), {n_steps} ticks per point, seed {seed}. "
        "'predicted': the steady offset of eq. 9's uncancelled bias force (inverse_model_error.steady_offset_m) plus "
        "the buoyant weight's f / K along -z_m where buoyancy is on; zero with the exact inverse and with the disturbance "
        "observer. Details: docs/inverse-model.md, docs/theory.md.",
        "",
        table_markdown(n_steps, seed),
    ])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hexapole_experiments.whole_box_raster", description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=2000, help="ticks per point after settling (default 2000: 10 s)")
    parser.add_argument("--seed", type=int, default=81, help="plant seed (default 81)")
    args = parser.parse_args(argv)
    print(table_markdown(args.steps, args.seed))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
