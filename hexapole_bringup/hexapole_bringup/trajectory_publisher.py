"""`scripts/send-trajectory`: play a setpoint trajectory into /hexapole/setpoint.

Subcommands: point, csv, steps, raster, cube (trajectory.py builds them). A
setpoint is published whenever it changes. Every trajectory starts at --start
(where the bead is held now; default the origin) and moves from there at the
speed limit: the controller's own shaper (setpoint_max_speed_m_per_s) is off
by default, so a trajectory that began elsewhere would be an unshaped jump.

Real time: the setpoints follow the wall clock (a timer at the trajectory's
sample time). Lock-step (--use-sim-time): the trajectory starts
LOCKSTEP_LEAD_S of simulated time after the first /clock this tool sees, and
the tool holds the simulator at every tick where the setpoint changes until
the controller has acknowledged it (hexapole_common.lockstep_actions), so
each setpoint lands exactly at its planned tick. The first hold is sent with
LOCKSTEP_LEAD_S of simulated time to spare and confirmed delivered while the
loop is still before it; if the loop got there first, the tool says so and
tries again further on.
"""

from __future__ import annotations

import argparse
import sys
import threading

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from hexapole_control.bead import BeadProperties
from hexapole_control.inverse_force_model import InverseForceModel
from hexapole_common.lockstep_actions import LockstepActions
from hexapole_bringup.setpoint_publisher import SetpointPublisher
from hexapole_control.trajectory import Trajectory, cube_outline, raster_grid, read_csv, speed_limit_m_per_s, steps_along, through_waypoints

AXES = {"x": 0, "y": 1, "z": 2}


def build(args) -> Trajectory:
    """The trajectory a command line asks for."""
    if args.shape == "point":
        waypoints, dwell = np.array([[args.x, args.y, args.z]]) * args.scale, 0.0
    elif args.shape == "csv":
        waypoints, dwell = read_csv(args.file)
    elif args.shape == "steps":
        waypoints, dwell = steps_along(AXES[args.axis], args.step, args.count, np.array(args.start)), args.dwell
    elif args.shape == "raster":
        waypoints, dwell = raster_grid(tuple(args.counts), tuple(args.steps)), args.dwell
    else:
        waypoints, dwell = cube_outline(args.edge), 0.0
    speed = args.speed if args.speed else speed_limit_m_per_s(InverseForceModel().capacity_n().min(), BeadProperties().drag_n_s_per_m)
    return through_waypoints(waypoints, dwell, speed, args.sample_time, start_m=np.array(args.start))  # every shape from --start


LOCKSTEP_LEAD_S = 5.0
"""Lock-step: simulated time between the /clock seen on joining and the trajectory's start, s: room for the first hold's
delivery (about a second of wall time, which a fast loop turns into a few hundred ticks)."""


def play(trajectory: Trajectory, use_sim_time: bool, timeout_s: float = 10.0) -> None:
    rclpy.init()
    node = Node("hexapole_trajectory", parameter_overrides=[Parameter("use_sim_time", value=use_sim_time)])
    sender = SetpointPublisher(node)
    try:
        if not sender.wait_for_controller(timeout_s):
            raise TimeoutError(f"no controller on /hexapole/setpoint after {timeout_s} s")
        if use_sim_time:
            play_lockstep(trajectory, node, sender, timeout_s)
        else:
            play_realtime(trajectory, node, sender)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def change_points(trajectory: Trajectory) -> list[tuple[float, np.ndarray]]:
    """(time after the start (s), setpoint (m)) wherever the setpoint changes, the first point included."""
    points = trajectory.point_m
    changed = np.ones(len(points), dtype=bool)
    changed[1:] = np.any(points[1:] != points[:-1], axis=1)
    return [(float(trajectory.time_s[i]), points[i]) for i in np.flatnonzero(changed)]


