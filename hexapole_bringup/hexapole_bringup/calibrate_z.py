"""`scripts/calibrate-z`: build a z model offline on the simulated camera (z_calibration_run), from a recorded z-stack
(--from-stack, offline_tools) or through the ROS graph (--graph, graph_calibration)."""

from __future__ import annotations

import argparse
import os
import sys
import time

if __name__ == "__main__":  # not on import: a library import must not change the environment of later child processes
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from hexapole_bringup import graph_calibration as gc  # noqa: E402 (after the thread setting above)
from hexapole_bringup.offline_tools import add_stack_options, calibrate_from_stack  # noqa: E402
from hexapole_bringup.z_calibration_run import calibrate_offline, metadata, stage_steps_m  # noqa: E402
from hexapole_sim.camera import BeadCamera  # noqa: E402
from hexapole_tracker.z_model import ZModel  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="Build a z model by stepping the stage past a bead resting on the surface "
                                                 "(offline on the simulated camera, or --graph through the ROS graph).")
    parser.add_argument("output", nargs="?", default=None, help="z model file to write (.npz); or -o")
    parser.add_argument("-o", "--output-file", dest="output_option", default=None, help="z model file to write (.npz)")
    parser.add_argument("--frames", type=int, default=100, help="frames averaged per stage step (paper: 100)")
    parser.add_argument("--positions", type=int, default=4, help="offline: lateral positions of the bead per step (each rendered once)")
    parser.add_argument("--lateral-range-m", type=float, default=0.0,
                        help="offline: step the bead laterally to positions within +-this, m, and measure the sensor's flat field "
                             "(dust, illumination; 1e-6 recommended; 0: the bead wanders within +-50 nm, no flat field)")
    parser.add_argument("--step", type=float, default=200e-9, help="stage step, m")
    parser.add_argument("--range", type=float, default=9.4e-6, help="half range of the stage sweep, m")
    parser.add_argument("--seed", type=int, default=0, help="random seed (--graph: the simulator's)")
    parser.add_argument("--graph", action="store_true", help="through the ROS graph: start the simulated graph set up for it "
                                                              "(or use a running one with --attach)")
    parser.add_argument("--time-mode", choices=("lockstep", "realtime"), default="lockstep", help="--graph: time of the simulated graph")
    parser.add_argument("--settle", type=float, default=0.1, help="--graph: frame time after each stage step before averaging, s")
    parser.add_argument("--params", default=None, help="--graph: ROS params YAML (default: hexapole_bringup's config/graph.yaml)")
    parser.add_argument("--log-dir", default="log/calibrate-z", help="--graph: one log file per node")
    parser.add_argument("--attach", action="store_true", help="--graph: do not start a graph; calibrate in the running one "
                                                               "(tracker lateral_only, controller mode lateral, output accept_lateral_only)")
    add_stack_options(parser)
    args = parser.parse_args(argv)
    if (args.output is None) == (args.output_option is None):
        parser.error("give the z model file once: as the first argument or with -o")
    args.output = args.output or args.output_option
    if args.from_stack:
        if args.graph:
            parser.error("--from-stack builds the model from recorded frames: no --graph")
        return calibrate_from_stack(args)
    if args.graph:
        return _main_graph(args)
    camera = BeadCamera()
    stage = stage_steps_m(args.range, args.step)
    started = time.perf_counter()

    def progress(i, dz):
        if i % 10 == 0 or i == len(stage) - 1:
            print(f"step {i + 1}/{len(stage)}: stage {dz * 1e6:+.2f} um ({time.perf_counter() - started:.0f} s)", flush=True)

    try:
        model = calibrate_offline(camera, stage, args.frames, args.positions, seed=args.seed, progress=progress,
                                  lateral_range_m=args.lateral_range_m)
    except ValueError as error:
        print(f"calibration failed: {error}", file=sys.stderr)
        return 1
    model.save(args.output, metadata(camera, stage, args.frames, args.positions, args.seed, args.lateral_range_m))
    ZModel.load(args.output)  # what the tracker node will read
    print(f"wrote {args.output}: {stage.size} knots {stage[0] * 1e6:+.1f} .. {stage[-1] * 1e6:+.1f} um, "
          f"{int(model.valid.sum())} valid bins, {time.perf_counter() - started:.1f} s")
    return 0


def _main_graph(args) -> int:
    try:
        if args.attach:
            _, meta = gc.calibrate_attached(args.output, args.range, args.step, args.frames, args.settle)
        else:
            _, meta = gc.calibrate_in_graph(args.output, args.range, args.step, args.frames, args.settle, args.time_mode,
                                            args.params, args.log_dir, args.seed)
    except (RuntimeError, TimeoutError, ValueError) as error:
        print(f"calibration failed: {error}", file=sys.stderr)
        return 1
    lo, hi = meta["range_m"]
    print(f"wrote {args.output}: {lo * 1e6:+.1f} .. {hi * 1e6:+.1f} um in {meta['step_m'] * 1e9:.0f} nm steps, "
          f"{meta['frames_per_step']} frames each ({meta['method']}, {meta['time_mode']})")
    print(gc.summary(meta))
    return 0


if __name__ == "__main__":
    sys.exit(main())
