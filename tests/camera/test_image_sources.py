"""Image sources (pure): lossless round trips of simulated frames through video and TIFF files, ROIs, every refusal.

Codec: FFV1 (lossless) as OpenCV's FFmpeg writes it, GRAY8 in .avi and
GRAY16LE in .mkv (VIDEOWRITER_PROP_DEPTH = CV_16U); the reader gets the
frames back bit for bit, so these tests demand exact equality.
"""

from __future__ import annotations

import sys
import types

import cv2
import numpy as np
import pytest

from hexapole_camera.image_sources import (
    CameraFrames, HarvestersSource, ImageSourceError, Roi, TIFF_CHUNK_PAGES, find_bead_rc, make_source, roi_centred_on_bead, to_mono,
)
from hexapole_sim.camera import BeadCamera, camera_config

RATE_HZ = 200.0


@pytest.fixture(scope="module")
def frames16():
    """Simulated mono16 frames of a bead wandering about the ROI centre, 96 x 112 px."""
    camera = BeadCamera(config=camera_config(roi_px=(96, 112)))
    rng = np.random.default_rng(6)
    return np.array([camera.sample_frame(camera.expected_image_e([x, y, z]), rng)
                     for x, y, z in zip(rng.uniform(-1e-6, 1e-6, 12), rng.uniform(-1e-6, 1e-6, 12), np.linspace(-3e-6, 3e-6, 12))])


def write_video(path, frames, fourcc="FFV1", colour=False):
    rows, cols = frames.shape[1:3]
    params = [cv2.VIDEOWRITER_PROP_IS_COLOR, int(colour)]
    if frames.dtype == np.uint16:
        params += [cv2.VIDEOWRITER_PROP_DEPTH, cv2.CV_16U]
    writer = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*fourcc), RATE_HZ, (cols, rows), params)
    assert writer.isOpened(), f"OpenCV cannot write {fourcc} to {path}"
    for frame in frames:
        writer.write(cv2.merge([frame] * 3) if colour else frame)
    writer.release()
    return path


def read_all(frames: CameraFrames, limit: int = 10_000) -> np.ndarray:
    frames.start()
    out = []
    while len(out) < limit and (frame := frames.next_frame()) is not None:
        out.append(frame)
    frames.close()
    return np.array(out)


def test_ffv1_mono16_video_round_trip_is_exact(tmp_path, frames16):
    path = write_video(tmp_path / "frames.mkv", frames16)
    source = make_source("video_file", path=str(path))
    frames = CameraFrames(source, "mono16")
    back = read_all(frames)
    assert back.dtype == np.uint16 and back.shape == frames16.shape
    assert np.array_equal(back, frames16)
    assert frames.frame_rate_hz == RATE_HZ  # the file's own rate when frame_rate_hz is 0
    assert source.size_px == frames.frame_size_px == frames.shape == (96, 112)


def test_ffv1_mono8_video_and_colour_video_round_trips(tmp_path, frames16):
    frames8 = (frames16 >> 8).astype(np.uint8)
    grey = read_all(CameraFrames(make_source("video_file", path=str(write_video(tmp_path / "grey.avi", frames8))), "mono8"))
    assert np.array_equal(grey, frames8)
    colour = read_all(CameraFrames(make_source("video_file", path=str(write_video(tmp_path / "bgr.avi", frames8, colour=True))), "mono8"))
    assert np.array_equal(colour, frames8)  # equal B, G, R: the luma conversion gives the grey value back


