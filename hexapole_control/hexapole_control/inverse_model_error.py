"""How far the inverse models are off away from the centre, and what a call costs.

`python -m hexapole_control.inverse_model_error` prints, side by side for
the centre-linearised model (eq. 9) and the exact inverse
(exact_inverse_force_model.py):

- on spheres of radius r (measurement frame), 1 pN desired forces in 50
  directions at 100 positions: median and largest relative error
  |F - F_d| / |F_d| of the six-pole force of the allocated currents (the
  exact model's domain widened to the sphere here);
- over the whole workspace box (+-50 um lateral, +-9 um axial, an 11 x 11 x 5
  grid, 1 pN in 50 directions): the largest error of each model;
- the time per single call, within capacity and beyond it: wall and CPU
  time, the medians of repeats of many calls, the two models taking turns,
  with the ratio against eq. 9 in the same run.

Feedback has to absorb eq. (9)'s error; the paper names a full-workspace
inverse model as future work.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from .actuator_geometry import to_actuation, to_measurement
from .exact_inverse_force_model import ExactInverseForceModel
from .force_model import force_n
from .inverse_force_model import InverseForceModel
from .setpoint_gate import DEFAULT_WORKSPACE_HALF_WIDTH_M
from scipy.optimize import root

SPHERE_RADII_M = (0.0, 1e-6, 2e-6, 5e-6, 10e-6, 20e-6, 50e-6, 100e-6)


def fibonacci_sphere(n: int) -> np.ndarray:
    """n nearly uniform unit vectors (n, 3), deterministic."""
    k = np.arange(n) + 0.5
    polar = np.arccos(1 - 2 * k / n)
    azimuth = np.pi * (1 + 5**0.5) * k
    return np.column_stack([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)])


def force_errors(positions_m: np.ndarray, model: InverseForceModel, force_n_magnitude: float = 1e-12, n_forces: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Relative errors (positions, forces) of the six-pole force of model's currents against the applied
    force, and whether each allocation fell back (Allocation.fallback != 0)."""
    forces = force_n_magnitude * fibonacci_sphere(n_forces)[None, :, :]
    positions, forces = np.broadcast_arrays(np.asarray(positions_m)[:, None, :], forces)
    allocation = model.allocate(forces, positions)
    achieved = to_measurement(force_n(to_actuation(positions), allocation.i_hat, model.force_gain_n, model.pole_distance_m))
    error = np.linalg.norm(achieved - allocation.applied_force_n, axis=-1) / np.linalg.norm(allocation.applied_force_n, axis=-1)
    return error, allocation.fallback != 0


def off_centre_force_error(radius_m: float, model: InverseForceModel, force_n_magnitude: float = 1e-12, n_positions: int = 100,
                           n_forces: int = 50) -> tuple[float, float, float]:
    """Median and largest relative force error |F - F_d| / |F_d| at distance radius_m from the centre, over
    the allocations that did not fall back, and the share that fell back (flagged, eq. 9 used)."""
    error, fell_back = force_errors(radius_m * fibonacci_sphere(n_positions), model, force_n_magnitude, n_forces)
    kept = error[~fell_back]
    return float(np.median(kept)), float(np.max(kept)), float(np.mean(fell_back))


def steady_offset_m(model: InverseForceModel, setpoint_m: np.ndarray, stiffness_n_per_m: float) -> np.ndarray:
    """Mean offset (3,) of the measured position from the setpoint, metres, that a law of static stiffness
    K (F = K e at rest, e.g. minimum variance) leaves when the forces go through `model` and the bead feels
    the six-pole model's force: the solution d of forward(allocate(-K d, x_d + d), x_d + d) = 0.
    Zero for the exact inverse; eq. (9) leaves the bias force it does not cancel (second order in x_d)."""

    setpoint_m = np.asarray(setpoint_m, dtype=float)

    def residual_pn(offset_nm):  # scaled: nanometres in, piconewtons out
        position = setpoint_m + 1e-9 * offset_nm
        allocation = model.allocate(-stiffness_n_per_m * 1e-9 * offset_nm, position)
        return 1e12 * to_measurement(force_n(to_actuation(position), allocation.i_hat, model.force_gain_n, model.pole_distance_m))

    if np.max(np.abs(residual_pn(np.zeros(3)))) < 1e-12:  # already at rest (the exact inverse)
        return np.zeros(3)
    solution = root(residual_pn, np.zeros(3), tol=1e-10)
    if np.max(np.abs(residual_pn(solution.x))) > 1e-9:  # 1e-21 N: rounding-level, whatever the solver's own verdict
        raise RuntimeError(f"no steady offset found at {setpoint_m} m: {solution.message}")
    return 1e-9 * solution.x


