"""A GenICam camera's own region of interest (pure: any object with GenICam feature nodes, no harvesters import).

A camera that reads only its ROI off the sensor (SFNC features Width, Height,
OffsetX, OffsetY) moves fewer bytes and can run faster than one whose whole
frame is cut in software. `GenicamRoi` programs that ROI through a node map
(harvesters' `remote_device.node_map`: attributes whose `.value` reads and
writes the feature, with `.inc` its step):

- the sensor's size comes from SensorWidth / SensorHeight, or WidthMax /
  HeightMax read with both offsets at zero;
- an ROI is aligned to the camera's steps (`aligned`): its size must be a
  multiple of the Width / Height step (refused otherwise), its offsets are
  rounded to the nearest OffsetX / OffsetY step and kept on the sensor;
- every change is written with acquisition stopped (`apply(roi, stop, start)`),
  because SFNC makes Width and Height, and many cameras also the offsets,
  read-only while streaming, and because a restart empties the frame queue: every
  frame fetched afterwards was exposed with the new ROI, so no frame is attributed
  to the wrong window (GenTL's per-buffer offsets are optional, not relied on);
- a restart costs frames, so a following ROI moves only when the bead is more
  than `hysteresis_px` off its centre, or when its size changes (`needs_move`).

A camera without OffsetX / OffsetY is refused with the reason
(ImageSourceError); its ROI can still be cut in software from whole frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from hexapole_common.sensor_geometry import Roi

ROI_FEATURES = ("Width", "Height", "OffsetX", "OffsetY")


class GenicamRoiError(ValueError):
    """The camera cannot take this ROI (missing feature, a size off its step, a write it refused)."""


def _node(node_map: Any, name: str):
    node = getattr(node_map, name, None)
    if node is None:
        return None
    try:
        _ = node.value  # an unreadable node counts as missing
    except Exception:
        return None
    return node


def _first_node(node_map: Any, *names: str):
    for name in names:
        node = _node(node_map, name)
        if node is not None:
            return node
    return None


def _step(node) -> int:
    try:
        return max(1, int(getattr(node, "inc", 1) or 1))
    except Exception:
        return 1


def needs_move(current: Roi | None, wanted: Roi, hysteresis_px: int) -> bool:
    """True when the camera's ROI should be reprogrammed: none yet, another size, or its centre more than
    hysteresis_px (in x or y) from the wanted one's."""
    if current is None or current.shape != wanted.shape:
        return True
    return abs(current.x_px - wanted.x_px) > hysteresis_px or abs(current.y_px - wanted.y_px) > hysteresis_px


@dataclass
class GenicamRoi:
    """The ROI features of one camera: its sensor (rows, cols), the steps of size and offsets, the ROI set last."""

    node_map: Any
    sensor_px: tuple[int, int]
    size_step_px: tuple[int, int]  # (Height.inc, Width.inc)
    offset_step_px: tuple[int, int]  # (OffsetY.inc, OffsetX.inc)
    current: Roi | None = None
    writes: int = 0  # ROIs programmed

    @classmethod
    def from_node_map(cls, node_map: Any, camera: str = "the camera") -> "GenicamRoi":
        """Read the features with acquisition stopped; GenicamRoiError naming what is missing."""
        nodes = {name: _node(node_map, name) for name in ROI_FEATURES}
        missing = [name for name, node in nodes.items() if node is None]
        if missing:
            raise GenicamRoiError(f"{camera} has no {' / '.join(missing)} feature: it cannot read a region of interest off its "
                                  "sensor (hardware_roi); set hardware_roi false to cut the ROI from whole frames in software")
        for name in ("OffsetX", "OffsetY"):
            _write(nodes[name], 0, name, camera)
        rows, cols = _first_node(node_map, "SensorHeight", "HeightMax"), _first_node(node_map, "SensorWidth", "WidthMax")
        if rows is None or cols is None:
            rows_px = int(getattr(nodes["Height"], "max", 0) or nodes["Height"].value)
            cols_px = int(getattr(nodes["Width"], "max", 0) or nodes["Width"].value)
        else:
            rows_px, cols_px = int(rows.value), int(cols.value)
        return cls(node_map, (rows_px, cols_px), (_step(nodes["Height"]), _step(nodes["Width"])),
                   (_step(nodes["OffsetY"]), _step(nodes["OffsetX"])))

    def aligned(self, roi: Roi) -> Roi:
        """The ROI the camera can take nearest `roi`: the same size (a multiple of the size steps, else refused), offsets on
        their steps, on the sensor."""
        rows, cols = self.sensor_px
        (h_step, w_step), (y_step, x_step) = self.size_step_px, self.offset_step_px
        if roi.width_px % w_step or roi.height_px % h_step:
            raise GenicamRoiError(f"ROI {roi.width_px} x {roi.height_px} px: the camera's width and height go in steps of "
                                  f"{w_step} and {h_step} px; choose an ROI size that is a multiple of them")
        if roi.width_px > cols or roi.height_px > rows:
            raise GenicamRoiError(f"ROI {roi.width_px} x {roi.height_px} px is larger than the {cols} x {rows} px sensor")

        def place(offset: int, size: int, step: int, extent: int) -> int:
            top = (extent - size) // step * step  # the largest offset on the step that keeps the ROI on the sensor
            return int(min(max(0, round(offset / step) * step), top))

        return Roi(place(roi.x_px, roi.width_px, x_step, cols), place(roi.y_px, roi.height_px, y_step, rows), roi.width_px, roi.height_px)

    def apply(self, roi: Roi, stop: Callable[[], None] | None = None, start: Callable[[], None] | None = None,
              camera: str = "the camera") -> Roi:
        """Program the aligned ROI (acquisition stopped by `stop`, restarted by `start` when given); returns it."""
        target = self.aligned(roi)
        if stop is not None:
            stop()
        try:
            # offsets to zero first, so a larger size always fits; then the size; then the offsets
            nodes = {name: getattr(self.node_map, name) for name in ROI_FEATURES}
            _write(nodes["OffsetX"], 0, "OffsetX", camera)
            _write(nodes["OffsetY"], 0, "OffsetY", camera)
            _write(nodes["Width"], target.width_px, "Width", camera)
            _write(nodes["Height"], target.height_px, "Height", camera)
            _write(nodes["OffsetX"], target.x_px, "OffsetX", camera)
            _write(nodes["OffsetY"], target.y_px, "OffsetY", camera)
        finally:
            if start is not None:
                start()
        self.current = target
        self.writes += 1
        return target


def _write(node, value: int, name: str, camera: str) -> None:
    try:
        node.value = int(value)
    except Exception as error:  # genicam's AccessException, OutOfRangeException, ...
        raise GenicamRoiError(f"{camera} refused {name} = {value}: {type(error).__name__}: {error}") from error
