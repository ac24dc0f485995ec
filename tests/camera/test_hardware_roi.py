"""The camera's own ROI (hexapole_camera.genicam_roi and the harvesters backend's hardware_roi), against a stand-in camera.

No camera with a movable ROI is reachable from this machine, and the GenICam reference producer (TLSimu,
tests/camera/test_genicam_tlsimu.py) has no OffsetX / OffsetY. So `SfncCamera` stands in for one: its
features follow the SFNC rules a real camera enforces (size and offsets read-only while streaming, values
on their steps, the ROI on the sensor), and each fetched frame is the programmed window of a simulated
sensor image. What is tested is our side: alignment, write order, restarts, and that a frame read through
the camera's ROI is, pixel for pixel, the frame a software cut of the whole sensor gives.
"""

from __future__ import annotations

import sys
import time
import types

import numpy as np
import pytest
import rclpy

from hexapole_camera.camera_node import CameraNode
from hexapole_camera.genicam_roi import GenicamRoi, GenicamRoiError, needs_move
from hexapole_camera.image_sources import CameraFrames, ImageSourceError, Roi, make_source

SENSOR = (240, 320)  # rows, cols of the stand-in's sensor


class AccessException(Exception):
    """What genicam raises for a write to a feature that is not writable now."""


class Feature:
    def __init__(self, camera, name, value, inc=1, minimum=0, maximum=None):
        self.camera, self.name, self._value, self.inc, self.min, self.max = camera, name, value, inc, minimum, maximum

    @property
    def value(self):
        return self._value

    @value.setter
    def value(self, value):
        if self.name in self.camera.roi_features and self.camera.streaming:
            raise AccessException(f"Node is not writable: {self.name} while streaming")
        if value % self.inc or value < self.min:
            raise ValueError(f"{self.name} = {value}: off its step {self.inc}")
        self._value = value
        if not self.camera.window_fits():
            raise ValueError(f"{self.name} = {value}: the ROI leaves the sensor")


class SfncCamera:
    """Width / Height in steps of 16 / 8, OffsetX / OffsetY in steps of 4 / 2, all read-only while streaming."""

    roi_features = ("Width", "Height", "OffsetX", "OffsetY")

    def __init__(self, sensor_image: np.ndarray, with_offsets: bool = True, sensor_features: bool = True):
        self.sensor_image, self.streaming, self.restarts = sensor_image, False, 0
        rows, cols = sensor_image.shape
        features = {"Width": Feature(self, "Width", cols, 16, 16, cols), "Height": Feature(self, "Height", rows, 8, 8, rows)}
        if with_offsets:
            features |= {"OffsetX": Feature(self, "OffsetX", 0, 4), "OffsetY": Feature(self, "OffsetY", 0, 2)}
        if sensor_features:
            features |= {"SensorWidth": Feature(self, "SensorWidth", cols), "SensorHeight": Feature(self, "SensorHeight", rows)}
        else:
            features |= {"WidthMax": Feature(self, "WidthMax", cols), "HeightMax": Feature(self, "HeightMax", rows)}
        self.node_map = types.SimpleNamespace(**features)

    def window(self) -> Roi:
        n = self.node_map
        return Roi(getattr(n, "OffsetX", Feature(self, "", 0)).value, getattr(n, "OffsetY", Feature(self, "", 0)).value, n.Width.value, n.Height.value)

    def window_fits(self) -> bool:
        return self.window().is_inside(self.sensor_image.shape)

    def start(self):
        self.streaming = True
        self.restarts += 1

    def stop(self):
        self.streaming = False

    def frame(self) -> np.ndarray:
        return self.window().crop(self.sensor_image).copy()


@pytest.fixture
def sensor_image():
    return np.random.default_rng(2).integers(100, 4000, SENSOR).astype(np.uint16)


# --- GenicamRoi, pure ----------------------------------------------------------------------
def test_sensor_size_steps_and_alignment(sensor_image):
    for sensor_features in (True, False):
        window = GenicamRoi.from_node_map(SfncCamera(sensor_image, sensor_features=sensor_features).node_map)
        assert window.sensor_px == SENSOR and window.size_step_px == (8, 16) and window.offset_step_px == (2, 4)
    assert window.aligned(Roi(37, 51, 64, 48)) == Roi(36, 52, 64, 48)  # offsets to the nearest step
    assert window.aligned(Roi(-10, -3, 64, 48)) == Roi(0, 0, 64, 48)  # kept on the sensor
    assert window.aligned(Roi(300, 230, 64, 48)) == Roi(256, 192, 64, 48)
    assert window.aligned(Roi(0, 0, 320, 240)) == Roi(0, 0, 320, 240)


