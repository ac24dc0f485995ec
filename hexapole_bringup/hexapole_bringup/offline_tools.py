"""Offline tools for recorded data: a z model from a recorded z-stack, and tracking a recorded stack to CSV.

    scripts/calibrate-z --from-stack STACK -o MODEL.npz [--z-step-m STEP --z-start-m START | --z-positions FILE]
                        [--pages-per-step N] [--pixel-size-m 100e-9] [--roi-px 128] [camera options]
    scripts/track-stack MODEL.npz FRAMES -o positions.csv [camera options]

STACK: a multi-page TIFF (8 or 16 bit), its stage z given per page or per
group of pages (--z-positions: one z in metres per line; or --z-start-m and
--z-step-m with --pages-per-step pages at each z), or a bag recorded with
the camera images and /hexapole/stage/state (the stage offset of each frame,
as the simulator and the graph calibration publish it; --settle-s of frame
time after each change of offset is left out). Frames larger than --roi-px
are cut to an ROI centred on the bead (found in the middle step's first
frame, hexapole_camera's roi_centred_on_bead), the same for every frame.
A stack whose bead was moved laterally between frames (centres spread by 3 px
or more) gives the model the sensor's flat field (hexapole_tracker.flat_field,
in the recorded frames' pixels: track-stack divides each frame's ROI by the part
it overlaps); a stack at one lateral position gives none (a flat field of 1).

FRAMES: a TIFF stack, a video file or a bag (its /hexapole/camera/image_raw).
Frames of the model's ROI size are tracked as they are; larger ones in an ROI
centred on the bead of each frame. positions.csv has one row per frame:
frame,status,x_m,y_m,z_m,sigma_x_m,sigma_y_m,sigma_z_m,residual with x
along columns and y along rows from the centre of the frame, z relative to
the model's z = 0, the 1-sigma uncertainties of the frame's fits, and the z
misfit per bin (nan where a value is not measured: LOST frames, z of
OUT_OF_RANGE frames).

Bad input (RecordedDataError, a ValueError): a message that names the file
and the problem, exit code 2, and no model or CSV is written.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import math
import sys
from pathlib import Path

import numpy as np

from hexapole_tracker.calibration import build_z_model
from hexapole_bringup.recorded_frames import (RecordedDataError, group_bag_frames, group_pages, is_bag, read_bag, read_frames, read_tiff,
                              read_z_positions)
from hexapole_tracker.tracker import Tracker, TrackerConfig, TrackStatus
from hexapole_tracker.z_model import ZModel
from hexapole_camera.image_sources import ImageSourceError, roi_centred_on_bead
from hexapole_common.sensor_geometry import SensorGeometry
from tqdm import tqdm

CSV_COLUMNS = ("frame", "status", "x_m", "y_m", "z_m", "sigma_x_m", "sigma_y_m", "sigma_z_m", "residual")
IMAGE_TOPIC = "/hexapole/camera/image_raw"  # hexapole_common.ros_conventions.TOPIC_IMAGE (that module needs rclpy)
STAGE_TOPIC = "/hexapole/stage/state"  # hexapole_common.ros_conventions.TOPIC_STAGE_STATE


def add_camera_options(parser: argparse.ArgumentParser) -> None:
    d = TrackerConfig()
    parser.add_argument("--gain-e-per-adu", type=float, default=d.gain_e_per_adu, help=f"camera gain, e-/ADU (default {d.gain_e_per_adu})")
    parser.add_argument("--offset-adu", type=float, default=d.offset_adu, help=f"camera offset, ADU (default {d.offset_adu:g})")
    parser.add_argument("--read-noise-e", type=float, default=d.read_noise_e, help=f"read noise, e- rms (default {d.read_noise_e})")
    parser.add_argument("--saturation-adu", type=float, default=None,
                        help=f"pixels at or above are saturated (default {d.saturation_adu:g} for 16 bit, 255 for 8 bit)")


def tracker_config(args, roi_px: tuple, pixel_size_m: float, dtype, bin_width_px: float | None = None) -> TrackerConfig:
    """The tracker for frames of roi_px (rows, cols) and this dtype, the camera from the options (its sensor: the frames)."""
    bit_depth = 8 if np.dtype(dtype) == np.uint8 else 16
    max_adu = 2**bit_depth - 1
    saturation = args.saturation_adu if args.saturation_adu is not None else min(TrackerConfig().saturation_adu, max_adu)
    if not saturation > args.offset_adu:
        raise RecordedDataError(f"--saturation-adu {saturation:g} must be above --offset-adu {args.offset_adu:g}")
    roi = (int(roi_px[0]), int(roi_px[1]))
    extra = {} if bin_width_px is None else {"bin_width_px": bin_width_px}
    try:
        sensor = SensorGeometry(sensor_px=roi, pixel_size_m=float(pixel_size_m), roi_px=roi, bit_depth=bit_depth,
                                gain_e_per_adu=args.gain_e_per_adu, offset_adu=args.offset_adu, read_noise_e=args.read_noise_e,
                                full_well_e=(float(saturation) - args.offset_adu) * args.gain_e_per_adu)
        return TrackerConfig(sensor=sensor, **extra)
    except ValueError as error:
        raise RecordedDataError(f"camera options: {error}") from None

def _roi_for(path: Path, frame: np.ndarray, roi_px: int):
    """None when the frame is the ROI; else the ROI centred on the bead of the frame."""

    rows, cols = frame.shape
    if (rows, cols) == (roi_px, roi_px):
        return None
    if rows < roi_px or cols < roi_px:
        raise RecordedDataError(f"{path}: frames of {cols} x {rows} px are smaller than the {roi_px} px ROI (--roi-px)")
    try:
        return roi_centred_on_bead(frame, roi_px, roi_px)
    except ImageSourceError as error:
        raise RecordedDataError(f"{path}: {error}") from None


# ---------------------------------------------------------------- calibrate-z --from-stack

def calibration_steps(args) -> tuple[Path, list[tuple[float, list]], dict]:
    """(stack, [(z, frames)] sorted by z, what the stack said) from the calibrate-z --from-stack options."""
    stack = Path(args.from_stack)
    if is_bag(stack):
        if args.z_positions or args.z_step_m is not None:
            raise RecordedDataError(f"{stack}: a bag gives the stage z of each frame itself (no --z-positions / --z-step-m)")
        frames, offsets = read_bag(stack, args.image_topic, args.stage_topic)
        groups = group_bag_frames(stack, frames, offsets, args.settle_s)
        return stack, groups, {"source": "bag", "image_topic": args.image_topic, "stage_topic": args.stage_topic,
                               "settle_s": args.settle_s}
    frames = read_tiff(stack, args.pixel_size_m)
    pages = len(frames.frames)
    if args.z_positions:
        if args.z_step_m is not None or args.z_start_m is not None:
            raise RecordedDataError(f"{stack}: give either --z-positions or --z-start-m with --z-step-m, not both")
        z = read_z_positions(args.z_positions)
    elif args.z_step_m is not None and args.z_start_m is not None:
        if not (math.isfinite(args.z_step_m) and args.z_step_m != 0):
            raise RecordedDataError(f"{stack}: --z-step-m must be finite and not 0")
        per_step = int(args.pages_per_step)
        if per_step < 1 or pages % per_step:
            raise RecordedDataError(f"{stack}: {pages} pages are not a whole number of steps of {per_step} pages (--pages-per-step)")
        z = args.z_start_m + args.z_step_m * np.arange(pages // per_step)
    else:
        raise RecordedDataError(f"{stack}: a TIFF stack needs its stage positions: --z-positions FILE, or --z-start-m and --z-step-m")
    groups = [(zi, [frames.frames[i] for i in pages_of]) for zi, pages_of in group_pages(stack, pages, z)]
    return stack, groups, {"source": "tiff", "pages": pages, "pixel_size_from_file_m": frames.pixel_size_m}


def calibrate_from_stack(args) -> int:
    """calibrate-z --from-stack: the model, written only when everything succeeded; 2 and a message on bad input."""
    output = Path(args.output)
    try:
        stack, groups, described = calibration_steps(args)
        middle = groups[len(groups) // 2][1][0]
        roi = _roi_for(stack, middle, args.roi_px)
        if roi is not None:
            groups = [(z, [roi.crop(f) for f in frames]) for z, frames in groups]
        config = tracker_config(args, (args.roi_px, args.roi_px), args.pixel_size_m, middle.dtype)
        z = [g[0] for g in groups]
        need = max(1, min(args.min_frames, min(len(f) for _, f in groups)))
        try:
            # the flat field where the stack allows it: a stack at one lateral position gives none (1)
            model = build_z_model(Tracker(config), z, [frames for _, frames in groups], min_frames=need,
                                  flat_field_origin_px=(0, 0) if roi is None else (roi.y_px, roi.x_px))
        except ValueError as error:
            raise RecordedDataError(f"{stack}: {error}") from None
    except RecordedDataError as error:
        print(f"calibrate-z: {error}; no model written", file=sys.stderr)
        return 2
    metadata = {
        "source": f"recorded stack {stack} (hexapole_bringup.offline_tools)", **described,
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "pixel_size_m": args.pixel_size_m, "roi_px": [args.roi_px, args.roi_px],
        "roi_on_sensor_px": None if roi is None else [roi.x_px, roi.y_px, roi.width_px, roi.height_px],
        "steps": len(groups), "frames_per_step": [len(f) for _, f in groups],
        "camera": {"gain_e_per_adu": config.gain_e_per_adu, "offset_adu": config.offset_adu,
                   "read_noise_e": config.read_noise_e, "saturation_adu": config.saturation_adu, "bit_depth": config.bit_depth},
    }
    model.save(output, metadata)
    ZModel.load(output)  # what the tracker node will read
    lo, hi = model.range_m
    print(f"wrote {output}: {model.z_m.size} knots {lo * 1e6:+.2f} .. {hi * 1e6:+.2f} um from {stack} "
          f"({sum(len(f) for _, f in groups)} frames), {int(model.valid.sum())} valid bins; thresholds lateral "
          f"{model.max_lateral_chi2.min():.2f}-{model.max_lateral_chi2.max():.2f}, z {model.max_z_chi2.min():.2f}-{model.max_z_chi2.max():.2f}")
    return 0


def add_stack_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--from-stack", metavar="STACK", default=None,
                        help="build the model from a recorded z-stack: a multi-page TIFF or a bag (no simulation)")
    parser.add_argument("--z-positions", metavar="FILE", default=None, help="--from-stack TIFF: one z (m) per line, per page or per group of pages")
    parser.add_argument("--z-start-m", type=float, default=None, help="--from-stack TIFF: z of the first page(s), m")
    parser.add_argument("--z-step-m", type=float, default=None, help="--from-stack TIFF: z step between steps, m")
    parser.add_argument("--pages-per-step", type=int, default=1, help="--from-stack TIFF with --z-step-m: pages at each z (default 1)")
    parser.add_argument("--pixel-size-m", type=float, default=100e-9, help="--from-stack: pixel size at the sample, m (default 100e-9)")
    parser.add_argument("--roi-px", type=int, default=128, help="--from-stack: square ROI of the model, px (default 128)")
    parser.add_argument("--min-frames", type=int, default=10, help="--from-stack: usable frames needed per step (default 10, at most the step's)")
    parser.add_argument("--image-topic", default=IMAGE_TOPIC, help=f"--from-stack bag: image topic (default {IMAGE_TOPIC})")
    parser.add_argument("--stage-topic", default=STAGE_TOPIC, help=f"--from-stack bag: stage offset per frame (default {STAGE_TOPIC})")
    parser.add_argument("--settle-s", type=float, default=0.1, help="--from-stack bag: frame time left out after each stage step, s (default 0.1)")
    add_camera_options(parser)


# ---------------------------------------------------------------- track-stack

def track_frames(tracker: Tracker, frames, path: Path, progress: bool = True):
    """Rows (dicts of CSV_COLUMNS) of every frame; x, y from the centre of the frame."""

    rows_px, cols_px = tracker.config.roi_px
    p = tracker.config.pixel_size_m
    for index, frame in enumerate(tqdm(frames, desc="track-stack", unit="frame", disable=not progress)):
        roi = _roi_for(path, frame, rows_px) if frame.shape != (rows_px, cols_px) else None
        # the ROI's place in the recorded frame: the flat field's coordinates (calibrate_from_stack's crop)
        result = tracker.track(roi.crop(frame) if roi is not None else frame, (0, 0) if roi is None else (roi.y_px, roi.x_px))
        dx = dy = 0.0
        if roi is not None:  # the ROI's centre relative to the frame's centre
            dx = (roi.x_px + (cols_px - 1) / 2 - (frame.shape[1] - 1) / 2) * p
            dy = (roi.y_px + (rows_px - 1) / 2 - (frame.shape[0] - 1) / 2) * p
        lateral = result.status is not TrackStatus.LOST
        yield {"frame": index, "status": result.status.name,
               "x_m": result.x_m + dx if lateral else float("nan"), "y_m": result.y_m + dy if lateral else float("nan"),
               "z_m": result.z_m, "sigma_x_m": result.sigma_x_m if lateral else float("nan"),
               "sigma_y_m": result.sigma_y_m if lateral else float("nan"), "sigma_z_m": result.sigma_z_m,
               "residual": result.z_chi2}


def track_stack_main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="scripts/track-stack", description="Track every frame of a recorded TIFF stack, "
                                     "video or bag with a z model and write positions.csv (columns: " + ",".join(CSV_COLUMNS) + ").")
    parser.add_argument("model", help="z model (.npz from scripts/calibrate-z)")
    parser.add_argument("frames", help="a multi-page TIFF, a video file or a bag")
    parser.add_argument("-o", "--output", required=True, help="CSV file to write")
    parser.add_argument("--image-topic", default=IMAGE_TOPIC, help=f"bag: image topic (default {IMAGE_TOPIC})")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_camera_options(parser)
    args = parser.parse_args(argv)
    try:
        try:
            model = ZModel.load(args.model)
        except (ValueError, OSError) as error:
            raise RecordedDataError(str(error)) from None
        frames = read_frames(args.frames, args.image_topic)
        config = tracker_config(args, model.roi_px, model.pixel_size_m, frames.frames[0].dtype, model.bin_width_px)
        tracker = Tracker(config, model)
        rows = list(track_frames(tracker, frames.frames, Path(args.frames), progress=not args.no_progress))
    except RecordedDataError as error:
        print(f"track-stack: {error}; no CSV written", file=sys.stderr)
        return 2
    with open(args.output, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=CSV_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    counts = {}
    for row in rows:
        counts[row["status"]] = counts.get(row["status"], 0) + 1
    print(f"wrote {args.output}: {len(rows)} frames, " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    return 0


if __name__ == "__main__":
    sys.exit(track_stack_main())
