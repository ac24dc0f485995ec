"""Image sources of the camera node (pure: numpy and OpenCV, no rclpy).

Backends (`make_source`):
  opencv      a live camera or stream through cv2.VideoCapture: a device index ("0"), a device path or a URL
  video_file  a video file read by OpenCV (FFmpeg); grey codecs (FFV1 GRAY8 / GRAY16LE, ...) are read as they
              are stored, colour ones are converted to grey
  tiff_stack  a multi-page TIFF (cv2.imreadmulti), 8 or 16 bits, read in chunks of pages
  harvesters  a GenICam camera through the optional `harvesters` package and the vendor's GenTL producer (.cti)

`CameraFrames` starts a source and turns its frames into what the tracker
reads: 2-D uint8 (mono8) or uint16 (mono16) arrays (hexapole_common.image_format),
cropped to a fixed ROI or to one centred on the bead of the first frame
(`find_bead_rc`). Anything that cannot work is refused at start with the
reason (ImageSourceError, a ValueError): an unknown backend or device, an
unreadable file, an ROI outside the frame, a bit depth other than the
encoding's, a missing driver. There is never a fallback to another source.
"""

from __future__ import annotations

import glob
import os
from typing import Protocol

import cv2
import numpy as np

from hexapole_tracker.bead_search import find_bead_rc
from hexapole_camera.genicam_roi import GenicamRoi, GenicamRoiError
from hexapole_common.image_format import encoding_format
from hexapole_common.sensor_geometry import Roi

BACKENDS = ("opencv", "video_file", "tiff_stack", "harvesters")
GREY_PIXEL_FORMATS = {b"Y800", b"Y1\x00\x10"}
"""FFmpeg pixel formats that OpenCV returns untouched with CAP_PROP_CONVERT_RGB off (GRAY8, GRAY16LE)."""
TIFF_CHUNK_PAGES = 64


class ImageSourceError(ValueError):
    """A source that cannot deliver the frames asked for, with the reason."""


class ImageSource(Protocol):
    """What the camera node reads frames from."""

    description: str
    is_file: bool  # True: frames have an index and a time base (frame_rate_hz), and rewind() restarts them
    frame_rate_hz: float  # the source's own rate, 0.0 when it has none (TIFF) or does not say
    size_px: tuple[int, int]  # (rows, cols) of the full frame, known after open()

    def open(self) -> None: ...

    def read(self) -> np.ndarray | None:
        """The next raw frame (2-D grey, or BGR / BGRA), None at the end of a file or when a camera gave none."""

    def rewind(self) -> None: ...

    def close(self) -> None: ...


def to_mono(frame: np.ndarray) -> np.ndarray:
    """A 2-D uint8 or uint16 frame: grey frames unchanged, BGR / BGRA converted with OpenCV's luma weights."""
    if frame.ndim == 3 and frame.shape[2] == 1:
        frame = frame[:, :, 0]
    elif frame.ndim == 3 and frame.shape[2] in (3, 4):
        frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY if frame.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    elif frame.ndim != 2:
        raise ImageSourceError(f"frame of shape {frame.shape} is not an image (2-D grey or 3-D colour expected)")
    if frame.dtype not in (np.uint8, np.uint16):
        raise ImageSourceError(f"pixels of type {frame.dtype} are not camera counts: 8- or 16-bit unsigned frames expected")
    return frame


# --- ROI ----------------------------------------------------------------------
def roi_centred_on_bead(frame: np.ndarray, width_px: int, height_px: int) -> Roi:
    """A width x height ROI centred on the bead of `frame` (find_bead_rc); refused when it does not fit."""
    row, col = find_bead_rc(frame, min(width_px, height_px))
    roi = Roi(int(round(col - (width_px - 1) / 2)), int(round(row - (height_px - 1) / 2)), int(width_px), int(height_px))
    rows, cols = frame.shape[:2]
    if roi.x_px < 0 or roi.y_px < 0 or roi.x_px + width_px > cols or roi.y_px + height_px > rows:
        raise ImageSourceError(f"the bead found at column {col:.0f}, row {row:.0f} is too near the edge of the {cols} x {rows} px frame "
                               f"for a {width_px} x {height_px} px ROI centred on it")
    return roi


