"""Print the theory numbers of docs/theory.md: `python -m hexapole_control.theory_report`."""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar

from .actuator_geometry import ROTATION_ACTUATION_TO_MEASUREMENT
from .bead import BeadProperties
from .closed_loop_theory import (
    HOLD, ZERO, LoopModel, loop_statistics, mean_square_spectral_radius, measurement_frame_random_delay_statistics, measurement_frame_statistics,
    output_fault_probabilities,
)
from .inverse_force_model import InverseForceModel
from .stability import MINIMUM_VARIANCE, PROPORTIONAL, stability_bound_n_per_m

FIG8_GAINS_N_PER_M = (0.32e-6, 0.64e-6, 0.96e-6, 1.28e-6, 1.44e-6, 1.68e-6, 1.92e-6, 2.16e-6)
NOISE_M = (3e-9, 3e-9, 8e-9)


def report(bead: BeadProperties = BeadProperties(), inverse: InverseForceModel = InverseForceModel()) -> str:
    g, d = bead.drag_n_s_per_m, bead.diffusion_m2_per_s

    def point(law, gain):
        return loop_statistics(LoopModel(law, gain, g, d, exposure_time_s=0.0)).measured_std_m

    def simulated(law, gain):
        cov, cov_true = measurement_frame_statistics(LoopModel(law, gain, g, d), inverse.anti_spring_n_per_m(), NOISE_M, ROTATION_ACTUATION_TO_MEASUREMENT)
        return np.sqrt(np.diag(cov)), np.sqrt(np.diag(cov_true))

    lines = ["| K_p (uN/m) | point-sampled theory (nm) | simulator, measured x_m, y_m, z_m (nm) | simulator, true x_m (nm) |", "| --- | --- | --- | --- |"]
    for k in FIG8_GAINS_N_PER_M:
        measured, true = simulated(PROPORTIONAL, k)
        lines.append(f"| {k * 1e6:.2f} | {point(PROPORTIONAL, k) * 1e9:.1f} | {', '.join(f'{v * 1e9:.1f}' for v in measured)} | {true[0] * 1e9:.1f} |")
    lines.append("")
    for law, low, high in ((PROPORTIONAL, 0.8e-6, 3.0e-6), (MINIMUM_VARIANCE, 1.0e-6, 3.2e-6)):
        best_point = minimize_scalar(lambda k: point(law, k * 1e-6), bounds=(low * 1e6, high * 1e6), method="bounded")
        best_sim = minimize_scalar(lambda k: simulated(law, k * 1e-6)[0][0], bounds=(low * 1e6, high * 1e6), method="bounded")
        lines.append(f"- {law} optimum: point-sampled {best_point.x:.3f} uN/m ({best_point.fun * 1e9:.1f} nm); "
                     f"simulator, x_m {best_sim.x:.3f} uN/m ({best_sim.fun * 1e9:.1f} nm)")
    mv = g / (3 * 0.005)
    measured, true = simulated(MINIMUM_VARIANCE, mv)
    lines.append(f"- minimum variance at gamma/(3 t_s) = {mv * 1e6:.3f} uN/m: point-sampled {point(MINIMUM_VARIANCE, mv) * 1e9:.1f} nm; "
                 f"simulator measured {', '.join(f'{v * 1e9:.1f}' for v in measured)} nm, true {', '.join(f'{v * 1e9:.1f}' for v in true)} nm")
    for law in (PROPORTIONAL, MINIMUM_VARIANCE):
        lines.append(f"- {law} stability bound: point-sampled {stability_bound_n_per_m(law, 2, 0.005, g) * 1e6:.3f} uN/m; "
                     f"with exposure averaging {stability_bound_n_per_m(law, 2, 0.005, g, 0.005) * 1e6:.3f} uN/m")
    lines.append(f"- buoyant weight {bead.buoyant_weight_n * 1e12:.4f} pN; steady z offset under the optimal minimum-variance gain {-bead.buoyant_weight_n / mv * 1e9:.1f} nm")
    return "\n".join(lines)


