"""Benchmark the frames lost to motion blur through images (issue 10): the far-hold moves of
tests/integration/test_field_of_view.py in lock-step, once per value of the coil output's
tracking_lost_timeout_s, in the same invocation. Prints a Markdown table; nothing is asserted.

Run it from the repository with a ROS_DOMAIN_ID of your own: scripts/benchmark-lost-frames (it sets up and sources the
workspace itself), or `ros2 run hexapole_bringup benchmark-lost-frames` in a sourced shell.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hexapole_common.ros_conventions import TOPIC_APPLIED, TOPIC_BEAD_POSITION, TOPIC_CONTROLLER_STATUS
from hexapole_experiments.run_data import load_run
from hexapole_bringup.benchmark_common import print_header, table, work_directory
from hexapole_bringup.graph import COIL_OUTPUT, CONTROLLER
from hexapole_bringup.field_of_view_moves import far_hold_actions, save_full_range_z_model
from hexapole_bringup.graph_session import Plan, SessionOptions, run_plan


def full_range_z_model(path: Path) -> Path:
    """The z model of test_field_of_view.py (field_of_view_moves.save_full_range_z_model), made once and kept."""
    return path if path.exists() else save_full_range_z_model(path, "scripts/benchmark-lost-frames")


def run_moves(timeout_s: float, z_model: Path, out: Path, hold_s: float, seed: int) -> list[str]:
    actions, at = far_hold_actions(hold_s)
    plan = Plan("lost_frames", at, actions, {CONTROLLER: {"mode": "minimum_variance"}, COIL_OUTPUT: {"tracking_lost_timeout_s": timeout_s}})
    started = time.monotonic()
    folder = run_plan(plan, out, SessionOptions(measurement="camera", z_model_file=str(z_model), seed=seed))
    wall_s = time.monotonic() - started
    run = load_run(folder, (TOPIC_BEAD_POSITION, TOPIC_CONTROLLER_STATUS, TOPIC_APPLIED))
    status = run.positions["status"]
    lost = int(np.count_nonzero(status != 0))
    missed = re.findall(r"(\d+) missed deadlines", (folder / "logs" / "hexapole_simulator.log").read_text())
    return [f"{timeout_s:g}", str(len(status)), f"{lost} ({lost / len(status):.1%})", str(int(np.count_nonzero(run.applied["safe_state"]))),
            missed[-1] if missed else "?", f"{wall_s:.0f}", open("/proc/loadavg").read().split()[0]]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="benchmark-lost-frames", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timeouts", default="0,0.015", help="tracking_lost_timeout_s values, s, in this order (default 0,0.015)")
    parser.add_argument("--hold", type=float, default=1.0, help="hold at each target, s (default 1)")
    parser.add_argument("--seed", type=int, default=31, help="simulator seed (default 31)")
    parser.add_argument("--z-model", type=Path, default=Path(tempfile.gettempdir()) / "hexapole-zmodel-full-range.npz",
                        help="z model file; made (about 1 min) when missing (default: a file in the temporary directory)")
    args = parser.parse_args(argv)
    print_header("benchmark-lost-frames", argv)
    z_model = full_range_z_model(args.z_model)
    print(flush=True)
    rows = []
    with work_directory(None, "hexapole-lost-frames-", "benchmark-lost-frames", "session folders") as work:
        for i, value in enumerate(float(v) for v in args.timeouts.split(",")):
            rows.append(run_moves(value, z_model, work / f"run{i}", args.hold, args.seed))
    header = ["tracking_lost_timeout_s", "frames", "not TRACKING", "applied in the safe state", "missed deadlines", "wall s", "load average"]
    print(table(header, rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
