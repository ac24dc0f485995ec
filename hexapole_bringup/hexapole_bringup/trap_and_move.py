"""The main job on the simulator: trap the bead, move it, and show the result.

Starts the graph in lock-step (simulator, controller, coil output as separate
processes on real DDS), holds the bead at the origin, sends a sequence of
setpoints through /hexapole/setpoint, each at its planned tick (it holds the
simulator there until the controller acknowledged it, lockstep_actions), so a
seed gives the same run on any machine, and writes to the output folder:
trajectory.png (measured, true and set positions), summary.md (per hold: the
mean error and Brownian std against the exact theory, the settling time, the
loop's frames per second) and run.npz (the raw data).
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import PointStamped
from hexapole_msgs.msg import BeadPosition, CoilCurrents, ControllerStatus

from hexapole_control import controller_parameters
from hexapole_common.lockstep_actions import LockstepActions
from hexapole_common.parameters_file import node_parameters, write_with_overrides
from hexapole_common.ros_conventions import (
    CONTROL_QOS, TOPIC_APPLIED, TOPIC_BEAD_POSITION, TOPIC_CONTROLLER_STATUS, TOPIC_TRUE_POSITION, msg_to_time, point_to_array,
)
from hexapole_bringup.setpoint_publisher import SetpointPublisher
from hexapole_control.trajectory import speed_limit_m_per_s

from hexapole_sim import simulator_parameters
from hexapole_bringup.graph import CONTROLLER, SIMULATOR, Graph, graph_params_file
from hexapole_sim.loop_theory import expected_loop
from hexapole_bringup.topic_collector import TopicCollector
import matplotlib
import matplotlib.pyplot as plt

SCHEDULE_UM = [  # (seconds after the start, setpoint in micrometres, measurement frame)
    (0.0, (0.0, 0.0, 0.0)),
    (2.0, (5.0, 0.0, 0.0)),
    (4.0, (5.0, 5.0, 0.0)),
    (6.0, (5.0, 5.0, 3.0)),
    (8.0, (0.0, 0.0, 0.0)),
]
DURATION_S = 10.0


def run(args) -> Path:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ticks = int(round(DURATION_S / 0.005))
    work = Path(tempfile.mkdtemp(prefix="hexapole-run-sim-"))
    params = write_with_overrides(args.params, {
        SIMULATOR: {"seed": args.seed, "max_ticks": ticks, "min_position_subscribers": 3, "min_applied_subscribers": 2,
                    "lockstep_sessions": 1},
        CONTROLLER: {"mode": args.mode},
    }, work / "graph.yaml")
    p_ctrl0 = node_parameters(params, CONTROLLER, controller_parameters.DEFAULTS)
    speed = float(speed_limit_m_per_s(controller_parameters.make_inverse_model(p_ctrl0).capacity_n().min(), p_ctrl0["drag_n_s_per_m"]))
    params = write_with_overrides(params, {CONTROLLER: {"setpoint_max_speed_m_per_s": speed}}, work / "graph.yaml")
    p_sim = node_parameters(params, SIMULATOR, simulator_parameters.DEFAULTS)
    p_ctrl = node_parameters(params, CONTROLLER, controller_parameters.DEFAULTS)
    start_s = p_sim["start_time_s"]
    delay_s = p_sim["measurement_delay_steps"] * p_sim["sample_time_s"]

    rclpy.init()
    collector = TopicCollector("hexapole_run_sim")
    positions = collector.collect(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
    truth = collector.collect(PointStamped, TOPIC_TRUE_POSITION, CONTROL_QOS)
    status = collector.collect(ControllerStatus, TOPIC_CONTROLLER_STATUS, CONTROL_QOS)
    applied = collector.collect(CoilCurrents, TOPIC_APPLIED, CONTROL_QOS)
    sender = SetpointPublisher(collector.node)
    holds = LockstepActions(collector.node)  # each setpoint at its exact tick (the simulator waits for this session)
    holds.hold(start_s + SCHEDULE_UM[0][0])
    graph = Graph(params, out / "logs")
    print(f"starting the graph (lock-step, {args.mode}, seed {args.seed}); logs in {out / 'logs'}", flush=True)
    graph.start()
    try:
        if not sender.wait_for_controller(60):
            raise RuntimeError("the controller did not appear; see the logs")
        wall_start = time.monotonic()
        for i, (at_s, point) in enumerate(SCHEDULE_UM):  # the controller shapes each move (setpoint_max_speed_m_per_s)
            holds.wait_until(start_s + at_s, 60)
            sender.wait_for_ack(sender.send(np.array(point) * 1e-6, start_s + at_s), np.array(point) * 1e-6, 30)
            print(f"  t = {at_s:5.2f} s  setpoint {list(point)} um", flush=True)
            if i + 1 < len(SCHEDULE_UM):
                holds.hold(start_s + SCHEDULE_UM[i + 1][0])
            else:
                holds.done()
        collector.wait_for(lambda: len(positions) >= ticks, 120, f"all {ticks} frames")  # the simulator waits for this subscription
        wall = time.monotonic() - wall_start
        time.sleep(0.3)
    finally:
        graph.stop()
        collector.close()
        rclpy.try_shutdown()

    # measured positions from the bead-position topic (the simulator waits for this subscription, so it is
    # complete); the setpoint in force at each control tick from the controller's status, a step function
    t_status = np.array([msg_to_time(m.header.stamp) for m in positions]) + delay_s - start_s
    measured = np.array([point_to_array(m.position) for m in positions])
    status_t = np.array([msg_to_time(s.header.stamp) for s in status]) - start_s
    status_setpoints = np.array([point_to_array(s.setpoint_m) for s in status]).reshape(-1, 3)
    index = np.searchsorted(status_t, t_status, side="right") - 1
    initial = np.asarray(p_ctrl["initial_setpoint_m"], dtype=float)
    setpoint = np.where((index >= 0)[:, None], status_setpoints[np.clip(index, 0, None)] if len(status) else initial, initial)
    status_saturated = np.array([s.saturated for s in status], dtype=bool)
    saturated = (index >= 0) & (status_saturated[np.clip(index, 0, None)] if len(status) else False)
    t_true = np.array([msg_to_time(m.header.stamp) for m in truth]) - start_s
    true = np.array([point_to_array(m.point) for m in truth])
    currents = np.array([list(m.currents_a) for m in applied])
    log = (out / "logs" / f"{SIMULATOR}.log").read_text(errors="replace")
    missed = re.findall(r"(\d+) missed deadlines", log)
    np.savez_compressed(out / "run.npz", time_s=t_status, measured_m=measured, setpoint_m=setpoint, saturated=saturated,
                        true_time_s=t_true, true_m=true, currents_a=currents, params=str(params.read_text()))
    plant = simulator_parameters.make_plant(p_sim)
    servo = controller_parameters.make_servo(p_ctrl)
    expected = expected_loop(p_sim, p_ctrl).measured_std_m
    write_plot(out / "trajectory.png", t_status, measured, setpoint, t_true, true)
    offset_z = -plant.bead.buoyant_weight_n / float(servo.controller.static_stiffness_n_per_m) if p_sim["buoyancy"] else 0.0
    summary = summarise(t_status, measured, setpoint, saturated, expected, currents, ticks / wall, missed[-1] if missed else "?", args, p_sim, offset_z)
    (out / "summary.md").write_text(summary)
    print(summary)
    return out


def summarise(t, measured, setpoint, saturated, expected_std, currents, fps, missed, args, p_sim, offset_z_m) -> str:
    lines = [
        f"# Simulated run: trap and move ({args.mode}, seed {args.seed})", "",
        f"Lock-step graph, {len(t)} control ticks of 5 ms in {len(t) / fps:.1f} s wall: {fps:.0f} frames/s "
        f"({fps / 200:.1f}x real time), missed deadlines: {missed}.",
        f"Coil currents: {len(currents)} applied, max |I| = {np.abs(currents).max():.3f} A, all finite: {bool(np.all(np.isfinite(currents)))}.",
        f"Exact theory of the Brownian std (closed_loop_theory.py): x {expected_std[0] * 1e9:.1f}, y {expected_std[1] * 1e9:.1f}, z {expected_std[2] * 1e9:.1f} nm.",
        "", "Each hold is summarised over its last second (200 frames).", "",
        "| hold from (s) | setpoint (um) | settle time (ms) | mean error x, y, z (nm) | std x, y, z (nm) | saturated ticks |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    bounds = [s for s, _ in SCHEDULE_UM] + [DURATION_S]
    for (start, point), end in zip(SCHEDULE_UM, bounds[1:]):
        target = np.array(point) * 1e-6
        hold = (t >= start) & (t < end + 0.5) & np.all(np.isclose(setpoint, target, rtol=0, atol=1e-12), axis=1)
        # the controller's setpoint reaches the target after the shaped move (the ramp is not counted as settling)
        tail = hold & (t >= end - 1.0) & (t < end)
        error = measured[tail] - setpoint[tail]
        radius = 3 * np.linalg.norm(expected_std)
        taken = t[hold][0] if hold.any() else np.nan  # the tick at which the controller took this setpoint
        inside = np.flatnonzero(np.linalg.norm(measured[hold] - target, axis=1) < radius)
        settle = f"{(t[hold][inside[0]] - taken) * 1e3:.0f}" if inside.size else "never"
        lines.append(
            f"| {start:.0f} | {point} | {settle} | {', '.join(f'{v * 1e9:+.0f}' for v in error.mean(axis=0))} | "
            f"{', '.join(f'{v * 1e9:.0f}' for v in error.std(axis=0))} | {int(saturated[hold].sum())} |"
        )
    lines += ["", f"Buoyant weight {'on' if p_sim['buoyancy'] else 'off'}: predicted steady z offset {offset_z_m * 1e9:+.1f} nm "
              "(weight / static stiffness of the law); the 1-s mean z errors above scatter around it with the "
              "Brownian spread of a 200-frame mean.",
              "Settle time: from the tick at which the controller took the setpoint to the first measured frame within "
              "3 sigma (3-D) of it (the measurement lags the bead by 2 frames, 10 ms). Moves are shaped: the setpoint "
              "ramps at half the force capacity's speed (about 40 um/s), by the controller's own rate limit "
              "(setpoint_max_speed_m_per_s), so it needs at most half the capacity for the drag plus the tracking force.",
              "", "![trajectory](trajectory.png)", ""]
    return "\n".join(lines)


def write_plot(path: Path, t, measured, setpoint, t_true, true) -> None:

    matplotlib.use("Agg")

    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True, gridspec_kw={"height_ratios": [1, 1, 1, 1.3]})
    for axis, name in enumerate("xyz"):
        ax = axes[axis]
        ax.plot(t, measured[:, axis] * 1e6, lw=0.6, color="tab:blue", label="measured (frame k-2)")
        ax.plot(t_true, true[:, axis] * 1e6, lw=0.6, color="tab:orange", alpha=0.7, label="true")
        ax.plot(t, setpoint[:, axis] * 1e6, lw=1.2, ls="--", color="k", label="setpoint")
        ax.set_ylabel(f"{name}_m (um)")
        ax.grid(alpha=0.3)
    error = measured - setpoint
    for axis, name in enumerate("xyz"):
        axes[3].plot(t, error[:, axis] * 1e9, lw=0.5, label=f"{name}_m")
    axes[3].set_ylim(-400, 400)
    axes[3].set_ylabel("measured - setpoint (nm)")
    axes[3].legend(loc="upper left", fontsize=8, ncol=3)
    axes[3].grid(alpha=0.3)
    axes[0].legend(loc="upper left", fontsize=8, ncol=3)
    axes[0].set_title("Simulated bead in the lock-step ROS graph")
    axes[-1].set_xlabel("simulated time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--mode", choices=("minimum_variance", "proportional"), default="minimum_variance")
    parser.add_argument("--params", default=str(graph_params_file()), help="ROS 2 params YAML (default: hexapole_bringup's config/graph.yaml)")
    parser.add_argument("--out", default="results/run-sim", help="output folder (default: results/run-sim; scripts/run-sim runs from the repository)")
    out = run(parser.parse_args(argv))
    print(f"wrote {out / 'trajectory.png'}, {out / 'summary.md'}, {out / 'run.npz'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
