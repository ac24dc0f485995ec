"""Fig. 12: 100 nm steps along x, resolved after a 100-point moving average; step heights with their uncertainty.

Each step's height is the difference of the mean measured x over two
consecutive holds (the move itself and a settling time excluded); its
standard error comes from the exact autocovariance of the controlled motion
(the mean of N correlated frames has variance sum_tau gamma(tau) / N).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hexapole_control.closed_loop_theory import loop_statistics
from hexapole_control.trajectory import steps_along
from hexapole_bringup.graph import CONTROLLER
from hexapole_sim.loop_theory import expected_loop

from hexapole_bringup.experiment import Result, Row, node_params, within
from hexapole_experiments.figures import pyplot, save
from hexapole_bringup.graph_session import Action, Plan
from hexapole_experiments.segments import steady_segments

NAME = "stepping"
TITLE = "Fig. 12: 100 nm steps along x"
STEP_M = 100e-9
SETTLE_S = 0.1
MOVING_AVERAGE = 100


def plans(quick: bool) -> list[Plan]:
    count, dwell = (3, 3.0) if quick else (10, 10.0)
    points = np.vstack([np.zeros(3), steps_along(0, STEP_M, count)])
    actions = [Action(i * dwell, {}, tuple(p)) for i, p in enumerate(points)]
    return [Plan(NAME, dwell * len(points), actions, {CONTROLLER: {"mode": "minimum_variance"}})]


def analyse(runs, out: Path) -> Result:
    run = runs[0]
    p_sim, p_ctrl = node_params(run)
    segs = sorted((s for s in steady_segments(run, SETTLE_S) if abs(s.reference_m[1]) < 1e-15 and abs(s.reference_m[2]) < 1e-15),
                  key=lambda s: s.time_s[0])
    model = expected_loop(p_sim, p_ctrl).model
    acov = loop_statistics(model).measured_autocovariance_m2
    long_run_var = acov[0] + 2 * acov[1:].sum()
    means = [(s.reference_m[0], s.measured_m[:, 0].mean(), np.sqrt(long_run_var / len(s.time_s))) for s in segs]
    heights = [(b[1] - a[1], np.hypot(a[2], b[2]), b[0] - a[0]) for a, b in zip(means, means[1:])]
    result = Result()
    result.values.update(heights=heights)
    for i, (h, se, planned) in enumerate(heights):
        result.rows.append(Row(f"step {i + 1} height", "100 nm, resolved", f"{planned * 1e9:.0f} nm", f"{h * 1e9:.1f} +- {se * 1e9:.1f} nm",
                               "100 +- 10 nm and 4 SE", within(h, planned, 0.1 * planned) and within(h, planned, 4 * se)))
    result.figures.append(_figure(out, run))
    return result


def _figure(out: Path, run) -> Path:
    plt = pyplot()
    path = out / "fig12_stepping.png"
    t = run.status.time_s - run.status.time_s[0]
    x = (run.status["reference_m"] - run.status["error_m"])[:, 0]
    kernel = np.ones(MOVING_AVERAGE) / MOVING_AVERAGE
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(t, x * 1e9, color="0.75", linewidth=0.4, label="measured x")
    ax.plot(t[MOVING_AVERAGE - 1:], np.convolve(x, kernel, mode="valid") * 1e9, color="C0", label=f"{MOVING_AVERAGE}-point moving average")
    ax.plot(t, run.status["reference_m"][:, 0] * 1e9, "k--", linewidth=1, label="setpoint")
    ax.set(xlabel="time (s)", ylabel="x (nm)", title="Fig. 12: 100 nm steps")
    return save(fig, path, legend_size=8)
