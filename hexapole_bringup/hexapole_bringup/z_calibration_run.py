"""Z calibration run (paper Sec. III-B), offline on the simulated camera: `scripts/calibrate-z OUT.npz` (its command line: calibrate_z).

`scripts/calibrate-z --from-stack STACK -o OUT.npz` builds it from a recorded
z-stack instead (a TIFF or a bag: hexapole_bringup.offline_tools).

`scripts/calibrate-z --graph OUT.npz` runs it through the ROS graph instead
(hexapole_bringup.graph_calibration: lateral 2-D control, the bead pulled onto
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
frames / positions times. With `lateral_range_m` (`--lateral-range-m`, e.g.
1e-6) the stage also steps the bead laterally, to positions within +-that, and
the calibration measures the sensor's flat field (dust, illumination) from
them (hexapole_tracker.flat_field). No ROS needed.
"""

from __future__ import annotations

import dataclasses
import datetime

import numpy as np

from hexapole_tracker.calibration import build_z_model
from hexapole_tracker.tracker import Tracker, TrackerConfig
from hexapole_tracker.tracker_geometry import tracker_config


def stage_steps_m(half_range_m: float = 9.4e-6, step_m: float = 200e-9) -> np.ndarray:
    """Stage offsets -half_range .. +half_range in steps of step_m (rounded to the nanometre)."""
    n = int(round(half_range_m / step_m))
    return np.round(np.arange(-n, n + 1) * step_m, 12)


def tracker_config_for(camera_config) -> TrackerConfig:
    """The tracker's description of a simulated camera (its SensorGeometry)."""
    return tracker_config(camera_config.sensor)


def calibrate_offline(camera, stage_m, frames_per_step: int = 100, positions: int = 4, wander_m: float = 50e-9,
                      surface_z_m: float = 0.0, seed: int = 0, min_frames: int | None = None, progress=None,
                      blur_m: float = 0.0, lateral_range_m: float = 0.0):
    """The z model of a bead resting at surface_z_m, imaged at each stage offset in stage_m (increasing).

    blur_m: motion blur of each exposure, the std per axis of the displacement between its two substeps
    (0: a still bead; the Brownian bead of a 5 ms exposure moves about 30 nm). lateral_range_m: 0, the bead wanders
    within +-wander_m (the paper's calibration, no flat field); positive: the stage steps it laterally to each of
    `positions` positions per step drawn within +-lateral_range_m (1 um: the calibration measures the sensor's flat
    field, hexapole_tracker.flat_field). The frames are rendered again for the second pass the flat field needs (the same
    seed), not held in memory; progress is then called in both passes."""
    positions = max(1, min(int(positions), int(frames_per_step)))
    per_position = np.diff(np.linspace(0, frames_per_step, positions + 1).round().astype(int))
    if not (np.isfinite(lateral_range_m) and lateral_range_m >= 0):
        raise ValueError(f"lateral_range_m must be finite and >= 0, got {lateral_range_m!r}")
    spread_m = lateral_range_m if lateral_range_m > 0 else wander_m

    class Stacks:  # re-iterable: every pass renders the same frames (its own generator from seed)
        def __iter__(self):
            rng = np.random.default_rng(seed)
            for i, dz in enumerate(stage_m):
                frames = []
                for count in per_position:
                    x, y = rng.uniform(-spread_m, spread_m, 2)
                    position = np.array([x, y, surface_z_m + dz])
                    mu = camera.expected_image_e(position if blur_m == 0 else np.array([position, position + rng.normal(0.0, blur_m, 3)]))
                    frames.extend(camera.sample_frames(mu, int(count), rng))
                if progress:
                    progress(i, dz)
                yield frames

    tracker = Tracker(tracker_config_for(camera.config))
    need = min_frames if min_frames is not None else min(10, int(frames_per_step))
    return build_z_model(tracker, surface_z_m + np.asarray(stage_m), Stacks(), min_frames=need, flat_field=lateral_range_m > 0)


def metadata(camera, stage_m, frames_per_step: int, positions: int, seed: int, lateral_range_m: float = 0.0) -> dict:
    c = camera.config
    return {
        "source": "offline calibration on the simulated camera (hexapole_bringup.z_calibration_run)",
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "pixel_size_m": c.pixel_size_m, "roi_px": list(c.roi_px),
        "step_m": round(float(np.diff(stage_m).min()), 12), "range_m": [float(stage_m[0]), float(stage_m[-1])],
        "frames_per_step": int(frames_per_step), "lateral_positions_per_step": int(positions), "seed": int(seed),
        "lateral_range_m": float(lateral_range_m),
        "image_model": {"camera": c.as_dict(), "optics": dataclasses.asdict(camera.optics.config)},
    }
