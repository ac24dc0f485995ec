"""Moves across the field of view, through images (issue 10): from the origin to three far targets in turn, each held,
and the full-range z model the bead is tracked with there. One definition for tests/integration/test_field_of_view.py
and benchmark-lost-frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hexapole_sim.camera import BeadCamera
from hexapole_bringup.experiment import shaped_speed_m_per_s
from hexapole_bringup.graph_session import Action
from hexapole_bringup.z_calibration_run import calibrate_offline, stage_steps_m

FAR_TARGETS_UM = ((20.0, 0.0, 0.0), (-20.0, 15.0, 5.0), (45.0, -45.0, -8.0))  # x, y, z in um, visited in this order
SETTLE_S = 0.6  # after each move, before its hold


def far_hold_actions(hold_s: float, targets_um=FAR_TARGETS_UM) -> tuple[list[Action], float]:
    """The session actions and the plan's duration (s): at 0 s the controller's setpoint_max_speed_m_per_s is set to
    shaped_speed_m_per_s() (half the force capacity's speed, as every experiment), from 0.3 s each target in turn, the
    next one after the move (distance / speed) plus SETTLE_S plus hold_s (s)."""
    speed = shaped_speed_m_per_s()
    actions, at, previous = [Action(0.0, {"setpoint_max_speed_m_per_s": speed})], 0.3, np.zeros(3)
    for target in targets_um:
        target_m = np.array(target) * 1e-6
        actions.append(Action(at, setpoint_m=tuple(target_m)))
        at += np.linalg.norm(target_m - previous) / speed + SETTLE_S + hold_s
        previous = target_m
    return actions, at


def save_full_range_z_model(path: str | Path, source: str) -> Path:
    """Calibrate offline a z model over +-9.4 um (the workspace's axial range), 6 frames per 200 nm step, each at its own
    position and with the 30 nm motion blur of a Brownian bead (the loop's blurred frames must be within what the
    calibration saw), and save it to path with {"source": source}."""
    calibrate_offline(BeadCamera(), stage_steps_m(9.4e-6), frames_per_step=6, positions=6, seed=5, blur_m=30e-9).save(
        path, {"source": source})
    return Path(path)