# --- backends -------------------------------------------------------------------
class OpenCvSource:
    """cv2.VideoCapture: a live device (index, device path or URL; is_file False) or a video file."""

    def __init__(self, target: int | str, is_file: bool, raw: bool = False, open_timeout_s: float = 5.0) -> None:
        self.target, self.is_file, self.raw, self.open_timeout_s = target, is_file, raw, open_timeout_s
        kind = "video file" if is_file else ("camera device" if isinstance(target, int) else "stream")
        self.description = f"{kind} {target!r}"
        self.frame_rate_hz, self.size_px = 0.0, (0, 0)
        self._capture = None

    def _capture_with(self, convert_rgb: bool):
        params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, int(self.open_timeout_s * 1000)]
        if not convert_rgb:
            params += [cv2.CAP_PROP_CONVERT_RGB, 0]
        api = cv2.CAP_FFMPEG if self.is_file else cv2.CAP_ANY
        return cv2.VideoCapture(self.target, api, params)

    def open(self) -> None:
        if self.is_file and not os.path.isfile(str(self.target)):
            raise ImageSourceError(f"video file {self.target!r} does not exist")
        if self.is_file and not os.access(str(self.target), os.R_OK):
            raise ImageSourceError(f"video file {self.target!r} is not readable (permissions)")
        capture = self._capture_with(convert_rgb=not self.raw)
        if not capture.isOpened():
            what = "not a video OpenCV (FFmpeg) can read" if self.is_file else "no such device, no permission, or it is in use"
            raise ImageSourceError(f"cannot open {self.description}: {what}")
        if self.is_file and not self.raw:
            code = int(capture.get(cv2.CAP_PROP_CODEC_PIXEL_FORMAT))
            if code.to_bytes(4, "little") in GREY_PIXEL_FORMATS:  # grey video: read it as stored (mono16 stays 16-bit)
                capture.release()
                capture = self._capture_with(convert_rgb=False)
        self._capture = capture
        self.frame_rate_hz = float(capture.get(cv2.CAP_PROP_FPS) or 0.0)
        self.size_px = (int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)), int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)))

    def read(self) -> np.ndarray | None:
        ok, frame = self._capture.read()
        if ok and self.raw and not (frame.ndim == 2 and frame.dtype == np.uint16):
            raise ImageSourceError(f"{self.description} gives {frame.dtype} frames of shape {frame.shape} without BGR conversion, "
                                   "not 16-bit grey (such as V4L2 Y16): for an 8-bit camera set encoding mono8")
        return frame if ok else None

    def rewind(self) -> None:
        self.close()
        self.open()

    def close(self) -> None:
        if self._capture is not None:
            self._capture.release()
            self._capture = None


class TiffStackSource:
    """A multi-page TIFF, pages read TIFF_CHUNK_PAGES at a time (cv2.imreadmulti, unchanged depth)."""

    is_file = True
    frame_rate_hz = 0.0  # TIFF has no frame rate: the node's frame_rate_hz sets it

    def __init__(self, path: str) -> None:
        self.path, self.description = str(path), f"TIFF stack {str(path)!r}"
        self.size_px, self.pages = (0, 0), 0
        self._chunk, self._chunk_start, self._index = [], 0, 0

    def open(self) -> None:
        if not os.path.isfile(self.path):
            raise ImageSourceError(f"TIFF stack {self.path!r} does not exist")
        try:
            self.pages = int(cv2.imcount(self.path))
        except cv2.error:
            self.pages = 0
        if self.pages < 1 or not self._load(0):
            raise ImageSourceError(f"{self.description} is not a TIFF OpenCV can read")
        self.size_px = tuple(int(v) for v in self._chunk[0].shape[:2])
        self._index = 0

    def _load(self, start: int) -> bool:
        ok, pages = cv2.imreadmulti(self.path, start=start, count=min(TIFF_CHUNK_PAGES, self.pages - start), flags=cv2.IMREAD_UNCHANGED)
        self._chunk, self._chunk_start = (list(pages) if ok else []), start
        return bool(self._chunk)

    def read(self) -> np.ndarray | None:
        if self._index >= self.pages:
            return None
        offset = self._index - self._chunk_start
        if not 0 <= offset < len(self._chunk):
            if not self._load(self._index):
                return None
            offset = 0
        self._index += 1
        return self._chunk[offset]

    def rewind(self) -> None:
        self._index = 0

    def close(self) -> None:
        self._chunk = []


