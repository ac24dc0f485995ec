"""Fig. 13: the outline of a 10 um cube traced at 5 um/s; tracking-error statistics, explained.

The controller's reference moves along the edges at 5 um/s (its rate limit,
setpoint_max_speed_m_per_s, set to the tracing speed; the corners are sent
as setpoints when the reference has reached them, after a 0.2 s pause). The measured error then has
two parts: a constant lag along the direction of motion, which for this
type-1 loop (the bead integrates force) is e = gamma v / K_static (the law's
static stiffness), and the Brownian spread of a bead at rest, across it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hexapole_control.trajectory import cube_outline
from hexapole_bringup.graph import CONTROLLER
from hexapole_sim.loop_theory import expected_loop

from hexapole_bringup.experiment import Result, Row, node_params, shaped_speed_m_per_s, within
from hexapole_experiments.figures import pyplot, save
from hexapole_bringup.graph_session import Action, Plan
from hexapole_control import controller_parameters

NAME = "cube_outline"
TITLE = "Fig. 13: outline of a 10 um cube at 5 um/s"
SPEED_M_PER_S = 5e-6
CORNER_PAUSE_S = 0.2  # hold at each corner: a setpoint sent a few ticks late (lock-step client) never cuts a corner


def plans(quick: bool) -> list[Plan]:
    edge = 4e-6 if quick else 10e-6
    corners = cube_outline(edge)
    actions = [Action(0.0, {"setpoint_max_speed_m_per_s": shaped_speed_m_per_s()}, tuple(corners[0]))]
    t = 1.0  # reach the first corner at the shaped speed (half the capacity's, about 40 um/s), then trace at 5 um/s
    actions.append(Action(t - 1e-3, {"setpoint_max_speed_m_per_s": SPEED_M_PER_S}))
    for a, b in zip(corners, corners[1:]):
        actions.append(Action(t, {}, tuple(b)))
        t += np.linalg.norm(b - a) / SPEED_M_PER_S + CORNER_PAUSE_S
    return [Plan(NAME, t + 1.0, actions, {CONTROLLER: {"mode": "minimum_variance"}})]


def analyse(runs, out: Path) -> Result:
    run = runs[0]
    p_sim, p_ctrl = node_params(run)
    status = run.status
    reference = status["reference_m"]
    error = status["error_m"]
    velocity = np.gradient(reference, status.time_s, axis=0)
    speed = np.linalg.norm(velocity, axis=1)
    moving = np.abs(speed - SPEED_M_PER_S) < 0.05 * SPEED_M_PER_S
    # steady tracing only: 0.1 s after the reference started an edge (the lag has built up)
    start = np.r_[True, ~moving[:-1]] & moving
    since = np.zeros(len(moving))
    for i in range(1, len(moving)):
        since[i] = since[i - 1] + (status.time_s[i] - status.time_s[i - 1]) if moving[i] and not start[i] else 0.0
    steady = moving & (since > 0.1)
    direction = velocity[steady] / speed[steady, None]
    along = np.sum(error[steady] * direction, axis=1)
    across = error[steady] - along[:, None] * direction
    expect = expected_loop(p_sim, p_ctrl)

    servo = controller_parameters.make_servo(p_ctrl)
    stiffness = float(np.ravel(servo.controller.static_stiffness_n_per_m)[0])
    lag = p_ctrl["drag_n_s_per_m"] * SPEED_M_PER_S / stiffness
    across_rms = np.sqrt(np.mean(np.sum(across**2, axis=1)) / 2)
    along_std = along.std()
    rms = np.sqrt(np.mean(np.sum(error[steady] ** 2, axis=1)))
    brownian = expect.measured_std_m.mean()
    result = Result(values={"lag_m": along.mean(), "lag_theory_m": lag, "across_rms_m": across_rms, "rms_m": rms})
    n = int(steady.sum())
    result.rows.append(Row("cube: frames while tracing at 5 um/s", "", "", f"{n}", "> 0", n > 0))
    result.rows.append(Row("cube: mean error along the motion (lag)", "", f"{lag * 1e9:.1f} nm (gamma v / K)", f"{along.mean() * 1e9:.1f} nm",
                           "10 % or 4 SE", within(along.mean(), lag, max(0.1 * lag, 4 * brownian * np.sqrt(3 / max(n, 1))))))
    result.rows.append(Row("cube: error std across the motion", "", f"{brownian * 1e9:.1f} nm (Brownian, at rest)", f"{across_rms * 1e9:.1f} nm",
                           "10 %", within(across_rms, brownian, 0.1 * brownian)))
    result.rows.append(Row("cube: error std along the motion", "", f"{brownian * 1e9:.1f} nm", f"{along_std * 1e9:.1f} nm", "10 %",
                           within(along_std, brownian, 0.1 * brownian)))
    result.rows.append(Row("cube: total tracking error (rms, 3-D)", "", f"{np.sqrt(lag**2 + 3 * brownian**2) * 1e9:.1f} nm (lag and spread)",
                           f"{rms * 1e9:.1f} nm", "10 %", within(rms, np.sqrt(lag**2 + 3 * brownian**2), 0.1 * np.sqrt(lag**2 + 3 * brownian**2))))
    result.figures.append(_figure(out, run, steady))
    return result


def _figure(out: Path, run, steady) -> Path:
    plt = pyplot()
    path = out / "fig13_cube_outline.png"
    measured = run.status["reference_m"] - run.status["error_m"]
    fig = plt.figure(figsize=(11, 4.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot(*(measured.T * 1e6), linewidth=0.4, label="measured")
    ax.plot(*(run.status["reference_m"].T * 1e6), "k--", linewidth=0.8, label="reference")
    ax.set(xlabel="x (um)", ylabel="y (um)", zlabel="z (um)", title="Fig. 13: cube outline at 5 um/s")
    ax2 = fig.add_subplot(1, 2, 2)
    t = run.status.time_s - run.status.time_s[0]
    ax2.plot(t, np.linalg.norm(run.status["error_m"], axis=1) * 1e9, linewidth=0.4)
    ax2.set(xlabel="time (s)", ylabel="|error| (nm)", title="tracking error")
    return save(fig, path, legend_size=8)