def test_tiff_stack_mono16_round_trip_in_chunks_and_loop(tmp_path, frames16):
    stack = np.concatenate([frames16] * (TIFF_CHUNK_PAGES // len(frames16) + 2))  # more pages than one chunk
    path = tmp_path / "stack.tif"
    assert cv2.imwritemulti(str(path), list(stack))
    assert np.array_equal(read_all(CameraFrames(make_source("tiff_stack", path=str(path)), "mono16", frame_rate_hz=RATE_HZ)), stack)
    looped = read_all(CameraFrames(make_source("tiff_stack", path=str(path)), "mono16", loop=True, frame_rate_hz=RATE_HZ), limit=2 * len(stack) + 3)
    assert np.array_equal(looped, np.concatenate([stack, stack, stack[:3]]))


def test_video_loop_restarts_at_the_first_frame(tmp_path, frames16):
    path = write_video(tmp_path / "frames.mkv", frames16[:4])
    looped = read_all(CameraFrames(make_source("video_file", path=str(path)), "mono16", loop=True), limit=10)
    assert np.array_equal(looped, np.concatenate([frames16[:4], frames16[:4], frames16[:2]]))


def test_fixed_roi_crops_every_frame(tmp_path, frames16):
    path = write_video(tmp_path / "frames.mkv", frames16)
    roi = Roi.from_values([10, 4, 64, 80])
    back = read_all(CameraFrames(make_source("video_file", path=str(path)), "mono16", roi=roi))
    assert np.array_equal(back, frames16[:, 4:84, 10:74])
    assert Roi.from_values([0, 0, 0, 0]) is None  # the whole frame


@pytest.mark.parametrize("z_m", [0.0, -4e-6, 4e-6])
def test_roi_centred_on_the_bead_of_the_first_frame(z_m):
    config = camera_config(roi_px=(144, 176))  # the optics reach 12 um: half diagonal at most 238 px
    camera = BeadCamera(config=config)
    bead_xy_m = np.array([2.1e-6, -1.3e-6])
    frame = camera.sample_frame(camera.expected_image_e([*bead_xy_m, z_m]), np.random.default_rng(1))
    true_col, true_row = np.array([175, 143]) / 2 + bead_xy_m / config.pixel_size_m
    row, col = find_bead_rc(frame, 96)
    assert abs(row - true_row) < 1.0 and abs(col - true_col) < 1.0, (row, col, true_row, true_col)
    roi = roi_centred_on_bead(frame, 96, 80)
    assert (roi.width_px, roi.height_px) == (96, 80)
    assert abs(roi.x_px + 47.5 - true_col) <= 1.5 and abs(roi.y_px + 39.5 - true_row) <= 1.5


def test_to_mono():
    grey = np.arange(12, dtype=np.uint16).reshape(3, 4)
    assert to_mono(grey) is grey
    assert np.array_equal(to_mono(grey[:, :, None]), grey)
    assert np.array_equal(to_mono(cv2.merge([grey] * 4)), grey)


# --- refusals -------------------------------------------------------------------------------
def refused(match, build):
    with pytest.raises(ImageSourceError, match=match):
        frames = build()
        frames.start()


def test_unknown_backend_and_missing_settings_are_refused():
    refused("unknown backend 'webcam'", lambda: make_source("webcam"))
    refused("needs a device", lambda: make_source("opencv"))
    refused("needs a path", lambda: make_source("video_file"))
    with pytest.raises(ValueError, match="encoding must be one of"):
        CameraFrames(make_source("tiff_stack", path="x.tif"), "rgb8")


def test_unknown_device_is_refused():
    refused("cannot open camera device 63", lambda: CameraFrames(make_source("opencv", device="63"), "mono8"))


def test_an_8_bit_live_source_read_raw_for_mono16_is_refused(tmp_path, frames16):
    stream = write_video(tmp_path / "grey8.avi", (frames16[:2] >> 8).astype(np.uint8))  # stands in for an 8-bit camera
    refused("not 16-bit grey .* for an 8-bit camera set encoding mono8", lambda: CameraFrames(make_source("opencv", device=str(stream), raw=True), "mono16"))
    assert np.array_equal(read_all(CameraFrames(make_source("opencv", device=str(stream)), "mono8")), (frames16[:2] >> 8).astype(np.uint8))


def test_missing_and_unreadable_files_are_refused(tmp_path):
    refused("does not exist", lambda: CameraFrames(make_source("video_file", path=str(tmp_path / "none.mkv"))))
    refused("does not exist", lambda: CameraFrames(make_source("tiff_stack", path=str(tmp_path / "none.tif")), frame_rate_hz=RATE_HZ))
    garbage = tmp_path / "garbage.mkv"
    garbage.write_bytes(b"not a video" * 100)
    refused("not a video OpenCV", lambda: CameraFrames(make_source("video_file", path=str(garbage))))
    refused("not a TIFF OpenCV can read", lambda: CameraFrames(make_source("tiff_stack", path=str(garbage)), frame_rate_hz=RATE_HZ))


def test_roi_outside_the_frame_or_malformed_is_refused(tmp_path, frames16):
    path = str(write_video(tmp_path / "frames.mkv", frames16[:2]))
    refused("reaches outside the 112 x 96 px frame", lambda: CameraFrames(make_source("video_file", path=path), roi=Roi(60, 0, 64, 64)))
    for values in ([1, 2, 3], [0, 0, -5, 10], [0.5, 0, 10, 10], [-1, 0, 10, 10]):
        with pytest.raises(ValueError, match="roi_px"):  # the shared sensor_geometry.Roi (the node refuses any ValueError)
            Roi.from_values(values)
    refused("needs the ROI's width and height", lambda: CameraFrames(make_source("video_file", path=path), centre_on_bead=True))
    camera = BeadCamera(config=camera_config(roi_px=(96, 112)))
    corner = tmp_path / "corner.tif"  # a bead at column 95.5, row 77.5: no 64 x 64 ROI centred on it fits
    cv2.imwritemulti(str(corner), [camera.sample_frame(camera.expected_image_e([4e-6, 3e-6, 0.0]), np.random.default_rng(2))])
    refused("bead found at column 9[456], row 7[678] is too near the edge of the 112 x 96 px frame for a 64 x 64 px ROI",
            lambda: CameraFrames(make_source("tiff_stack", path=str(corner)), roi=Roi(0, 0, 64, 64), centre_on_bead=True, frame_rate_hz=RATE_HZ))


def test_wrong_bit_depth_and_pixel_type_are_refused(tmp_path, frames16):
    video16 = str(write_video(tmp_path / "frames.mkv", frames16[:2]))
    refused("gives 16-bit frames but encoding is mono8: set encoding mono16", lambda: CameraFrames(make_source("video_file", path=video16), "mono8"))
    tiff8 = tmp_path / "stack8.tif"
    cv2.imwritemulti(str(tiff8), list((frames16[:2] >> 8).astype(np.uint8)))
    refused("gives 8-bit frames but encoding is mono16", lambda: CameraFrames(make_source("tiff_stack", path=str(tiff8)), "mono16", frame_rate_hz=RATE_HZ))
    tiff32 = tmp_path / "float.tif"
    cv2.imwritemulti(str(tiff32), [frames16[0].astype(np.float32)])
    refused("float32 are not camera counts", lambda: CameraFrames(make_source("tiff_stack", path=str(tiff32)), frame_rate_hz=RATE_HZ))


def test_a_tiff_stack_needs_a_frame_rate_and_one_frame_size(tmp_path, frames16):
    path = tmp_path / "stack.tif"
    cv2.imwritemulti(str(path), [frames16[0], frames16[1][:64, :64]])
    refused("has no frame rate: set frame_rate_hz", lambda: CameraFrames(make_source("tiff_stack", path=str(path))))
    frames = CameraFrames(make_source("tiff_stack", path=str(path)), frame_rate_hz=RATE_HZ)
    frames.start()
    frames.next_frame()
    with pytest.raises(ImageSourceError, match="frame size changed"):
        frames.next_frame()
    with pytest.raises(ImageSourceError, match="frame_rate_hz must be finite and >= 0"):
        CameraFrames(make_source("tiff_stack", path=str(path)), frame_rate_hz=-1.0)


# --- harvesters (GenICam), optional --------------------------------------------------------
def test_harvesters_not_installed_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "harvesters", None)  # import fails as if not installed
    monkeypatch.setitem(sys.modules, "harvesters.core", None)
    refused(r"needs the Python package harvesters \(pip install harvesters\) and the camera vendor's GenTL producer",
            lambda: CameraFrames(make_source("harvesters"), "mono16"))


class FakeComponent:
    def __init__(self, frame, data_format):
        self.data, self.height, self.width, self.data_format = frame.ravel(), frame.shape[0], frame.shape[1], data_format


class FakeBuffer:
    def __init__(self, component):
        self.payload = types.SimpleNamespace(components=[component])

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def fake_harvesters(monkeypatch, frames, data_format="Mono16", devices=("SN1",)):
    """A stand-in for harvesters.core: a producer with `devices` whose camera delivers `frames`."""
    state = {"index": 0, "started": False, "reset": False}

    class Acquirer:
        remote_device = types.SimpleNamespace(node_map=types.SimpleNamespace(AcquisitionFrameRate=types.SimpleNamespace(value=RATE_HZ)))

        def start(self):
            state["started"] = True

        def fetch(self, timeout):
            frame = frames[state["index"] % len(frames)]
            state["index"] += 1
            return FakeBuffer(FakeComponent(frame, data_format))

        def stop(self):
            state["started"] = False

        def destroy(self):
            pass

    class Harvester:
        def __init__(self):
            self.device_info_list = []

        def add_file(self, path):
            state["cti"] = path

        def update(self):
            self.device_info_list = [types.SimpleNamespace(model="FakeCam", serial_number=s) for s in devices]

        def create(self, key):
            state["key"] = key
            return Acquirer()

        def reset(self):
            state["reset"] = True

    module = types.ModuleType("harvesters.core")
    module.Harvester = Harvester
    monkeypatch.setitem(sys.modules, "harvesters", types.ModuleType("harvesters"))
    monkeypatch.setitem(sys.modules, "harvesters.core", module)
    return state


def test_harvesters_without_a_producer_or_device_is_refused(monkeypatch, tmp_path, frames16):
    fake_harvesters(monkeypatch, frames16)
    monkeypatch.delenv("GENICAM_GENTL64_PATH", raising=False)
    refused(r"no GenTL producer: set cti_file to the camera vendor's .cti file", lambda: CameraFrames(make_source("harvesters")))
    refused("does not exist", lambda: CameraFrames(make_source("harvesters", cti_file=str(tmp_path / "vendor.cti"))))
    cti = tmp_path / "vendor.cti"
    cti.write_bytes(b"")
    refused("device index 2: only 1 device", lambda: CameraFrames(make_source("harvesters", device="2", cti_file=str(cti))))
    refused("no GenICam device with serial number 'XYZ'", lambda: CameraFrames(make_source("harvesters", device="XYZ", cti_file=str(cti))))
    fake_harvesters(monkeypatch, frames16, devices=())
    refused("no GenICam device found", lambda: CameraFrames(make_source("harvesters", cti_file=str(cti))))
    fake_harvesters(monkeypatch, frames16, data_format="BayerRG8")
    refused("pixel format BayerRG8 is not supported", lambda: CameraFrames(make_source("harvesters", cti_file=str(cti))))


def test_harvesters_frames_through_a_producer_on_the_search_path(monkeypatch, tmp_path, frames16):
    state = fake_harvesters(monkeypatch, frames16, devices=("SN1", "SN2"))
    (tmp_path / "vendor.cti").write_bytes(b"")
    monkeypatch.setenv("GENICAM_GENTL64_PATH", str(tmp_path))
    frames = CameraFrames(make_source("harvesters", device="SN2"), "mono16", roi=Roi(8, 8, 64, 64))
    frames.start()
    got = np.array([frames.next_frame() for _ in range(5)])
    frames.close()
    assert state["cti"] == str(tmp_path / "vendor.cti") and state["key"] == {"serial_number": "SN2"} and state["reset"]
    assert np.array_equal(got, frames16[:5, 8:72, 8:72])
    assert frames.frame_rate_hz == RATE_HZ and isinstance(frames.source, HarvestersSource)
