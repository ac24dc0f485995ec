"""Parameters of the simulator and the plant they build (pure, no rclpy)."""

from __future__ import annotations

import numpy as np

from hexapole_control.actuator_geometry import MEASUREMENT_FRAME_ID
from hexapole_control.bead import BeadProperties

from hexapole_common.roi_follower import RoiFollower
from hexapole_common.sensor_geometry import SensorGeometry, sensor_from_parameters, sensor_parameter_defaults

from .actuator_truth import ActuatorTruth
from .late_frames import LateFrames
from .plant import DEFAULT_COVERSLIP_Z_M, BeadPlant, PlantConfig
from .camera import CameraConfig
from .image_backend import CameraBackend

LOCKSTEP, REALTIME = "lockstep", "realtime"
POSITION_BACKEND, CAMERA_BACKEND = "position", "camera"
CAMERA_PREFIX = "camera_"
SENSOR_DEFAULTS, SENSOR_DESCRIPTIONS = sensor_parameter_defaults(CAMERA_PREFIX)

DEFAULTS = {
    "time_mode": LOCKSTEP,
    "seed": 0,
    "sample_time_s": 0.005,
    "substeps": 2,
    "exposure_time_s": 0.005,
    "measurement_delay_steps": 2,
    "measurement_noise_m": (3e-9, 3e-9, 8e-9),
    "buoyancy": True,
    "coverslip_z_m": DEFAULT_COVERSLIP_Z_M,
    "bead_radius_m": 1.4e-6,
    "bead_density_kg_m3": 1400.0,
    "viscosity_pa_s": 1.0e-3,
    "temperature_k": 293.0,
    "force_gain_n": 0.53e-12,
    "reference_current_a": 1.2,
    "saturation_knee_a": 4.5,
    "saturation_slope": 0.3,
    "initial_position_m": (0.0, 0.0, 0.0),
    "start_time_s": 1.0,
    "answer_timeout_s": 2.0,
    "input_timeout_s": 0.05,
    "max_ticks": 0,
    "graph_wait_s": 60.0,
    "lockstep_sessions": 0,
    "hold_timeout_s": 30.0,
    "min_position_subscribers": 2,
    "min_applied_subscribers": 1,
    "frame_id": MEASUREMENT_FRAME_ID,
    "measurement_backend": POSITION_BACKEND,
    "min_image_subscribers": 1,
    "camera_frame_id": "hexapole_camera",
    **SENSOR_DEFAULTS,
    "camera_background_e": 7000.0,
    "camera_roi_follows_bead": True,
    "camera_search_roi_px": (384, 384),
    "camera_search_after_lost_frames": 2,
    "camera_renderer": "table",
    "camera_render_ahead": True,
    "late_frame_pattern": (0,),
    "late_frame_probabilities": (0.0, 0.0),
    "lost_frames_start_tick": 0,
    "lost_frames_count": 0,
}
DESCRIPTIONS = {
    "lost_frames_start_tick": "lock-step, position backend: the first tick whose frame is published LOST (with lost_frames_count)",
    "lost_frames_count": "lock-step, position backend: this many frames from lost_frames_start_tick on are published LOST "
                         "(a tracker that lost the bead: no command, the coil output holds, then its safe state); 0: none",
    "late_frame_pattern": "lock-step: extra delay (0, 1 or 2 ticks) of the frame handed over at each tick, repeated as a cycle, "
                          "e.g. [0, 0, 0, 0, 1]: every fifth frame one tick late (late_frames.py); [0]: none",
    "late_frame_probabilities": "lock-step, when late_frame_pattern is all 0: probabilities (p1, p2) that a tick's frame is one or two "
                                "ticks late, drawn i.i.d. from the seed's own stream",
    "time_mode": "'lockstep' (this node owns /clock, one sample per answered frame) or 'realtime' (wall clock)",
    "seed": "random seed of the Brownian motion and measurement noise",
    "sample_time_s": "camera frame period t_s, s",
    "substeps": "integration substeps per sample (even)",
    "exposure_time_s": "exposure per frame, centred half a tick out of phase with control, s (0 = point sample)",
    "measurement_delay_steps": "frames between exposure centre and control tick (2: exposure, transfer, processing)",
    "measurement_noise_m": "std of the Gaussian measurement noise per axis (x, y, z), m",
    "buoyancy": "apply the bead's buoyant weight along -z",
    "coverslip_z_m": "surface of the coverslip (a hard wall for the bead), plant frame, m: the bead centre stays at or above it "
                     "plus bead_radius_m; the default is far below the working range; the z calibration puts it at -bead_radius_m",
    "bead_radius_m": "bead radius, m",
    "bead_density_kg_m3": "bead density, kg/m^3",
    "viscosity_pa_s": "fluid viscosity, Pa s",
    "temperature_k": "temperature, K",
    "force_gain_n": "true force gain k_Ihat at reference_current_a, N",
    "reference_current_a": "current at which force_gain_n holds, A",
    "saturation_knee_a": "yoke flux is linear up to this summed |coil current|, A (4.5 A: I_max = 1.5 A under the default bias)",
    "saturation_slope": "differential flux per summed ampere beyond the knee, relative to below it (0..1]",
    "initial_position_m": "bead position at start, m",
    "start_time_s": "simulated time of tick 0 (lock-step), s",
    "answer_timeout_s": "lock-step: wall time to wait for the applied current before a missed deadline, s (a run with a missed "
                        "deadline is no longer reproducible from its seed: long enough for any stall of a busy machine)",
    "input_timeout_s": "applied currents older than this (simulated time) count as zero, s",
    "max_ticks": "stop after this many ticks (0: run until shut down)",
    "graph_wait_s": "lock-step: wall time to wait for the controller and output node to appear, s",
    "lockstep_sessions": "lock-step starts only once this many sessions have announced their first hold on "
                         "/hexapole/lockstep/hold (an experiment session: 1), so that their first action is exact too",
    "hold_timeout_s": "lock-step: wall time one tick may wait for a session's hold to move on (the session carries out its "
                      "actions meanwhile); then the hold is dropped, logged and counted as a missed action, s",
    "min_position_subscribers": "lock-step starts once this many subscribers see the bead position (controller, output node, plus any recorder)",
    "min_applied_subscribers": "lock-step also waits for this many subscribers of the applied currents (this node, plus any recorder; "
                               "the controller's own is not counted)",
    "frame_id": "frame of the published positions",
    "measurement_backend": "'position' (exposure average plus Gaussian noise as BeadPosition) or 'camera' (sensor_msgs/Image for the tracker)",
    "min_image_subscribers": "camera backend, lock-step: also wait for this many image subscribers (the tracker, plus any recorder)",
    "camera_frame_id": "camera backend: frame_id of the images and camera info",
    **{name: f"camera backend: {text}" for name, text in SENSOR_DESCRIPTIONS.items()},
    "camera_background_e": "camera backend: photoelectrons per pixel per frame away from the bead",
    "camera_roi_follows_bead": "camera backend: centre each frame's ROI on the tracker's last position (false: fixed about the origin)",
    "camera_search_roi_px": "camera backend: rows, columns of the wider ROI that searches for a lost bead",
    "camera_search_after_lost_frames": "camera backend: frames in a row without a tracked position before the search starts",
    "camera_render_ahead": "camera backend: render the next frame while the tracker, controller and output work on this one "
                           "(lock-step: as soon as the tracker's answer places its ROI; real time: at the end of each tick, so that "
                           "the next tick publishes at once; needs measurement_delay_steps >= 2 and no late frames); false renders "
                           "each frame at its own tick",
    "camera_renderer": "camera backend: 'table' (precomputed pixel profiles, about 0.6 ms per frame) or 'reference' "
                       "(the optics at every frame with Poisson noise at every pixel, about 4 ms: the earlier renderer, for comparisons)",
}
# (lowest, highest) declared as Floating/IntegerRange (ros2 param describe); every parameter is read-only:
# the simulator reads them once at start.
RANGES = {
    "seed": (0, 2**63 - 1), "sample_time_s": (1e-6, 10.0), "substeps": (1, 1000), "exposure_time_s": (0.0, 10.0),
    "measurement_delay_steps": (0, 20), "bead_radius_m": (1e-9, 1e-3), "bead_density_kg_m3": (0.0, 1e5),
    "viscosity_pa_s": (1e-6, 10.0), "temperature_k": (1.0, 1000.0), "force_gain_n": (0.0, 1e-6),
    "reference_current_a": (1e-3, 100.0), "saturation_knee_a": (0.0, 1000.0), "saturation_slope": (0.0, 1.0),
    "answer_timeout_s": (0.0, 3600.0), "input_timeout_s": (0.0, 3600.0), "max_ticks": (0, 2**63 - 1),
    "graph_wait_s": (0.0, 86400.0), "camera_pixel_size_m": (1e-9, 1e-3),
    "lost_frames_start_tick": (0, 2**63 - 1), "lost_frames_count": (0, 2**63 - 1),
}
READ_ONLY = set(DEFAULTS)


