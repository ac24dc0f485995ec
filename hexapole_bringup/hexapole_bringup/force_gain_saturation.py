"""Fig. 9: the force gain k_Ihat calibrated at increasing I_max, against the ideal parabola; the saturation knee.

One graph run per I_max: the controller's model assumes the ideal gain
k_I I_max^2 (and the output's current limit is I_max); P control at a fixed
K_p; the PSD calibration (force_calibration) measures the true gain. Beyond
the knee the actuator gives less than the model, and the calibrated k_Ihat
falls below the parabola. The knee is located by a weighted fit of
k = k_I I^2 r(I), r = 1 below I_k and ((I_k + s (I - I_k)) / I)^2 beyond
(flux growing with a reduced slope s past the knee), free I_k, s and k_I.
Below 0.8 A the P gain is lowered with the force gain ((I / 0.8 A)^2), so
that the Brownian force never meets the small capacity there: a clipped
force would read as a lower gain (measured: -6 % at 0.4 A with 1.68 uN/m).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import optimize

from hexapole_bringup.graph import COIL_OUTPUT, CONTROLLER

from hexapole_bringup.experiment import Result, Row, node_params, within
from hexapole_experiments.force_calibration import calibrate
from hexapole_experiments.figures import pyplot, save
from hexapole_bringup.graph_session import Plan
from hexapole_bringup.p_gain_sweep import SETTLE_S
from hexapole_experiments.segments import steady_segments
from hexapole_sim.actuator_truth import ActuatorTruth

NAME = "force_gain_saturation"
TITLE = "Fig. 9: force gain against I_max, saturation knee"
CURRENTS_A = (0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 1.5, 1.6, 1.8, 2.0)
REFERENCE_A, REFERENCE_GAIN_N = 1.2, 0.53e-12  # the paper's calibration (Sec. IV-C)
GAIN_N_PER_M = 1.68e-6
FULL_GAIN_FROM_A = 0.8  # below this I_max the gain scales with the force gain, (I / 0.8)^2: the force stays far inside the capacity


def gain_for(current_a: float) -> float:
    """P gain at this I_max: 1.68 uN/m, lower at small I_max where the capacity (2.1 pN (I / 1.2 A)^2) would clip the Brownian force."""
    return GAIN_N_PER_M * min(1.0, (current_a / FULL_GAIN_FROM_A) ** 2)


def ideal_gain_n(current_a):
    return REFERENCE_GAIN_N * (np.asarray(current_a, dtype=float) / REFERENCE_A) ** 2


def knee_model(current_a, k_i, knee_a, slope):
    i = np.asarray(current_a, dtype=float)
    ratio = np.where(i > knee_a, ((knee_a + slope * (i - knee_a)) / i) ** 2, 1.0)
    return k_i * i**2 * ratio


def plans(quick: bool) -> list[Plan]:
    currents = (1.2, 1.8) if quick else CURRENTS_A
    dwell = 6.0 if quick else 40.0
    return [Plan(f"{NAME}_{i:.2f}A", dwell, [], {
        CONTROLLER: {"mode": "proportional", "proportional_gain_n_per_m": gain_for(i), "max_current_a": i,
                     "force_gain_n": float(ideal_gain_n(i))},
        COIL_OUTPUT: {"current_limit_a": i, "amplifier_rating_a": max(i, 1.2)},
    }) for i in currents]


def analyse(runs, out: Path) -> Result:
    result = Result()
    rows = []
    for run in runs:
        p_sim, p_ctrl = node_params(run)
        seg = max(steady_segments(run, SETTLE_S), key=lambda s: len(s.time_s))
        cal = calibrate(seg.deviation_m, seg.gain_n_per_m, p_sim, p_ctrl)
        rows.append((float(p_ctrl["max_current_a"]), cal.combined_n, cal.combined_se_n, cal.force_gain_n, cal.force_gain_se_n, p_sim))
        result.notes.append(f"I_max = {p_ctrl['max_current_a']:.2f} A: K_p = {seg.gain_n_per_m * 1e6:.3f} uN/m, {len(seg.time_s)} frames, "
                            f"force scaled to capacity in {seg.saturated.mean():.2%} of the ticks")
    rows.sort()
    current = np.array([r[0] for r in rows])
    k = np.array([r[1] for r in rows])
    se = np.array([r[2] for r in rows])
    truth = np.array([_truth_gain(r[5], r[0]) for r in rows])
    result.values.update(current_a=current, force_gain_n=k, force_gain_se_n=se, truth_n=truth)
    for i, ki, si, kt in zip(current, k, se, truth):
        result.rows.append(Row(f"k_Ihat at I_max = {i:.2f} A", "0.53 pN" if abs(i - REFERENCE_A) < 1e-9 else "",
                               f"{kt * 1e12:.4f} pN (truth; parabola {ideal_gain_n(i) * 1e12:.4f})",
                               f"{ki * 1e12:.4f} +- {si * 1e12:.4f} pN", f"3 % or 4 SE ({4 * si / kt:.1%})",
                               within(ki, kt, max(0.03 * kt, 4 * si))))  # 3 % where the sample size makes it meaningful
    knee = (float("nan"), float("nan"))
    if len(current) >= 6 and np.any(current > 1.55):
        popt, pcov = optimize.curve_fit(knee_model, current, k, p0=(REFERENCE_GAIN_N / REFERENCE_A**2, 1.4, 0.5), sigma=se,
                                        absolute_sigma=True, bounds=([0, 0.5, 0.0], [np.inf, 2.5, 1.0]))
        knee = (float(popt[1]), float(np.sqrt(pcov[1, 1])))
        result.values.update(knee_a=knee[0], knee_se_a=knee[1], knee_fit=popt.tolist())
        result.rows.append(Row("saturation knee", "1.5 A", "1.5 A (simulator truth)", f"{knee[0]:.3f} +- {knee[1]:.3f} A", "+- 0.1 A",
                               within(knee[0], 1.5, 0.1)))
    else:
        below = current <= 1.5
        result.rows.append(Row("gain beyond the knee below the parabola", "yes, beyond 1.5 A", "yes",
                               ", ".join(f"{i:.1f} A: {ki / ideal_gain_n(i):.3f}" for i, ki in zip(current, k)),
                               "ratio < 1 by 4 SE beyond, = 1 within 4 SE below",
                               bool(np.all(np.abs(k[below] - ideal_gain_n(current[below])) < 4 * se[below])
                                    and np.all(ideal_gain_n(current[~below]) - k[~below] > 4 * se[~below]))))
    result.figures.append(_figure(out, current, k, se, knee))
    return result


def _truth_gain(p_sim: dict, current_a: float) -> float:
    """The simulator's true calibrated gain at I_max (its yoke model, summed current 3 I_max under the default bias)."""

    truth = ActuatorTruth(p_sim["force_gain_n"], p_sim["reference_current_a"], p_sim["saturation_knee_a"], p_sim["saturation_slope"])
    currents = np.array([1, 1, 1, 1, -1, -1]) * current_a / 2  # bias (1, 1, -1): every coil at I_max / 2, S = 3 I_max
    return float(truth.force_gain_n * (current_a / truth.reference_current_a) ** 2
                 * (truth.pole_flux_a(currents)[0] / currents[0]) ** 2)


def _figure(out: Path, current, k, se, knee) -> Path:
    plt = pyplot()
    path = out / "fig09_force_gain_saturation.png"
    fine = np.linspace(0, max(2.1, current.max() * 1.05), 200)
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    ax.plot(fine, ideal_gain_n(fine) * 1e12, "k--", label="ideal parabola k_I I_max$^2$")
    ax.errorbar(current, k * 1e12, yerr=se * 1e12, fmt="o", capsize=3, label="calibrated (PSD fit)")
    if np.isfinite(knee[0]):
        ax.axvline(knee[0], color="C3", linestyle=":", label=f"knee {knee[0]:.2f} +- {knee[1]:.2f} A")
    ax.set(xlabel="I_max (A)", ylabel="k_Ihat (pN)", title="Fig. 9: force gain against the current limit")
    return save(fig, path, legend_size=8)