DELAY_CASES = (("d = 2", {2: 1.0}), ("d = 3", {3: 1.0}), ("d = 4", {4: 1.0}), ("mix 2 / 3 / 4 w.p. 0.9 / 0.08 / 0.02", {2: 0.9, 3: 0.08, 4: 0.02}),
               ("mix 2 / 3 w.p. 0.5 / 0.5", {2: 0.5, 3: 0.5}))
COLUMNS = "| mean-square spectral radius | measured std x_m, y_m, z_m (nm) | true std x_m, y_m, z_m (nm) |"


def _jump_linear_cells(bead: BeadProperties, inverse: InverseForceModel, modes: dict, law: str, history: str = "applied") -> str:
    """The radius and the stds of the minimum-variance law at gamma / (3 t_s) for these i.i.d. modes (delays, or
    (delay, output mode) pairs), the simulator's full model: the last three cells of a table row."""
    g, d = bead.drag_n_s_per_m, bead.diffusion_m2_per_s
    model = LoopModel(MINIMUM_VARIANCE, g / (3 * 0.005), g, d)
    axis_mean = LoopModel(**{**model.__dict__, "anti_spring_n_per_m": float(np.mean(inverse.anti_spring_n_per_m()))})
    radius = mean_square_spectral_radius(axis_mean, modes, law, law_history=history)
    try:
        cov, cov_true = measurement_frame_random_delay_statistics(model, inverse.anti_spring_n_per_m(), NOISE_M, ROTATION_ACTUATION_TO_MEASUREMENT,
                                                                  modes, law, law_history=history)
        measured = ", ".join(f"{v * 1e9:.1f}" for v in np.sqrt(np.diag(cov)))
        true = ", ".join(f"{v * 1e9:.1f}" for v in np.sqrt(np.diag(cov_true)))
    except ValueError:
        measured = true = "unstable (no stationary std)"
    return f"{radius:.3f} | {measured} | {true} |"


def delay_report(bead: BeadProperties = BeadProperties(), inverse: InverseForceModel = InverseForceModel()) -> str:
    """The minimum-variance law at gamma / (3 t_s) under constant and random (i.i.d.) delays: the paper's (fixed d = 2)
    and the delay-aware (measured); jump-linear theory of closed_loop_theory, the simulator's full model."""
    lines = ["| delays (ticks from exposure to action) | law " + COLUMNS, "| --- | --- | --- | --- | --- |"]
    for name, mix in DELAY_CASES:
        for law, label in (("fixed", "paper (fixed d = 2)"), ("measured", "delay-aware")):
            lines.append(f"| {name} | {label} | {_jump_linear_cells(bead, inverse, mix, law)}")
    return "\n".join(lines)


FAULT_CASES = (("none", {}), ("zero w.p. 0.05", {ZERO: 0.05}), ("zero w.p. 0.2", {ZERO: 0.2}), ("zero w.p. 0.5", {ZERO: 0.5}),
               ("held w.p. 0.05", {HOLD: 0.05}), ("held w.p. 0.1", {HOLD: 0.1}), ("held w.p. 0.2", {HOLD: 0.2}), ("held w.p. 0.3", {HOLD: 0.3}))


def output_fault_report(bead: BeadProperties = BeadProperties(), inverse: InverseForceModel = InverseForceModel()) -> str:
    """The delay-aware law at gamma / (3 t_s), d = 2, when the coil output replaces commands i.i.d. by zero current or by
    the currents of the tick before: its history holding what was applied (law_history 'applied') or its commands."""
    lines = ["| output replaces a command by | law history " + COLUMNS, "| --- | --- | --- | --- | --- |"]
    for name, faults in FAULT_CASES:
        for history in ("applied", "commanded"):
            lines.append(f"| {name} | {history} | {_jump_linear_cells(bead, inverse, output_fault_probabilities(faults, 2), 'measured', history)}")
    return "\n".join(lines)


if __name__ == "__main__":
    print(report())
    print()
    print(delay_report())
    print()
    print(output_fault_report())
