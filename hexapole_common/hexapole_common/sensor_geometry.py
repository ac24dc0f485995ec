"""The camera sensor and its regions of interest: one description shared by the simulated camera,
the camera node and the tracker (pure, no rclpy).

Geometry (paper Sec. III-C: a field of about 200 um seen through the 60x objective):
the sensor has sensor_px = (rows, cols) pixels of pixel_size_m at the sample; its
centre ((rows - 1) / 2, (cols - 1) / 2) images the workspace origin; x runs along
columns, y along rows, both in metres in the measurement frame:
    col = x / pixel_size_m + (cols - 1) / 2,   row = y / pixel_size_m + (rows - 1) / 2.
A ROI (sensor_msgs/CameraInfo.roi: x_offset, y_offset, width, height) is the
window of the sensor a frame holds; a position measured in a ROI image relative
to the ROI's centre ((width - 1) / 2, (height - 1) / 2), as the tracker reports
it, is mapped to the measurement frame by adding the ROI centre's position
(roi_centre_m).

Camera counts: photoelectrons e = (ADU - offset_adu) * gain_e_per_adu; read
noise read_noise_e rms; the full well full_well_e clips; bit_depth 16 (mono16)
or 8 (mono8).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from hexapole_common.image_format import mono_format


@dataclass(frozen=True)
class Roi:
    """Region of interest in sensor pixels: top-left column x_px, row y_px, width and height (CameraInfo.roi)."""

    x_px: int
    y_px: int
    width_px: int
    height_px: int

    @classmethod
    def from_values(cls, values) -> "Roi | None":
        """[x, y, width, height]; all zero: the whole frame (None). ValueError for anything else."""
        values = list(values)
        if len(values) != 4 or any(int(v) != v for v in values):
            raise ValueError(f"roi_px must be four integers [x, y, width, height], got {values!r}")
        x, y, width, height = (int(v) for v in values)
        if (x, y, width, height) == (0, 0, 0, 0):
            return None
        if x < 0 or y < 0 or width < 1 or height < 1:
            raise ValueError(f"roi_px {values!r}: x and y must be >= 0, width and height >= 1")
        return cls(x, y, width, height)

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the ROI's image."""
        return self.height_px, self.width_px

    def is_inside(self, size_px) -> bool:
        """True when the ROI lies on a frame of size_px = (rows, cols)."""
        rows, cols = size_px
        return self.x_px >= 0 and self.y_px >= 0 and self.x_px + self.width_px <= cols and self.y_px + self.height_px <= rows

    def check_inside(self, size_px) -> None:
        """ValueError with the reason unless the ROI lies on a frame of size_px = (rows, cols)."""
        if not self.is_inside(size_px):
            rows, cols = size_px
            raise ValueError(f"ROI x {self.x_px}, y {self.y_px}, {self.width_px} x {self.height_px} px reaches outside "
                             f"the {cols} x {rows} px frame (width x height)")

    def crop(self, frame: np.ndarray) -> np.ndarray:
        return frame[self.y_px:self.y_px + self.height_px, self.x_px:self.x_px + self.width_px]


@dataclass(frozen=True)
class ImageWindow:
    """Where an image lies on the sensor, from its CameraInfo: the ROI, the sensor's centre (cx, cy, px) and pixel size."""

    roi: Roi
    centre_px: tuple  # (cx, cy): the sensor pixel that images the measurement origin
    pixel_size_m: float

    def to_measurement_m(self, x_roi_m: float, y_roi_m: float) -> tuple[float, float]:
        """x, y in the measurement frame of a position measured relative to the image's centre ((n - 1) / 2 px)."""
        u = self.roi.x_px + (self.roi.width_px - 1) / 2 + x_roi_m / self.pixel_size_m
        v = self.roi.y_px + (self.roi.height_px - 1) / 2 + y_roi_m / self.pixel_size_m
        return (u - self.centre_px[0]) * self.pixel_size_m, (v - self.centre_px[1]) * self.pixel_size_m