def find_gentl_producer(cti_file: str) -> str:
    """The GenTL producer to load: cti_file, or the first .cti in the directories of GENICAM_GENTL64_PATH."""
    if cti_file:
        if not os.path.isfile(cti_file):
            raise ImageSourceError(f"GenTL producer {cti_file!r} does not exist (install the camera vendor's SDK, which provides the .cti file)")
        return cti_file
    found = sorted(p for d in os.environ.get("GENICAM_GENTL64_PATH", "").split(os.pathsep) if d for p in glob.glob(os.path.join(d, "*.cti")))
    if not found:
        raise ImageSourceError("no GenTL producer: set cti_file to the camera vendor's .cti file "
                               "(or GENICAM_GENTL64_PATH to its directory); harvesters cannot reach a camera without one")
    return found[0]


class HarvestersSource:
    """A GenICam camera through harvesters (optional: `pip install harvesters`) and a GenTL producer.

    device: "" or a list index ("0") of the producer's devices, or a serial number.
    Mono pixel formats are read as they come (Mono8 as uint8, Mono10 ... Mono16 as uint16); RGB8 / BGR8 are
    converted to grey; other formats are refused.
    """

    is_file = False

    def __init__(self, cti_file: str = "", device: str = "", fetch_timeout_s: float = 2.0, hardware_roi: bool = False) -> None:
        self.cti_file, self.device, self.fetch_timeout_s = cti_file, device, fetch_timeout_s
        self.description = f"GenICam device {device or '0'!r}"
        self.frame_rate_hz, self.size_px = 0.0, (0, 0)
        self.last_error = ""
        self.hardware_roi = bool(hardware_roi)
        self.window: GenicamRoi | None = None  # hardware_roi: the camera's ROI features (hexapole_camera.genicam_roi)
        self._harvester, self._acquirer = None, None

    def open(self) -> None:
        try:
            from harvesters.core import Harvester
        except ImportError as error:
            raise ImageSourceError("backend 'harvesters' needs the Python package harvesters (pip install harvesters) and the camera "
                                   f"vendor's GenTL producer (.cti); it is not installed ({error})") from error
        producer = find_gentl_producer(self.cti_file)
        harvester = Harvester()
        self._harvester = harvester
        harvester.add_file(producer)
        harvester.update()
        devices = list(harvester.device_info_list)
        if not devices:
            self.close()
            raise ImageSourceError(f"no GenICam device found through the GenTL producer {producer!r}")
        found = ", ".join(f"{getattr(d, 'model', '?')} {getattr(d, 'serial_number', '?')}" for d in devices)
        if self.device == "" or self.device.isdigit():
            index = int(self.device or 0)
            if index >= len(devices):
                message = f"GenICam device index {index}: only {len(devices)} device(s) found: {found}"
                self.close()
                raise ImageSourceError(message)
            key = index
        else:
            if not any(getattr(d, "serial_number", None) == self.device for d in devices):
                message = f"no GenICam device with serial number {self.device!r}; found: {found}"
                self.close()  # after the message: the device list is gone once the producer is closed
                raise ImageSourceError(message)
            key = {"serial_number": self.device}
        self.description = f"GenICam device {self.device or '0'!r} through {os.path.basename(producer)}"
        self._acquirer = harvester.create(key)
        nodes = self._acquirer.remote_device.node_map
        self.frame_rate_hz = float(getattr(getattr(nodes, "AcquisitionFrameRate", None), "value", 0.0))  # not every camera has it
        if self.hardware_roi:  # start from the whole sensor: CameraFrames then programs the ROI (set_window)
            try:
                self.window = GenicamRoi.from_node_map(nodes, self.description)
                rows, cols = self.window.sensor_px
                self.window.apply(Roi(0, 0, cols, rows), camera=self.description)
            except GenicamRoiError as error:
                self.close()
                raise ImageSourceError(str(error)) from None
        self.size_px = (int(getattr(getattr(nodes, "Height", None), "value", 0)), int(getattr(getattr(nodes, "Width", None), "value", 0)))
        self._acquirer.start()

    def set_window(self, roi: Roi) -> Roi:
        """hardware_roi: program the camera's own ROI nearest `roi` (acquisition restarted, so every later frame has it);
        returns the ROI set. ImageSourceError when the camera refuses it."""
        try:
            return self.window.apply(roi, self._acquirer.stop, self._acquirer.start, self.description)
        except GenicamRoiError as error:
            raise ImageSourceError(str(error)) from None

    def read(self) -> np.ndarray | None:
        try:
            with self._acquirer.fetch(timeout=self.fetch_timeout_s) as buffer:
                component = buffer.payload.components[0]
                return self._frame(component)
        except ImageSourceError:
            raise
        except Exception as error:  # a fetch timeout or a transport error: no frame this time
            self.last_error = f"{type(error).__name__}: {error}"
            return None

    @staticmethod
    def _frame(component) -> np.ndarray:
        """A copy of the buffer's image (the buffer goes back to the camera's queue)."""
        fmt, rows, cols = str(component.data_format), int(component.height), int(component.width)
        if fmt.startswith("Mono"):
            return np.array(component.data, copy=True).reshape(rows, cols)
        if fmt in ("RGB8", "BGR8"):
            colour = np.array(component.data, copy=True).reshape(rows, cols, 3)
            return colour[:, :, ::-1] if fmt == "RGB8" else colour  # to BGR, OpenCV's order
        raise ImageSourceError(f"GenICam pixel format {fmt} is not supported: set the camera's PixelFormat to Mono8 or Mono16")

    def rewind(self) -> None:
        pass

    def close(self) -> None:
        if self._acquirer is not None:
            try:
                self._acquirer.stop()
            finally:
                self._acquirer.destroy()
                self._acquirer = None
        if self._harvester is not None:
            self._harvester.reset()
            self._harvester = None