def test_sizes_off_the_step_larger_than_the_sensor_or_missing_features_are_refused(sensor_image):
    window = GenicamRoi.from_node_map(SfncCamera(sensor_image).node_map)
    with pytest.raises(GenicamRoiError, match="steps of 16 and 8 px"):
        window.aligned(Roi(0, 0, 60, 48))
    with pytest.raises(GenicamRoiError, match="larger than the 320 x 240 px sensor"):
        window.aligned(Roi(0, 0, 336, 48))
    with pytest.raises(GenicamRoiError, match=r"TLCam has no OffsetX / OffsetY feature.*set hardware_roi false"):
        GenicamRoi.from_node_map(SfncCamera(sensor_image, with_offsets=False).node_map, "TLCam")


def test_every_write_happens_with_acquisition_stopped_and_grows_and_shrinks_in_order(sensor_image):
    camera = SfncCamera(sensor_image)
    window = GenicamRoi.from_node_map(camera.node_map)
    camera.start()
    with pytest.raises(GenicamRoiError, match="refused OffsetX = 0: AccessException"):
        window.apply(Roi(100, 100, 64, 64))  # no stop given: the stand-in refuses, as a camera would
    for roi in (Roi(200, 150, 64, 64), Roi(0, 0, 320, 240), Roi(256, 176, 64, 64), Roi(10, 10, 192, 192)):
        set_roi = window.apply(roi, camera.stop, camera.start)
        assert camera.window() == set_roi == window.current and camera.streaming
    assert camera.restarts == 5 and window.writes == 4


def test_needs_move_hysteresis():
    here = Roi(100, 100, 128, 128)
    assert needs_move(None, here, 2)
    assert not needs_move(here, Roi(102, 98, 128, 128), 2)
    assert needs_move(here, Roi(103, 100, 128, 128), 2)
    assert needs_move(here, Roi(100, 100, 384, 384), 2)  # a search ROI: another size
    assert needs_move(here, Roi(101, 100, 128, 128), 0)


# --- the harvesters backend with hardware_roi --------------------------------------------------
def stand_in_harvesters(monkeypatch, camera: SfncCamera):
    """harvesters.core whose one device is `camera`."""

    class Buffer:
        def __init__(self, frame):
            component = types.SimpleNamespace(data=frame.ravel(), height=frame.shape[0], width=frame.shape[1], data_format="Mono16")
            self.payload = types.SimpleNamespace(components=[component])

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

    class Acquirer:
        remote_device = types.SimpleNamespace(node_map=camera.node_map)

        def start(self):
            camera.start()

        def stop(self):
            camera.stop()

        def fetch(self, timeout):
            assert camera.streaming, "fetch while stopped"
            time.sleep(0.005)  # a camera's frame period (200 frames/s): a live reading thread never spins
            return Buffer(camera.frame())

        def destroy(self):
            pass

    class Harvester:
        device_info_list = [types.SimpleNamespace(model="SfncCam", serial_number="SN1")]

        def add_file(self, path):
            pass

        def update(self):
            pass

        def create(self, key):
            return Acquirer()

        def reset(self):
            pass

    module = types.ModuleType("harvesters.core")
    module.Harvester = Harvester
    monkeypatch.setitem(sys.modules, "harvesters", types.ModuleType("harvesters"))
    monkeypatch.setitem(sys.modules, "harvesters.core", module)


def open_frames(monkeypatch, tmp_path, camera, **kwargs) -> CameraFrames:
    stand_in_harvesters(monkeypatch, camera)
    (tmp_path / "vendor.cti").write_bytes(b"")
    frames = CameraFrames(make_source("harvesters", cti_file=str(tmp_path / "vendor.cti"), hardware_roi=True), "mono16", **kwargs)
    frames.start()
    return frames


def test_a_fixed_roi_is_read_off_the_sensor_and_equals_the_software_cut(monkeypatch, tmp_path, sensor_image):
    camera = SfncCamera(sensor_image)
    frames = open_frames(monkeypatch, tmp_path, camera, roi=Roi(37, 51, 64, 48))
    assert frames.hardware_roi and frames.roi == Roi(36, 52, 64, 48) and frames.frame_size_px == SENSOR
    got = [frames.next_frame() for _ in range(3)]  # the first is the whole sensor's first frame, cut in software
    assert camera.window() == frames.roi
    for frame in got:
        assert np.array_equal(frame, frames.roi.crop(sensor_image))
    frames.close()