@dataclass(frozen=True)
class SensorGeometry:
    """The camera's sensor, pixel scale, tracking ROI size and counts (SI units; docs/tracking.md "Camera").

    Defaults: a 2048 x 2048 sCMOS sensor at 100 nm per pixel at the sample (a 6.5 um pixel behind the
    paper's 60x objective is 108 nm; 100 nm keeps the z models made so far valid), so a field of
    204.8 um, about the paper's 200 um; a 128 x 128 px tracking ROI (12.8 um, holds the rings out to
    |z| = 9 um); 16 bits, 0.5 e-/ADU, offset 100 ADU, read noise 1.6 e- rms, full well 30000 e-.
    """

    sensor_px: tuple = (2048, 2048)  # rows, cols
    pixel_size_m: float = 100e-9
    roi_px: tuple = (128, 128)  # rows, cols of the tracking ROI
    bit_depth: int = 16
    gain_e_per_adu: float = 0.5
    offset_adu: float = 100.0
    read_noise_e: float = 1.6
    full_well_e: float = 30000.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "sensor_px", _pair("sensor_px", self.sensor_px, 16))
        object.__setattr__(self, "roi_px", _pair("roi_px", self.roi_px, 16))
        for name in ("pixel_size_m", "gain_e_per_adu", "full_well_e"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"SensorGeometry.{name} must be finite and positive, got {value!r}")
        if not (np.isfinite(self.read_noise_e) and self.read_noise_e >= 0 and np.isfinite(self.offset_adu) and self.offset_adu >= 0):
            raise ValueError("read_noise_e and offset_adu must be finite and non-negative")
        mono_format(self.bit_depth)  # ValueError unless 8 or 16
        if self.roi_px[0] > self.sensor_px[0] or self.roi_px[1] > self.sensor_px[1]:
            raise ValueError(f"roi_px {self.roi_px} is larger than the sensor {self.sensor_px}")

    # --- counts -------------------------------------------------------------------------
    @property
    def max_adu(self) -> int:
        return 2**self.bit_depth - 1

    @property
    def dtype(self) -> type:
        return mono_format(self.bit_depth)[1]

    @property
    def encoding(self) -> str:
        """The sensor_msgs/Image encoding of the frames."""
        return mono_format(self.bit_depth)[0]

    @property
    def saturation_adu(self) -> float:
        """The ADU of a full well (pixels at or above it are clipped), at most the bit depth's maximum."""
        return min(self.full_well_e / self.gain_e_per_adu + self.offset_adu, float(self.max_adu))

    # --- geometry -----------------------------------------------------------------------
    @property
    def field_half_width_m(self) -> np.ndarray:
        """(x, y) half widths of the sensor's field at the sample, metres (102.4 um by default)."""
        return np.array([self.sensor_px[1], self.sensor_px[0]], dtype=float) * self.pixel_size_m / 2

    @property
    def trackable_half_width_m(self) -> np.ndarray:
        """(x, y) half widths of the region where a tracking ROI centred on the bead lies on the sensor, metres."""
        rows, cols = self.sensor_px
        return np.array([cols - self.roi_px[1], rows - self.roi_px[0]], dtype=float) * self.pixel_size_m / 2

    def sensor_rc(self, position_m) -> tuple[float, float]:
        """(row, col) on the sensor of the measurement-frame position (x, y[, z]) in metres."""
        rows, cols = self.sensor_px
        return (float(position_m[1]) / self.pixel_size_m + (rows - 1) / 2,
                float(position_m[0]) / self.pixel_size_m + (cols - 1) / 2)

    def window(self, roi: Roi) -> ImageWindow:
        """The ImageWindow of a ROI of this sensor (its centre images the measurement origin)."""
        rows, cols = self.sensor_px
        return ImageWindow(roi, ((cols - 1) / 2, (rows - 1) / 2), self.pixel_size_m)

    def roi_centre_m(self, roi: Roi) -> np.ndarray:
        """(x, y) in metres of the ROI's centre ((width - 1) / 2, (height - 1) / 2 px) in the measurement frame."""
        return np.array(self.window(roi).to_measurement_m(0.0, 0.0))

    def roi_about(self, position_m, shape_px=None) -> Roi:
        """The ROI of shape_px (rows, cols; default roi_px) whose centre is nearest the position, moved onto the sensor.

        Near the sensor's edge the ROI stops at the edge (the bead is then off its centre); a
        shape larger than the sensor is cut to the sensor.
        """
        rows, cols = self.sensor_px
        height, width = self.roi_px if shape_px is None else (int(shape_px[0]), int(shape_px[1]))
        height, width = min(height, rows), min(width, cols)
        row, col = self.sensor_rc(position_m)
        if not (math.isfinite(row) and math.isfinite(col)):
            row, col = (rows - 1) / 2, (cols - 1) / 2
        x = int(np.clip(math.floor(col - (width - 1) / 2 + 0.5), 0, cols - width))
        y = int(np.clip(math.floor(row - (height - 1) / 2 + 0.5), 0, rows - height))
        return Roi(x, y, width, height)

    def centred_roi(self) -> Roi:
        """The tracking ROI about the sensor's centre (the workspace origin)."""
        return self.roi_about((0.0, 0.0))