def camera_sensor(params: dict) -> SensorGeometry:
    """The simulated camera's sensor from the camera_* parameters (ValueError for refused values)."""
    return sensor_from_parameters(params, CAMERA_PREFIX)


def make_roi_follower(params: dict) -> RoiFollower:
    """The ROI placement of the simulated camera: starts about the workspace origin (the frame's origin, not the bead's truth)."""
    return RoiFollower(camera_sensor(params), tuple(int(v) for v in params["camera_search_roi_px"]),
                       int(params["camera_search_after_lost_frames"]))


def make_camera_backend(params: dict):
    """The camera backend these parameters describe (its noise has its own stream of the seed)."""

    reference = params["camera_renderer"] == "reference"
    config = CameraConfig(camera_sensor(params), background_e=float(params["camera_background_e"]), frame_rate_hz=1.0 / params["sample_time_s"],
                          renderer=params["camera_renderer"], poisson_below_e=np.inf if reference else CameraConfig.poisson_below_e,
                          exposure_time_s=params["exposure_time_s"] if params["exposure_time_s"] > 0 else params["sample_time_s"])
    return CameraBackend(seed=int(params["seed"]), config=config)


def make_late_frames(params: dict) -> LateFrames:
    """Which frames the simulator hands over late (ValueError for refused values)."""
    pattern = tuple(int(x) for x in params["late_frame_pattern"])
    return LateFrames(pattern if any(pattern) else (), tuple(params["late_frame_probabilities"]), int(params["seed"]))


def make_plant(params: dict, batch: int = 1) -> BeadPlant:
    """The plant these parameters describe (ValueError for refused values)."""
    config = PlantConfig(
        sample_time_s=params["sample_time_s"], substeps=int(params["substeps"]), exposure_time_s=params["exposure_time_s"],
        measurement_delay_steps=int(params["measurement_delay_steps"]), measurement_noise_m=tuple(params["measurement_noise_m"]),
        buoyancy=bool(params["buoyancy"]), coverslip_z_m=float(params["coverslip_z_m"]),
    )
    bead = BeadProperties(params["bead_radius_m"], params["bead_density_kg_m3"], params["viscosity_pa_s"], params["temperature_k"])
    actuator = ActuatorTruth(params["force_gain_n"], params["reference_current_a"], params["saturation_knee_a"], params["saturation_slope"])
    return BeadPlant(config, bead, actuator, batch=batch, seed=int(params["seed"]), initial_position_m=tuple(params["initial_position_m"]))