def test_moving_and_resizing_the_camera_roi_while_acquiring(monkeypatch, tmp_path, sensor_image):
    camera = SfncCamera(sensor_image)
    frames = open_frames(monkeypatch, tmp_path, camera, roi=Roi(0, 0, 64, 64))
    frames.next_frame()
    for wanted in (Roi(200, 150, 64, 64), Roi(40, 20, 192, 192), Roi(255, 175, 64, 64)):
        roi = frames.set_hardware_roi(wanted)
        assert roi == GenicamRoi.from_node_map(SfncCamera(sensor_image).node_map).aligned(wanted)
        assert np.array_equal(frames.next_frame(), roi.crop(sensor_image))
    frames.close()


def test_a_frame_that_is_not_the_roi_size_is_refused(monkeypatch, tmp_path, sensor_image):
    camera = SfncCamera(sensor_image)
    frames = open_frames(monkeypatch, tmp_path, camera, roi=Roi(0, 0, 64, 64))
    frames.next_frame()
    camera.stop()
    camera.node_map.Width.value = 128  # changed behind our back (the vendor's tool)
    camera.start()
    with pytest.raises(ImageSourceError, match="frame of 128 x 64 px from a camera whose ROI is 64 x 64 px"):
        frames.next_frame()
    frames.close()


def test_hardware_roi_is_refused_where_it_cannot_work(monkeypatch, tmp_path, sensor_image):
    with pytest.raises(ImageSourceError, match="hardware_roi needs backend 'harvesters'"):
        make_source("video_file", path="x.mkv", hardware_roi=True)
    stand_in_harvesters(monkeypatch, SfncCamera(sensor_image, with_offsets=False))
    (tmp_path / "vendor.cti").write_bytes(b"")
    with pytest.raises(ImageSourceError, match="has no OffsetX / OffsetY feature"):
        CameraFrames(make_source("harvesters", cti_file=str(tmp_path / "vendor.cti"), hardware_roi=True), "mono16", roi=Roi(0, 0, 64, 64)).start()


def test_the_camera_node_moves_the_camera_roi_with_hysteresis(monkeypatch, tmp_path, sensor_image):
    """The node in this process (no DDS needed): tracked positions move the follower, and the camera's own ROI follows it
    only beyond hardware_roi_hysteresis_px or for the search ROI; CameraInfo's ROI is always the camera's."""
    camera = SfncCamera(sensor_image)
    stand_in_harvesters(monkeypatch, camera)
    (tmp_path / "vendor.cti").write_bytes(b"")
    args = ["--ros-args", "-p", "backend:=harvesters", "-p", f"cti_file:={tmp_path / 'vendor.cti'}", "-p", "hardware_roi:=true",
            "-p", "roi_follows_bead:=true", "-p", "tracking_roi_px:=[64,64]", "-p", "search_roi_px:=[192,192]", "-p", "hardware_roi_hysteresis_px:=4"]
    rclpy.init(args=args)
    node = CameraNode()
    try:
        published = []
        node.info_pub.publish = lambda msg: published.append(Roi(msg.roi.x_offset, msg.roi.y_offset, msg.roi.width, msg.roi.height))
        node._stopping.set()  # drive frames by hand instead of the live thread
        node._thread.join(timeout=5)
        sensor = node.follower.sensor
        assert camera.window() == node.frames.roi == node.frames.set_hardware_roi(sensor.centred_roi()) and node.roi_moves == 1

        def track(position_m, status=0):  # BeadPosition.STATUS_TRACKING 0, STATUS_LOST 1
            node._on_tracked_position(types.SimpleNamespace(status=status, position=types.SimpleNamespace(x=position_m[0], y=position_m[1], z=0.0)))
            node._publish(node.frames.next_frame(), 0.0)
            return camera.window()

        start = camera.window()
        assert track((0.3e-6, 0.0)) == start  # 3 px: within the hysteresis, the camera's ROI stays
        moved = track((2e-6, -1e-6))  # 20 px, 10 px
        assert moved == node.frames.roi != start and node.roi_moves == 2
        assert abs(moved.x_px - sensor.roi_about((2e-6, -1e-6)).x_px) <= 2  # the nearest OffsetX on its 4 px step
        for _ in range(3):
            window = track((2e-6, -1e-6), status=1)  # LOST frames: the search ROI (another size, so a move)
        assert window.shape == (192, 192) and node.follower.searching
        assert published[-1] == window and all(r.is_inside(SENSOR) for r in published)
    finally:
        node.stop()
        node.destroy_node()
        rclpy.try_shutdown()