def box_grid_m(half_width_m=DEFAULT_WORKSPACE_HALF_WIDTH_M, points=(11, 11, 5)) -> np.ndarray:
    """Grid positions (n, 3) spanning the workspace box, edges included."""
    axes = [np.linspace(-h, h, n) for h, n in zip(half_width_m, points)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def sphere_models() -> tuple[InverseForceModel, ExactInverseForceModel]:
    """Eq. (9), and the exact inverse with its domain widened to the largest sphere of the table."""
    widest = (max(SPHERE_RADII_M),) * 3
    return InverseForceModel(), ExactInverseForceModel(workspace_half_width_m=widest)


def error_table_markdown(radii_m=SPHERE_RADII_M) -> str:
    """The sphere table of docs/inverse-model.md."""
    linear, exact = sphere_models()
    lines = ["| distance from centre (um) | eq. 9 median error (%) | eq. 9 largest error (%) | exact median error (%) | exact largest error (%) "
             "| exact not converged (%) |", "| --- | --- | --- | --- | --- | --- |"]
    for r in radii_m:
        lin_median, lin_worst, _ = off_centre_force_error(r, linear)
        ex_median, ex_worst, ex_fell_back = off_centre_force_error(r, exact)
        lines.append(f"| {r * 1e6:g} | {100 * lin_median:.3f} | {100 * lin_worst:.3f} | {100 * ex_median:.1e} | {100 * ex_worst:.1e} | {100 * ex_fell_back:.2f} |")
    return "\n".join(lines)


def box_worst_errors() -> tuple[float, float]:
    """Largest relative error over the whole box grid: (eq. 9, exact with its default domain)."""
    grid = box_grid_m()
    exact, fell_back = force_errors(grid, ExactInverseForceModel())
    if fell_back.any():  # inside the box the exact inverse must never fall back: report it as an error, not hide it
        return float(force_errors(grid, InverseForceModel())[0].max()), float("inf")
    return float(force_errors(grid, InverseForceModel())[0].max()), float(exact.max())


def time_per_call_s(models, force_n_value: np.ndarray, position_m: np.ndarray, calls: int = 2000, repeats: int = 5) -> list[tuple[float, float]]:
    """For each model, the medians over repeats of the mean wall time and the mean CPU time (this process) of
    one single-bead allocate() call, s.

    The models take turns within every repeat, so a change of the machine's load affects them alike; one call
    each beforehand loads what is compiled (the exact inverse's numba kernel) so that no repeat pays for it.
    On a busy machine the wall time includes the waits for a core; the CPU time is the call's own cost."""
    times = [[] for _ in models]
    for model in models:
        model.allocate(force_n_value, position_m)
    for _ in range(repeats):
        for model, record in zip(models, times):
            wall, cpu = time.perf_counter(), time.process_time()
            for _ in range(calls):
                model.allocate(force_n_value, position_m)
            record.append(((time.perf_counter() - wall) / calls, (time.process_time() - cpu) / calls))
    return [tuple(float(x) for x in np.median(np.array(record), axis=0)) for record in times]


TIMING_POSITION_M = np.array([40e-6, -30e-6, 8e-6])
TIMING_CASES = (("within capacity: 0.06 pN (a trapped bead's force)", np.array([0.05e-12, 0.02e-12, -0.03e-12])),
                ("within capacity: 1.5 pN (moving)", np.array([1.5e-12, 0.2e-12, -0.1e-12])),
                ("beyond capacity: 30 pN", np.array([30e-12, 0.0, 0.0])))


def timing_table_markdown(calls: int = 2000, repeats: int = 5) -> str:
    """Time per call of both models (medians of `repeats` x `calls`), within and beyond capacity, at a far point."""
    linear, exact = InverseForceModel(), ExactInverseForceModel()
    lines = ["| desired force at (40, -30, 8) um | eq. 9 (us per call) | exact (us per call) | ratio | eq. 9 CPU (us per call) | exact CPU (us per call) |",
             "| --- | --- | --- | --- | --- | --- |"]
    for label, force in TIMING_CASES:
        allocation = exact.allocate(force, TIMING_POSITION_M)
        if bool(allocation.saturated) != label.startswith("beyond") or allocation.fallback:
            raise RuntimeError(f"timing case {label!r} is not what it says (saturated {allocation.saturated}, fallback {allocation.fallback})")
        (wall_lin, cpu_lin), (wall_ex, cpu_ex) = time_per_call_s((linear, exact), force, TIMING_POSITION_M, calls, repeats)
        lines.append(f"| {label} | {wall_lin * 1e6:.0f} | {wall_ex * 1e6:.0f} | {wall_ex / wall_lin:.2f} | {cpu_lin * 1e6:.0f} | {cpu_ex * 1e6:.0f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hexapole_control.inverse_model_error", description=__doc__.split("\n\n")[0])
    parser.add_argument("--calls", type=int, default=2000, help="calls per timing repeat (default 2000)")
    parser.add_argument("--repeats", type=int, default=5, help="timing repeats, the median is reported (default 5)")
    parser.add_argument("--no-timing", action="store_true", help="only the error tables")
    args = parser.parse_args(argv)
    print(error_table_markdown())
    lin_worst, ex_worst = box_worst_errors()
    print(f"\nwhole box (+-50 um lateral, +-9 um axial, 11 x 11 x 5 grid, 1 pN in 50 directions): "
          f"largest error eq. 9 {100 * lin_worst:.3f} %, exact {100 * ex_worst:.2e} %")
    if not args.no_timing:
        print()
        print(timing_table_markdown(args.calls, args.repeats))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
