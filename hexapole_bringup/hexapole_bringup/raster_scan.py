"""Fig. 11: raster scan over a 5 x 5 x 3 grid (20 um lateral, 5 um axial steps), 10 s per point, last 5 s analysed.

The minimum-variance law holds the bead at every grid point; the moves are
shaped by the controller's reference rate limit (half the force capacity's
speed). The inverse model is linearised at the centre, so its force error
grows off-centre (docs/inverse-model.md), which the per-point std shows if
feedback does not absorb it. Judged: the spread (coefficient of variation)
of the per-point std, against 10 % or, when the sample is too short to
support that, what sampling alone gives at a 1e-3 false-alarm rate
(spread_limit).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.stats import chi2

from hexapole_control.trajectory import raster_grid
from hexapole_bringup.graph import CONTROLLER
from hexapole_sim.loop_theory import expected_loop

from hexapole_bringup.experiment import Result, Row, node_params, shaped_speed_m_per_s, within
from hexapole_experiments.figures import pyplot, save
from hexapole_bringup.graph_session import Action, Plan
from hexapole_experiments.segments import steady_segments

NAME = "raster_scan"
TITLE = "Fig. 11: raster scan, 5 x 5 x 3 grid"


def plans(quick: bool) -> list[Plan]:
    counts, dwell = ((2, 2, 2), 2.5) if quick else ((5, 5, 3), 10.0)
    points = raster_grid(counts, (20e-6, 20e-6, 5e-6))
    speed = shaped_speed_m_per_s()
    actions = [Action(i * dwell, {"setpoint_max_speed_m_per_s": speed} if i == 0 else {}, tuple(p)) for i, p in enumerate(points)]
    return [Plan(NAME, dwell * len(points), actions, {CONTROLLER: {"mode": "minimum_variance"}})]


def analyse(runs, out: Path) -> Result:
    run = runs[0]
    p_sim, p_ctrl = node_params(run)
    plan = run.run.get("plan", {})
    points = [tuple(a["setpoint_m"]) for a in plan.get("actions", []) if a.get("setpoint_m") is not None]
    dwell = plan["duration_s"] / len(points) if points else 10.0
    analysed_s = dwell / 2
    found = steady_segments(run, 0.0)
    segs = []  # per planned point, its longest hold (the start can show a few ticks at the initial setpoint, itself a grid point)
    for point in points:
        holds = [s for s in found if np.allclose(s.reference_m, point, atol=1e-12)]
        if holds and max(h.duration_s for h in holds) >= analysed_s:
            segs.append(max(holds, key=lambda h: h.duration_s))
    result = Result()
    expect = expected_loop(p_sim, p_ctrl)
    table = []
    for seg in segs:
        keep = seg.time_s >= seg.time_s[-1] - analysed_s
        table.append((seg.reference_m, int(keep.sum()), seg.deviation_m[keep].std(axis=0), seg.deviation_m[keep].mean(axis=0)))
    std = np.array([r[2] for r in table])
    n = int(np.median([r[1] for r in table])) if table else 0
    cv = std.std(axis=0) / std.mean(axis=0) if len(std) > 1 else np.full(3, np.nan)
    sampling_cv = expect.std_standard_error_m(max(n, 1)) / expect.measured_std_m.mean()
    result.values.update(table=table, cv=cv, sampling_cv=sampling_cv, points=len(points))
    result.rows.append(Row(f"raster points held ({len(points)} planned)", "75", "", f"{len(table)}", "all", len(table) == len(points)))
    se_mean = sampling_cv * expect.measured_std_m / np.sqrt(max(len(table), 1))  # SE of the mean of the per-point stds
    result.rows.append(Row("per-point std, mean (x, y, z)", "alike at every point", ", ".join(f"{v * 1e9:.1f}" for v in expect.measured_std_m) + " nm",
                           ", ".join(f"{v * 1e9:.1f}" for v in std.mean(axis=0)) + " nm", f"5 % or 4 SE (SE {se_mean.mean() * 1e9:.1f} nm)",
                           all(within(m, t, max(0.05 * t, 4 * e)) for m, t, e in zip(std.mean(axis=0), expect.measured_std_m, se_mean))))
    limit = spread_limit(sampling_cv, len(table))
    result.rows.append(Row("per-point std spread (coefficient of variation x, y, z)", "", f"{sampling_cv:.1%} from sampling alone",
                           ", ".join(f"{v:.1%}" for v in cv), f"under {limit:.1%}", bool(np.all(cv < limit))))
    (out / "raster_table.md").write_text(_markdown(table))
    result.figures.append(_figure(out, run, table))
    return result


def spread_limit(sampling_cv: float, points: int, paper_limit: float = 0.10, false_alarm: float = 1e-3) -> float:
    """The largest per-point std spread (coefficient of variation) that counts as "alike at every point".

    The paper's level is 10 %. But each point's std is itself an estimate with
    relative standard error sampling_cv, so with `points` points sampling alone
    gives a spread of about sampling_cv * sqrt(chi2_{points-1} / (points - 1)); a
    short run (the quick mode: 8 points of 250 frames, sampling_cv ~ 7 %) reaches
    10 % by chance. The limit is the larger of the paper's level and that spread's
    1 - false_alarm quantile, so only a spread beyond what sampling explains fails.
    """
    if points < 2:
        return paper_limit
    dof = points - 1
    return max(paper_limit, float(sampling_cv * np.sqrt(chi2.ppf(1.0 - false_alarm, dof) / dof)))


def _markdown(table) -> str:
    lines = ["| point (um) | frames | std x, y, z (nm) | mean error x, y, z (nm) |", "| --- | --- | --- | --- |"]
    for ref, n, std, mean in table:
        lines.append(f"| {', '.join(f'{v * 1e6:+.0f}' for v in ref)} | {n} | {', '.join(f'{v * 1e9:.1f}' for v in std)} | "
                     f"{', '.join(f'{v * 1e9:+.1f}' for v in mean)} |")
    return "\n".join(lines) + "\n"


def _figure(out: Path, run, table) -> Path:
    plt = pyplot()
    path = out / "fig11_raster_scan.png"
    fig = plt.figure(figsize=(11, 4.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    measured = run.status["reference_m"] - run.status["error_m"]
    ax.plot(*(measured[::4].T * 1e6), linewidth=0.3)
    ax.set(xlabel="x (um)", ylabel="y (um)", zlabel="z (um)", title="measured path")
    ax2 = fig.add_subplot(1, 2, 2)
    std = np.array([r[2] for r in table]) * 1e9
    for axis in range(3):
        ax2.plot(std[:, axis], "o-", markersize=3, label="xyz"[axis])
    ax2.set(xlabel="grid point (visit order)", ylabel="std over the last half of the dwell (nm)", title="Fig. 11: per-point std")
    return save(fig, path, legend_size=8)
