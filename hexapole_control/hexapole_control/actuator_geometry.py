"""Geometry of the hexapole actuator (paper Sec. II-B).

Six pole tips P1..P6 sit at +l e_x, -l e_x, +l e_y, -l e_y, +l e_z, -l e_z of
the *actuation* frame, l = 594 um. The microscope's *measurement* frame is the
actuation frame rotated so that (1, 1, 1)/sqrt(3) becomes the optical axis z_m:
``p_m = R p_a`` with the rows of R the measurement axes written in actuation
coordinates. Positions are normalised by l (``p_hat = p / l``).
"""

from __future__ import annotations

import numpy as np

POLE_DISTANCE_M = 594e-6
"""Distance from the workspace centre to each pole tip, metres."""

POLE_DIRECTIONS = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=float
)
"""Unit vectors from the centre to P1..P6, actuation frame (row j is pole j+1)."""

ROTATION_ACTUATION_TO_MEASUREMENT = np.array(
    [
        [2.0 / np.sqrt(6), -1.0 / np.sqrt(6), -1.0 / np.sqrt(6)],
        [0.0, 1.0 / np.sqrt(2), -1.0 / np.sqrt(2)],
        [1.0 / np.sqrt(3), 1.0 / np.sqrt(3), 1.0 / np.sqrt(3)],
    ]
)
"""R with p_m = R p_a; its rows are x_m, y_m, z_m in actuation coordinates."""

MEASUREMENT_FRAME_ID = "hexapole_measurement"
"""frame_id of positions, setpoints and forces on the wire (the microscope's frame)."""


def to_actuation(vector_m: np.ndarray) -> np.ndarray:
    """Rotate vectors (..., 3) from the measurement frame into the actuation frame."""
    return np.asarray(vector_m, dtype=float) @ ROTATION_ACTUATION_TO_MEASUREMENT


def to_measurement(vector_a: np.ndarray) -> np.ndarray:
    """Rotate vectors (..., 3) from the actuation frame into the measurement frame."""
    return np.asarray(vector_a, dtype=float) @ ROTATION_ACTUATION_TO_MEASUREMENT.T


def pole_positions_m(frame: str = "actuation") -> np.ndarray:
    """Pole-tip positions (6, 3) in metres, in the 'actuation' or 'measurement' frame."""
    tips_a = POLE_DISTANCE_M * POLE_DIRECTIONS
    if frame == "actuation":
        return tips_a
    if frame == "measurement":
        return to_measurement(tips_a)
    raise ValueError(f"unknown frame {frame!r}: use 'actuation' or 'measurement'")