def make_source(backend: str, device: str = "", path: str = "", cti_file: str = "", raw: bool = False,
                hardware_roi: bool = False) -> ImageSource:
    """The source these settings name (not opened yet); raw: live OpenCV frames without BGR conversion (16-bit cameras);
    hardware_roi: a GenICam camera reads only the ROI off its sensor (HarvestersSource.set_window)."""
    if hardware_roi and backend != "harvesters":
        raise ImageSourceError(f"hardware_roi needs backend 'harvesters' (a GenICam camera); {backend!r} frames are cut in software")
    if backend == "opencv":
        device = str(device).strip()
        if not device:
            raise ImageSourceError("backend 'opencv' needs a device: an index such as 0, a device path or a stream URL")
        return OpenCvSource(int(device) if device.isdigit() else device, is_file=False, raw=raw)
    if backend in ("video_file", "tiff_stack"):
        if not path:
            raise ImageSourceError(f"backend {backend!r} needs a path")
        return OpenCvSource(str(path), is_file=True) if backend == "video_file" else TiffStackSource(str(path))
    if backend == "harvesters":
        return HarvestersSource(cti_file, str(device).strip(), hardware_roi=hardware_roi)
    raise ImageSourceError(f"unknown backend {backend!r}: use one of {', '.join(BACKENDS)}")


