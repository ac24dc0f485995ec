"""Where the next frame's ROI sits on the sensor: on the bead's last tracked position, or a wider search (pure).

Design (docs/tracking.md "A ROI that follows the bead"): the camera (the
simulator's, or hexapole_camera's node for a real one) reads the tracker's
/hexapole/bead/position and centres the tracking ROI on the newest position
with a fresh x, y (TRACKING or LATERAL_ONLY). Its lag is one frame in
lock-step (the position of frame k - 1 places frame k), a few frames for a real
camera: the bead moves at most 0.2 um per 5 ms frame under the controller's
speed limit and about 0.1 um by diffusion, far inside the 8 px edge margin of
the 128 px ROI. The controller's reference is not used: it leads the bead during
a move and says nothing when the trap is lost.

Search: after search_after_lost_frames frames in a row without a fresh x, y
(LOST, OUT_OF_RANGE, or no position at all), the ROI grows to search_roi_px
about the last tracked position (3 x 3 ROIs by default: 38 um, the distance a
free bead diffuses in years), so the tracker can find the bead again well
before the output node's safe-state timeout (50 ms, 10 frames); the first
tracked position returns it to the tracking ROI. Both transitions are
reported (the node logs them) and counted.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hexapole_common.sensor_geometry import Roi, SensorGeometry


@dataclass
class RoiFollower:
    """ROI of the next frame from the stream of tracked positions (measurement frame, metres)."""

    sensor: SensorGeometry = SensorGeometry()
    search_roi_px: tuple = (384, 384)
    search_after_lost_frames: int = 2
    centre_m: np.ndarray = field(default_factory=lambda: np.zeros(2))  # where the bead was last seen (start: the origin)
    lost_frames: int = 0  # positions in a row without a fresh x, y
    searches: int = 0  # searches started
    searching: bool = False

    def __post_init__(self) -> None:
        self.search_roi_px = tuple(int(v) for v in self.search_roi_px)
        if len(self.search_roi_px) != 2 or min(self.search_roi_px) < min(self.sensor.roi_px):
            raise ValueError(f"search_roi_px {self.search_roi_px} must be two integers at least the tracking ROI {self.sensor.roi_px}")
        if int(self.search_after_lost_frames) < 1:
            raise ValueError("search_after_lost_frames must be >= 1")
        self.centre_m = np.asarray(self.centre_m, dtype=float)[:2].copy()

    def update(self, fresh_xy: bool, position_m=None) -> str | None:
        """One position of the tracker: fresh_xy when its x, y were measured in this frame (TRACKING, LATERAL_ONLY).

        Returns a message when the ROI changes mode (search started, bead found again), else None.
        """
        xy = None if position_m is None else np.asarray(position_m, dtype=float)[:2]
        if fresh_xy and xy is not None and np.all(np.isfinite(xy)):
            self.centre_m = xy.copy()
            self.lost_frames = 0
            if self.searching:
                self.searching = False
                return f"bead found again at ({xy[0] * 1e6:+.2f}, {xy[1] * 1e6:+.2f}) um: back to the {self._shape(False)} px ROI"
            return None
        self.lost_frames += 1
        if not self.searching and self.lost_frames >= self.search_after_lost_frames:
            self.searching = True
            self.searches += 1
            return (f"bead lost for {self.lost_frames} frames: searching a {self._shape(True)} px ROI about "
                    f"({self.centre_m[0] * 1e6:+.2f}, {self.centre_m[1] * 1e6:+.2f}) um (search {self.searches})")
        return None

    def _shape(self, search: bool) -> tuple[int, int]:
        rows, cols = self.sensor.sensor_px
        shape = self.search_roi_px if search else self.sensor.roi_px
        return min(shape[0], rows), min(shape[1], cols)

    def roi(self) -> Roi:
        """The ROI of the next frame: the tracking ROI about the bead, or the search ROI; always on the sensor."""
        return self.sensor.roi_about(self.centre_m, self._shape(self.searching))
