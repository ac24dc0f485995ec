"""Fig. 10: the minimum-variance law with a detuned gain K: std against K, the optimum against gamma / (3 t_s).

One graph run through the gains (live parameter changes). The design value
gamma / ((d + 1) t_s) minimises the point-sampled model's variance; with
exposure averaging the exact optimum moves up (the paper measured about
1.9 uN/m against 1.76), which this experiment measures.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import optimize

from hexapole_bringup.graph import CONTROLLER
from hexapole_sim.loop_theory import expected_loop, expected_loops

from hexapole_bringup.experiment import Result, Row, node_params, within
from hexapole_experiments.figures import std_against_gain
from hexapole_bringup.graph_session import Action, Plan
from hexapole_bringup.p_gain_sweep import SETTLE_S, quadratic_minimum
from hexapole_experiments.segments import by_gain, steady_segments

NAME = "mv_gain_sweep"
TITLE = "Fig. 10: minimum-variance detuned-gain sweep"
GAINS_N_PER_M = tuple(g * 1e-6 for g in (1.0, 1.3, 1.5, 1.76, 1.9, 2.08, 2.3, 2.6, 3.0))
MODE = "minimum_variance"


def plans(quick: bool) -> list[Plan]:
    gains = (1.0e-6, 1.76e-6, 2.6e-6) if quick else GAINS_N_PER_M
    dwell = 4.0 if quick else 40.0
    actions = [Action(i * dwell, {"minimum_variance_gain_n_per_m": g}) for i, g in enumerate(gains) if i]
    return [Plan(NAME, dwell * len(gains), actions, {CONTROLLER: {"mode": MODE, "minimum_variance_gain_n_per_m": gains[0]}})]


def analyse(runs, out: Path) -> Result:
    run = runs[0]
    p_sim, p_ctrl = node_params(run)
    segs = steady_segments(run, SETTLE_S)
    result = Result()
    design = p_ctrl["drag_n_s_per_m"] / ((int(p_ctrl["delay_steps"]) + 1) * p_sim["sample_time_s"])
    table = []
    for gain in sorted({s.gain_n_per_m for s in segs if s.mode == MODE}):
        seg = by_gain(segs, MODE, gain)
        expect = expected_loop(p_sim, p_ctrl, MODE, gain)
        n = len(seg.time_s)
        std, se = seg.deviation_m.std(axis=0), expect.std_standard_error_m(n)
        table.append((gain, n, std, expect.measured_std_m, se))
        result.rows.append(Row(f"MV std at K = {gain * 1e6:.2f} uN/m (x, y, z; {n} frames)",
                               "63 nm" if abs(gain - design) < 1e-9 else "", ", ".join(f"{v * 1e9:.1f}" for v in expect.measured_std_m) + " nm",
                               ", ".join(f"{v * 1e9:.1f}" for v in std) + " nm", f"5 % or 4 SE (SE {se * 1e9:.1f} nm)",
                               all(within(m, t, max(0.05 * t, 4 * se)) for m, t in zip(std, expect.measured_std_m))))
    g = np.array([r[0] for r in table])
    s = np.array([r[2].mean() for r in table])
    e = np.array([r[4] for r in table]) / np.sqrt(3)
    g_opt, g_se = quadratic_minimum(g, s, e) if len(g) >= 4 else (float("nan"), float("nan"))
    theory_opt = float(optimize.minimize_scalar(lambda x: expected_loop(p_sim, p_ctrl, MODE, x * 1e-6).measured_std_m.mean(),
                                                bounds=(1.0, 3.5), method="bounded").x) * 1e-6
    result.values.update(table=table, optimal_gain_n_per_m=g_opt, theory_optimal_gain_n_per_m=theory_opt, design_gain_n_per_m=design)
    result.rows.append(Row("MV optimal gain", "about 1.9 uN/m", f"{theory_opt * 1e6:.2f} uN/m exact (gamma/(3 t_s) = {design * 1e6:.2f})",
                           f"{g_opt * 1e6:.2f} +- {g_se * 1e6:.2f} uN/m" if np.isfinite(g_opt) else "too few gains (quick mode)",
                           "10 % (the curve is flat: 62.0 to 62.2 nm from 1.9 to 2.3 uN/m)",
                           within(g_opt, theory_opt, 0.10 * theory_opt) if np.isfinite(g_opt) else None))
    result.figures.append(_figure(out, table, p_sim, p_ctrl, design, theory_opt, g_opt))
    return result


def _figure(out: Path, table, p_sim, p_ctrl, design, theory_opt, g_opt) -> Path:
    fine = np.linspace(0.8e-6, 3.4e-6, 100)
    curve = [e.measured_std_m.mean() for e in expected_loops(p_sim, p_ctrl, MODE, fine)]
    return std_against_gain(out / "fig10_mv_gain_std.png", table, fine, curve, theory_opt, g_opt, "K (uN/m)",
                            "Fig. 10: minimum-variance law, detuned gain", {"gamma/(3 t_s) =": design})