# --- frames for the tracker -------------------------------------------------------------
class CameraFrames:
    """A started source whose frames all have the encoding's depth and the ROI's size; files can loop."""

    def __init__(self, source: ImageSource, encoding: str = "mono16", roi: Roi | None = None, centre_on_bead: bool = False,
                 loop: bool = False, frame_rate_hz: float = 0.0) -> None:
        self.bit_depth, self.dtype = encoding_format(encoding)  # ValueError for another encoding
        self.source, self.encoding, self.roi, self.centre_on_bead, self.loop = source, encoding, roi, centre_on_bead, loop
        if not (np.isfinite(frame_rate_hz) and frame_rate_hz >= 0):
            raise ImageSourceError(f"frame_rate_hz must be finite and >= 0 (0: the source's own), got {frame_rate_hz!r}")
        if centre_on_bead and roi is None:
            raise ImageSourceError("roi_centre_on_bead needs the ROI's width and height in roi_px")
        self.requested_rate_hz = float(frame_rate_hz)
        self.frame_rate_hz = 0.0
        self.frame_size_px = (0, 0)
        self.frames_read = 0  # frames delivered, over all loops
        self._first = None

    def start(self) -> None:
        """Open the source and check its first frame; ImageSourceError with the reason if it cannot serve."""
        self.source.open()
        try:
            raw = self.source.read()
            if raw is None:
                detail = getattr(self.source, "last_error", "")
                raise ImageSourceError(f"{self.source.description} opened but gave no frame" + (f" ({detail})" if detail else ""))
            first = self._checked(raw)
            self.frame_size_px = first.shape
            if self.centre_on_bead:
                self.roi = roi_centred_on_bead(first, self.roi.width_px, self.roi.height_px)
            elif self.roi is not None and not self.roi.is_inside(first.shape):
                try:
                    self.roi.check_inside(first.shape)
                except ValueError as error:
                    raise ImageSourceError(str(error)) from None
            if self.hardware_roi and self.roi is not None:
                self.set_hardware_roi(self.roi)
            self.frame_rate_hz = self.requested_rate_hz or self.source.frame_rate_hz
            if self.source.is_file and not self.frame_rate_hz > 0:
                raise ImageSourceError(f"{self.source.description} has no frame rate: set frame_rate_hz")
        except Exception:
            self.source.close()
            raise
        self._first = first

    def _checked(self, raw: np.ndarray) -> np.ndarray:
        frame = to_mono(raw)
        if frame.dtype != self.dtype:
            bits = frame.dtype.itemsize * 8
            raise ImageSourceError(f"{self.source.description} gives {bits}-bit frames but encoding is {self.encoding}: "
                                   f"set encoding mono{bits}")
        return frame

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the published frames."""
        return self.roi.shape if self.roi is not None else tuple(self.frame_size_px)

    def next_frame(self) -> np.ndarray | None:
        """The next frame cropped to the ROI; None at the end of a file (without loop) or when a camera gave none.

        ImageSourceError if the source changes its frame size or depth.
        """
        if self._first is not None:
            frame, self._first = self._first, None
        else:
            raw = self.source.read()
            if raw is None and self.loop and self.source.is_file and self.frames_read > 0:
                self.source.rewind()
                raw = self.source.read()
            if raw is None:
                return None
            frame = self._checked(raw)
            if self.hardware_roi and self.roi is not None:  # the camera cut it: the ROI's size
                if frame.shape != self.roi.shape:
                    raise ImageSourceError(f"frame of {frame.shape[1]} x {frame.shape[0]} px from a camera whose ROI is "
                                           f"{self.roi.width_px} x {self.roi.height_px} px")
                self.frames_read += 1
                return frame
            if frame.shape != tuple(self.frame_size_px):
                raise ImageSourceError(f"frame size changed from {self.frame_size_px} to {frame.shape}")
        self.frames_read += 1
        return np.ascontiguousarray(self.roi.crop(frame) if self.roi is not None else frame)

    @property
    def hardware_roi(self) -> bool:
        """True when the camera itself reads only the ROI off its sensor (frame_size_px stays the whole sensor)."""
        return bool(getattr(self.source, "hardware_roi", False))

    def set_hardware_roi(self, roi: Roi) -> Roi:
        """Program the camera's ROI nearest `roi` (hardware_roi sources); later frames are that ROI. Returns it."""
        self.roi = self.source.set_window(roi)
        return self.roi

    def close(self) -> None:
        self.source.close()
