"""The tracker's camera description (TrackerConfig's sensor fields) from the shared SensorGeometry."""

from __future__ import annotations

from .sensor_geometry import SensorGeometry
from .tracker import TrackerConfig


def tracker_config(sensor: SensorGeometry, roi_px=None, **thresholds) -> TrackerConfig:
    """TrackerConfig of this sensor (ROI default: the sensor's tracking ROI; thresholds, e.g. bin_width_px, passed on)."""
    roi = sensor.roi_px if roi_px is None else (int(roi_px[0]), int(roi_px[1]))
    return TrackerConfig(roi_px=tuple(roi), pixel_size_m=sensor.pixel_size_m, bit_depth=sensor.bit_depth,
                         gain_e_per_adu=sensor.gain_e_per_adu, offset_adu=sensor.offset_adu, read_noise_e=sensor.read_noise_e,
                         saturation_adu=sensor.saturation_adu, **thresholds)