def play_lockstep(trajectory: Trajectory, node: Node, sender: SetpointPublisher, timeout_s: float) -> None:
    """Each setpoint at its exact tick: hold the simulator there, send, wait for the controller's acknowledgement."""
    holds = LockstepActions(node)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        if not holds.wait_for_match(timeout_s):
            raise TimeoutError(f"no lock-step simulator on /hexapole/lockstep/hold after {timeout_s} s (is the graph in lock-step?)")
        changes = change_points(trajectory)
        holds.wait_until(0.0, timeout_s)  # the loop is running
        for _attempt in range(5):  # the first hold must reach the simulator before the loop gets there
            start_s = holds.time_s + LOCKSTEP_LEAD_S
            if not holds.hold_delivered(start_s + changes[0][0], timeout_s):
                raise TimeoutError(f"the simulator did not acknowledge the hold within {timeout_s} s")
            if holds.time_s < start_s + changes[0][0] - 1e-7:
                break  # delivered ahead of the loop: it stops there
            print(f"send-trajectory: the loop passed {start_s:.3f} s before the hold reached it; trying later", file=sys.stderr)
        else:
            raise RuntimeError(f"the loop ran more than {LOCKSTEP_LEAD_S} s of simulated time ahead of every hold")
        for i, (at_s, point) in enumerate(changes):
            clock_s = holds.wait_until(start_s + at_s, timeout_s)
            sender.wait_for_ack(sender.send(point, clock_s), point, timeout_s)
            if i + 1 < len(changes):
                holds.hold(start_s + changes[i + 1][0])  # releases this tick
    finally:
        holds.done(delivery_timeout_s=5.0)
        executor.shutdown()
        spinner.join(timeout=5.0)


def play_realtime(trajectory: Trajectory, node: Node, sender: SetpointPublisher) -> None:
    """The setpoints on the wall clock: a timer at the trajectory's sample time publishes each change."""
    state = {"start": None, "last": None}

    def tick() -> None:
        now = node.get_clock().now().nanoseconds * 1e-9
        if state["start"] is None:
            state["start"] = now
        point = trajectory.at(now - state["start"])
        if state["last"] is None or not np.array_equal(point, state["last"]):
            sender.send(point)
            state["last"] = point
        if now - state["start"] > trajectory.duration_s:
            raise SystemExit(0)

    node.create_timer(float(trajectory.time_s[1] - trajectory.time_s[0]) if len(trajectory.time_s) > 1 else 0.005, tick)
    try:
        rclpy.spin(node)
    except SystemExit:
        pass


def parse_args(argv=None) -> argparse.Namespace:
    """The command line of scripts/send-trajectory (build(args) makes its trajectory)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--speed", type=float, default=None, help="largest setpoint speed, m/s (default: half the force capacity over the drag, ~40 um/s)")
    common.add_argument("--sample-time", type=float, default=0.005, help="setpoint sampling, s")
    common.add_argument("--start", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("X", "Y", "Z"), help="where the bead is now, m")
    common.add_argument("--use-sim-time", action="store_true", help="follow /clock (lock-step graph)")
    common.add_argument("--dry-run", action="store_true", help="print the trajectory's waypoints and duration, publish nothing")
    shapes = parser.add_subparsers(dest="shape", required=True)
    point = shapes.add_parser("point", parents=[common], help="one point, reached at the speed limit")
    for axis in "xyz":
        point.add_argument(axis, type=float)
    point.add_argument("--unit", choices=("m", "um", "nm"), default="m")
    shapes.add_parser("csv", parents=[common], help="a CSV with columns x_m,y_m,z_m,dwell_s").add_argument("file")
    steps = shapes.add_parser("steps", parents=[common], help="equal steps along one axis (Fig. 12)")
    steps.add_argument("--axis", choices=tuple(AXES), default="x")
    steps.add_argument("--step", type=float, default=100e-9, help="m")
    steps.add_argument("--count", type=int, default=5)
    steps.add_argument("--dwell", type=float, default=2.0, help="s per step")
    raster = shapes.add_parser("raster", parents=[common], help="a serpentine grid (Fig. 11)")
    raster.add_argument("--counts", type=int, nargs=3, default=(5, 5, 3))
    raster.add_argument("--steps", type=float, nargs=3, default=(20e-6, 20e-6, 5e-6), help="m")
    raster.add_argument("--dwell", type=float, default=10.0, help="s per point")
    cube = shapes.add_parser("cube", parents=[common], help="the outline of a cube (Fig. 13)")
    cube.add_argument("--edge", type=float, default=10e-6, help="m")
    args = parser.parse_args(argv)
    args.scale = {"m": 1.0, "um": 1e-6, "nm": 1e-9}[getattr(args, "unit", "m")]
    if args.shape == "cube" and args.speed is None:
        args.speed = 5e-6  # the paper's 5 um/s
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        trajectory = build(args)
        if args.dry_run:
            print(f"{len(trajectory.time_s)} setpoints over {trajectory.duration_s:.2f} s; ends at {trajectory.point_m[-1].tolist()} m")
            return 0
        play(trajectory, args.use_sim_time)
    except (ValueError, RuntimeError, OSError) as error:  # OSError: a timeout; RuntimeError: a stalled simulator, a refused setpoint
        print(f"send-trajectory: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
