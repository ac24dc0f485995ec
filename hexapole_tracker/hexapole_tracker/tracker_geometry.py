"""The tracker's camera description (TrackerConfig's sensor fields) from the shared SensorGeometry."""

from __future__ import annotations

from hexapole_common.sensor_geometry import SensorGeometry
from .tracker import TrackerConfig
from .z_model import ZModel


def tracker_config(sensor: SensorGeometry, roi_px=None, **thresholds) -> TrackerConfig:
    """TrackerConfig of this sensor (ROI default: the sensor's tracking ROI; thresholds, e.g. bin_width_px, passed on)."""
    return TrackerConfig(sensor=sensor, roi_px=None if roi_px is None else (int(roi_px[0]), int(roi_px[1])), **thresholds)

Z_MARGIN_M = 0.3e-6
"""Setpoints stay this far inside the z model's range: about 5 stds of the held bead's z, so that its frames are not OUT_OF_RANGE."""
LATERAL_MARGIN_M = 1.0e-6
"""and this far inside the region where a tracking ROI centred on the bead lies on the sensor."""


def measurable_limits(sensor: SensorGeometry, z_model_path: str | None) -> tuple[tuple, tuple]:
    """(field_of_view_half_width_m (x, y), z_range_m (lo, hi)) of the controller's setpoint gate for this camera and z model.

    ValueError when the z model cannot be read; without one, z is not limited here ((0, 0))."""
    lateral = tuple(float(v) - LATERAL_MARGIN_M for v in sensor.trackable_half_width_m)
    if not z_model_path:
        return lateral, (0.0, 0.0)

    lo, hi = ZModel.load(z_model_path).range_m
    return lateral, (lo + Z_MARGIN_M, hi - Z_MARGIN_M)
