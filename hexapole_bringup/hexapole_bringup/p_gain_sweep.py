"""Figs. 7 and 8: the proportional-gain sweep, PSDs against eq. (15), std against gain, where the trap is lost.

One graph run: P control at the paper's eight gains in turn (live parameter
changes), then gains beyond the stability bound (allow_unstable_gain) until
the trap is lost. Per gain: std per axis against the exact theory
(exposure averaging, delay, noise, anti-spring; loop_theory), the PSD with
eq. (15) and the exact discrete model, the force gain k_Ihat calibrated from
the discrete fit. The optimal gain: the minimum of a quadratic fitted to the
measured std near the bottom, against the minimum of the discrete theory.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import optimize

from hexapole_control.stability import stability_bound_n_per_m
from hexapole_bringup.graph import CONTROLLER
from hexapole_sim.loop_theory import expected_loop, expected_loops

from hexapole_bringup.experiment import Result, Row, node_params, within
from hexapole_experiments.figures import pyplot, save, std_against_gain
from hexapole_experiments.force_calibration import calibrate
from hexapole_bringup.graph_session import Action, Plan
from hexapole_experiments.psd import blocked_psd
from hexapole_experiments.psd_fit import continuous_spectrum_m2_per_hz
from hexapole_experiments.segments import by_gain, steady_segments
from hexapole_sim import simulator_parameters

NAME = "p_gain_sweep"
TITLE = "Figs. 7-8: proportional-gain sweep"
PAPER_GAINS_N_PER_M = tuple(g * 1e-6 for g in (0.32, 0.64, 0.96, 1.28, 1.44, 1.68, 1.92, 2.16))
PAPER_STD_NM = "curve, minimum 78 nm at 1.68 uN/m"
BEYOND_BOUND_N_PER_M = tuple(g * 1e-6 for g in (2.8, 3.2, 3.6, 4.0))
SETTLE_S = 0.5
PSD_BLOCK = 256  # samples per block of the PSDs (Fig. 7) and of the force-gain fit
LOST_FACTOR = 3.0  # trap lost: std above LOST_FACTOR x the theory's minimum, or saturated more than 5 % of the time


def plans(quick: bool) -> list[Plan]:
    gains = PAPER_GAINS_N_PER_M[::2] if quick else PAPER_GAINS_N_PER_M
    dwell = 5.0 if quick else 60.0
    beyond = BEYOND_BOUND_N_PER_M[1::2] if quick else BEYOND_BOUND_N_PER_M
    beyond_dwell = 2.0 if quick else 4.0
    actions, t = [], 0.0
    for gain in gains[1:]:
        t += dwell
        actions.append(Action(t, {"proportional_gain_n_per_m": gain}))
    t += dwell
    actions.append(Action(t - 1e-3, {"allow_unstable_gain": True}))
    for gain in beyond:
        actions.append(Action(t, {"proportional_gain_n_per_m": gain}))
        t += beyond_dwell
    overrides = {CONTROLLER: {"mode": "proportional", "proportional_gain_n_per_m": gains[0]}}
    return [Plan(NAME, t, actions, overrides)]


def quadratic_minimum(gains: np.ndarray, std: np.ndarray, se: np.ndarray) -> tuple[float, float]:
    """Minimum (gain, its SE) of a weighted quadratic through the points around the lowest one."""
    order = np.argsort(gains)
    gains, std, se = gains[order], std[order], se[order]
    i = int(np.argmin(std))
    lo, hi = max(0, i - 2), min(len(gains), i + 3)
    if hi - lo < 3:
        return float("nan"), float("nan")
    g, s, w = gains[lo:hi] * 1e6, std[lo:hi], se[lo:hi]
    coef, cov = np.polyfit(g, s, 2, w=1 / w, cov="unscaled") if hi - lo > 3 else (np.polyfit(g, s, 2, w=1 / w), None)
    a, b = coef[0], coef[1]
    if a <= 0:
        return float("nan"), float("nan")
    g0 = -b / (2 * a)
    if cov is None:
        return g0 * 1e-6, float("nan")
    grad = np.array([b / (2 * a * a), -1 / (2 * a), 0.0])
    return g0 * 1e-6, float(np.sqrt(grad @ cov @ grad)) * 1e-6


def analyse(runs, out: Path) -> Result:
    run = runs[0]
    p_sim, p_ctrl = node_params(run)
    segs = steady_segments(run, SETTLE_S)
    result = Result()
    gains = sorted({s.gain_n_per_m for s in segs if s.mode == "proportional"})
    theory_min = min(e.measured_std_m.mean() for e in expected_loops(p_sim, p_ctrl, "proportional", PAPER_GAINS_N_PER_M))
    table, psds, lost_at = [], [], None
    for gain in gains:
        seg = by_gain(segs, "proportional", gain)
        n = len(seg.time_s)
        std = seg.deviation_m.std(axis=0)
        saturated = float(seg.saturated.mean())
        stable = gain < 0.98 * loop_bound(p_sim, p_ctrl)
        lost = std.mean() > LOST_FACTOR * theory_min or saturated > 0.05
        if stable and not lost:  # a lost trap's std is not the stationary loop's (through images: a lost bead's frames are LOST)
            expect = expected_loop(p_sim, p_ctrl, "proportional", gain)
            se = expect.std_standard_error_m(n)
            cal = calibrate(seg.deviation_m, gain, p_sim, p_ctrl) if n >= 4 * PSD_BLOCK else None
            table.append((gain, n, std, expect.measured_std_m, se, saturated, cal))
            if n >= PSD_BLOCK:
                psds.append((gain, seg.deviation_m[:, 0], cal))
        if lost_at is None and lost:
            lost_at = gain
        result.notes.append(f"K_p = {gain * 1e6:.2f} uN/m: {n} frames, std {', '.join(f'{v * 1e9:.1f}' for v in std)} nm, "
                            f"saturated {saturated:.1%}")
    result.values.update(lost_at_n_per_m=lost_at, table=table)
    for gain, n, std, theory, se, saturated, cal in table:
        ok = all(within(m, t, max(0.05 * t, 4 * se)) for m, t in zip(std, theory))
        result.rows.append(Row(f"P std at {gain * 1e6:.2f} uN/m (x, y, z; {n} frames)", "" if gain not in PAPER_GAINS_N_PER_M else "Fig. 8",
                               ", ".join(f"{v * 1e9:.1f}" for v in theory) + " nm",
                               ", ".join(f"{v * 1e9:.1f}" for v in std) + " nm",
                               f"5 % or 4 SE (SE {se * 1e9:.1f} nm)", ok))
    g = np.array([r[0] for r in table])
    s = np.array([r[2].mean() for r in table])
    e = np.array([r[4] for r in table]) / np.sqrt(3)
    g_opt, g_opt_se = quadratic_minimum(g, s, e) if len(g) >= 3 else (float("nan"), float("nan"))
    fine = np.linspace(0.3e-6, 0.98 * loop_bound(p_sim, p_ctrl), 120)
    curve = np.array([e.measured_std_m.mean() for e in expected_loops(p_sim, p_ctrl, "proportional", fine)])
    theory_opt = float(optimize.minimize_scalar(lambda x: expected_loop(p_sim, p_ctrl, "proportional", x * 1e-6).measured_std_m.mean(),
                                                bounds=(0.8, 2.5), method="bounded").x) * 1e-6
    result.values.update(optimal_gain_n_per_m=g_opt, optimal_gain_se_n_per_m=g_opt_se, theory_optimal_gain_n_per_m=theory_opt)
    result.rows.append(Row("optimal P gain", "1.68 uN/m", f"{theory_opt * 1e6:.2f} uN/m (discrete, exposure-averaged)",
                           f"{g_opt * 1e6:.2f} +- {g_opt_se * 1e6:.2f} uN/m", "10 %", within(g_opt, theory_opt, 0.10 * theory_opt)))
    bound = loop_bound(p_sim, p_ctrl)
    result.rows.append(Row("trap lost above", "about 2.2 uN/m", f"{bound * 1e6:.2f} uN/m (stability bound)",
                           f"{lost_at * 1e6:.2f} uN/m" if lost_at else "not lost in the sweep", "first gain beyond the bound",
                           lost_at is not None and lost_at >= 0.98 * bound and all(r[0] < lost_at for r in table)))
    cal_rows = [(r[0], r[6]) for r in table if r[6] is not None]
    if cal_rows:
        truth = float(p_ctrl["force_gain_n"])
        k = np.array([c.combined_n for _, c in cal_rows])
        ks = np.array([c.combined_se_n for _, c in cal_rows])
        kc = np.array([c.continuous_force_gain_n.mean() for _, c in cal_rows])
        w = 1 / ks**2
        k_all, k_se = float(np.sum(w * k) / np.sum(w)), float(1 / np.sqrt(np.sum(w)))
        result.values.update(force_gain_n=k_all, force_gain_se_n=k_se, continuous_force_gain_n=kc.tolist())
        result.rows.append(Row("force gain k_Ihat at 1.2 A from the PSD fits (all gains)", "0.53 pN", f"{truth * 1e12:.3f} pN (simulator truth)",
                               f"{k_all * 1e12:.4f} +- {k_se * 1e12:.4f} pN (eq. 15 fits: {', '.join(f'{v * 1e12:.3f}' for v in kc)} pN)",
                               "3 % and covered by 3 SE", within(k_all, truth, 0.03 * truth) and within(k_all, truth, 3 * k_se)))
    result.figures += _figures(out, psds, table, fine, curve, g_opt, theory_opt, p_sim)
    return result


def loop_bound(p_sim: dict, p_ctrl: dict, law: str = "proportional") -> float:
    """Stability bound of the exposure-averaged discrete loop, N/m."""
    return stability_bound_n_per_m(law, int(p_sim["measurement_delay_steps"]), p_sim["sample_time_s"], p_ctrl["drag_n_s_per_m"], p_sim["exposure_time_s"])


def _figures(out: Path, psds, table, fine, curve, g_opt, theory_opt, p_sim) -> list[Path]:

    plt = pyplot()
    plant = simulator_parameters.make_plant(p_sim)
    fig7 = out / "fig07_p_gain_psd.png"
    fig, ax = plt.subplots(figsize=(7, 5))
    for i, (gain, x, cal) in enumerate(psds):
        psd = blocked_psd(x, p_sim["sample_time_s"], PSD_BLOCK, bins_per_decade=20)
        colour = plt.cm.viridis(i / max(1, len(psds) - 1))
        ax.loglog(psd.frequency_hz, psd.psd_m2_per_hz, ".", color=colour, markersize=3)
        f = psd.frequency_hz
        ax.loglog(f, continuous_spectrum_m2_per_hz(f, gain, plant.drag, plant.bead.diffusion_m2_per_s, 2.5 * p_sim['sample_time_s']), "--", color=colour, linewidth=0.8)
        if cal is not None:
            ax.loglog(cal.discrete[0].frequency_hz, cal.discrete[0].model_m2_per_hz, "-", color=colour, linewidth=1.2,
                      label=f"{gain * 1e6:.2f} uN/m")
    ax.set(xlabel="frequency (Hz)", ylabel="PSD of x (m$^2$/Hz)", title="Fig. 7: dots measured, solid exact discrete model, dashed eq. (15)")
    save(fig, fig7)
    fig8 = std_against_gain(out / "fig08_p_gain_std.png", table, fine, curve, theory_opt, g_opt, "K_p (uN/m)",
                            "Fig. 8: Brownian std against the proportional gain")
    return [fig7, fig8]
