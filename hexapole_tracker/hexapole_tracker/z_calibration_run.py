"""Z calibration run (paper Sec. III-B), offline on the simulated camera: `scripts/calibrate-z OUT.npz`.

`scripts/calibrate-z --from-stack STACK -o OUT.npz` builds it from a recorded
z-stack instead (a TIFF or a bag: hexapole_tracker.offline_tools).

`scripts/calibrate-z --graph OUT.npz` runs it through the ROS graph instead
(hexapole_tracker.graph_calibration: lateral 2-D control, the bead pulled onto
the coverslip, stage steps on /hexapole/stage/command, frames from
/hexapole/camera/image_raw); that is the way for a rig (`--graph --attach`).

The bead rests on the surface (z = 0 relative to focus at zero stage offset);
the piezo stage steps 200 nm over -9.4 .. +9.4 um; at each step frames are
averaged into one radius vector (the paper: 100 frames) and the spline z model
is built from them (hexapole_tracker.calibration) and saved with metadata:
pixel size, ROI, step, range, frames, date, camera and optics models.

The bead is not perfectly still: each step's frames are spread over a few
sub-pixel lateral positions (`positions`, Brownian wander of a bead on the
surface of about +-50 nm), each rendered once (the expected image) and sampled
frames / positions times. No ROS needed.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import os
import sys
import time

if __name__ == "__main__":  # not on import: a library import must not change the environment of later child processes
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from .calibration import build_z_model  # noqa: E402
from .tracker import Tracker, TrackerConfig  # noqa: E402
from .tracker_geometry import tracker_config  # noqa: E402
from .z_model import ZModel  # noqa: E402


def stage_steps_m(half_range_m: float = 9.4e-6, step_m: float = 200e-9) -> np.ndarray:
    """Stage offsets -half_range .. +half_range in steps of step_m (rounded to the nanometre)."""
    n = int(round(half_range_m / step_m))
    return np.round(np.arange(-n, n + 1) * step_m, 12)


def tracker_config_for(camera_config) -> TrackerConfig:
    """The tracker's description of a simulated camera (its SensorGeometry)."""
    return tracker_config(camera_config.sensor)


def calibrate_offline(camera, stage_m, frames_per_step: int = 100, positions: int = 4, wander_m: float = 50e-9,
                      surface_z_m: float = 0.0, seed: int = 0, min_frames: int | None = None, progress=None,
                      blur_m: float = 0.0):
    """The z model of a bead resting at surface_z_m, imaged at each stage offset in stage_m (increasing).

    blur_m: motion blur of each exposure, the std per axis of the displacement between its two substeps
    (0: a still bead; the Brownian bead of a 5 ms exposure moves about 30 nm)."""
    rng = np.random.default_rng(seed)
    positions = max(1, min(int(positions), int(frames_per_step)))
    per_position = np.diff(np.linspace(0, frames_per_step, positions + 1).round().astype(int))

    def stacks():
        for i, dz in enumerate(stage_m):
            frames = []
            for count in per_position:
                x, y = rng.uniform(-wander_m, wander_m, 2)
                position = np.array([x, y, surface_z_m + dz])
                mu = camera.expected_image_e(position if blur_m == 0 else np.array([position, position + rng.normal(0.0, blur_m, 3)]))
                frames.extend(camera.sample_frames(mu, int(count), rng))
            if progress:
                progress(i, dz)
            yield frames

    tracker = Tracker(tracker_config_for(camera.config))
    need = min_frames if min_frames is not None else min(10, int(frames_per_step))
    return build_z_model(tracker, surface_z_m + np.asarray(stage_m), stacks(), min_frames=need)


def metadata(camera, stage_m, frames_per_step: int, positions: int, seed: int) -> dict:
    c = camera.config
    return {
        "source": "offline calibration on the simulated camera (hexapole_tracker.z_calibration_run)",
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "pixel_size_m": c.pixel_size_m, "roi_px": list(c.roi_px),
        "step_m": round(float(np.diff(stage_m).min()), 12), "range_m": [float(stage_m[0]), float(stage_m[-1])],
        "frames_per_step": int(frames_per_step), "lateral_positions_per_step": int(positions), "seed": int(seed),
        "image_model": {"camera": c.as_dict(), "optics": dataclasses.asdict(camera.optics.config)},
    }


def main(argv=None) -> int:
    from hexapole_sim.camera import BeadCamera

    parser = argparse.ArgumentParser(description="Build a z model by stepping the stage past a bead resting on the surface "
                                                 "(offline on the simulated camera, or --graph through the ROS graph).")
    parser.add_argument("output", nargs="?", default=None, help="z model file to write (.npz); or -o")
    parser.add_argument("-o", "--output-file", dest="output_option", default=None, help="z model file to write (.npz)")
    parser.add_argument("--frames", type=int, default=100, help="frames averaged per stage step (paper: 100)")
    parser.add_argument("--positions", type=int, default=4, help="offline: lateral positions of the bead per step (each rendered once)")
    parser.add_argument("--step", type=float, default=200e-9, help="stage step, m")
    parser.add_argument("--range", type=float, default=9.4e-6, help="half range of the stage sweep, m")
    parser.add_argument("--seed", type=int, default=0, help="random seed (--graph: the simulator's)")
    parser.add_argument("--graph", action="store_true", help="through the ROS graph: start the simulated graph set up for it "
                                                              "(or use a running one with --attach)")
    parser.add_argument("--time-mode", choices=("lockstep", "realtime"), default="lockstep", help="--graph: time of the simulated graph")
    parser.add_argument("--settle", type=float, default=0.1, help="--graph: frame time after each stage step before averaging, s")
    parser.add_argument("--params", default=None, help="--graph: ROS params YAML (default: hexapole_sim's config/graph.yaml)")
    parser.add_argument("--log-dir", default="log/calibrate-z", help="--graph: one log file per node")
    parser.add_argument("--attach", action="store_true", help="--graph: do not start a graph; calibrate in the running one "
                                                               "(tracker lateral_only, controller mode lateral, output accept_lateral_only)")
    from .offline_tools import add_stack_options, calibrate_from_stack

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
        model = calibrate_offline(camera, stage, args.frames, args.positions, seed=args.seed, progress=progress)
    except ValueError as error:
        print(f"calibration failed: {error}", file=sys.stderr)
        return 1
    model.save(args.output, metadata(camera, stage, args.frames, args.positions, args.seed))
    ZModel.load(args.output)  # what the tracker node will read
    print(f"wrote {args.output}: {stage.size} knots {stage[0] * 1e6:+.1f} .. {stage[-1] * 1e6:+.1f} um, "
          f"{int(model.valid.sum())} valid bins, {time.perf_counter() - started:.1f} s")
    return 0


def _main_graph(args) -> int:
    from . import graph_calibration as gc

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