def _pair(name: str, values, minimum: int) -> tuple[int, int]:
    values = tuple(values)
    if len(values) != 2 or any(int(v) != v or v < minimum for v in values):
        raise ValueError(f"{name} must be two integers >= {minimum} (rows, cols), got {values!r}")
    return int(values[0]), int(values[1])


SENSOR_PARAMETERS = {
    "sensor_px": ("sensor rows, cols (pixels)", lambda g: list(g.sensor_px)),
    "pixel_size_m": ("pixel size at the sample, m", lambda g: g.pixel_size_m),
    "roi_px": ("tracking ROI rows, cols (pixels; the z model's ROI)", lambda g: list(g.roi_px)),
    "bit_depth": ("bit depth: 16 (mono16) or 8 (mono8)", lambda g: g.bit_depth),
    "gain_e_per_adu": ("gain, photoelectrons per ADU", lambda g: g.gain_e_per_adu),
    "offset_adu": ("offset, ADU", lambda g: g.offset_adu),
    "read_noise_e": ("read noise, e- rms", lambda g: g.read_noise_e),
    "full_well_e": ("full well, e-", lambda g: g.full_well_e),
}
"""The SensorGeometry fields as node parameters: name -> (description, default from a geometry)."""


def sensor_parameter_defaults(prefix: str = "", geometry: SensorGeometry = SensorGeometry()) -> tuple[dict, dict]:
    """(DEFAULTS, DESCRIPTIONS) entries of the sensor parameters, each name with the prefix (e.g. 'camera_')."""
    defaults = {prefix + name: default(geometry) for name, (_, default) in SENSOR_PARAMETERS.items()}
    descriptions = {prefix + name: f"camera sensor: {text}" for name, (text, _) in SENSOR_PARAMETERS.items()}
    return defaults, descriptions


def sensor_from_parameters(params: dict, prefix: str = "") -> SensorGeometry:
    """The SensorGeometry of the node parameters written by sensor_parameter_defaults (ValueError for refused values)."""
    return SensorGeometry(
        sensor_px=tuple(int(v) for v in params[prefix + "sensor_px"]), pixel_size_m=float(params[prefix + "pixel_size_m"]),
        roi_px=tuple(int(v) for v in params[prefix + "roi_px"]), bit_depth=int(params[prefix + "bit_depth"]),
        gain_e_per_adu=float(params[prefix + "gain_e_per_adu"]), offset_adu=float(params[prefix + "offset_adu"]),
        read_noise_e=float(params[prefix + "read_noise_e"]), full_well_e=float(params[prefix + "full_well_e"]),
    )
