"""Validation of setpoints: finite, inside the workspace box, in the measurement frame, and (through images)
where the camera can track the bead: inside its field of view and the z model's range."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .actuator_geometry import MEASUREMENT_FRAME_ID

DEFAULT_WORKSPACE_HALF_WIDTH_M = (50e-6, 50e-6, 9e-6)
"""Half widths of the allowed setpoint box (lateral +-50 um, axial +-9 um), metres."""


@dataclass
class SetpointGate:
    """Keeps the last valid setpoint; refuses and counts invalid ones."""

    workspace_half_width_m: tuple = DEFAULT_WORKSPACE_HALF_WIDTH_M
    frame_id: str = MEASUREMENT_FRAME_ID
    setpoint_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rejected: int = 0
    field_of_view_half_width_m: tuple = (0.0, 0.0)  # x, y where the camera tracks the bead; 0: no limit of the camera's
    z_range_m: tuple = (0.0, 0.0)  # [lo, hi] the z model measures, less a margin; lo == hi: no limit of a z model's

    def offer(self, point_m, frame_id: str) -> str | None:
        """Take a new setpoint (metres); returns None when accepted, else the reason it was refused."""
        point = np.asarray(point_m, dtype=float)
        reason = None
        if frame_id not in (self.frame_id, ""):
            reason = f"frame_id {frame_id!r} is not {self.frame_id!r}"
        elif point.shape != (3,) or not np.all(np.isfinite(point)):
            reason = f"non-finite setpoint {point.tolist()}"
        elif np.any(np.abs(point) > np.asarray(self.workspace_half_width_m)):
            reason = f"setpoint {point.tolist()} m outside the workspace box +-{list(self.workspace_half_width_m)} m"
        elif any(0 < h < abs(v) for h, v in zip(self.field_of_view_half_width_m, point[:2])):
            reason = (f"setpoint {point.tolist()} m outside the camera's field of view: the bead is tracked within "
                      f"+-{list(self.field_of_view_half_width_m)} m in x, y")
        elif self.z_range_m[0] < self.z_range_m[1] and not self.z_range_m[0] <= point[2] <= self.z_range_m[1]:
            reason = (f"setpoint {point.tolist()} m outside the z model's range: z is measured in "
                      f"[{self.z_range_m[0]:.4g}, {self.z_range_m[1]:.4g}] m")
        if reason is not None:
            self.rejected += 1
            return reason
        self.setpoint_m = point
        return None
