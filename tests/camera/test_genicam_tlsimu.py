"""The harvesters backend against a GenTL producer the project did not write: TLSimu, the GenICam reference
simulated camera that the genicam 1.5.0 wheel ships (packages/test.txt pins harvesters and genicam).

TLSimu's mono camera gives 512 x 512 px Mono8 frames of a test pattern, value (column + row + k) mod 256 in
frame k (k = 0 first after the start). So the software ROI cut can be checked pixel for pixel: the ROI at
(x, y) of frame 0 holds (x + y + column + row) mod 256. TLSimu has no OffsetX / OffsetY features, so
hardware_roi is refused on it with the reason (tests/camera/test_hardware_roi.py tests the camera ROI itself).
"""

from __future__ import annotations

import os

import genicam
import numpy as np
import pytest

from hexapole_camera.image_sources import CameraFrames, ImageSourceError, Roi, make_source

TLSIMU = os.path.join(os.path.dirname(genicam.__file__), "TLSimu.cti")


def pattern(roi: Roi, k: int) -> np.ndarray:
    rows, cols = np.mgrid[roi.y_px:roi.y_px + roi.height_px, roi.x_px:roi.x_px + roi.width_px]
    return ((rows + cols + k) % 256).astype(np.uint8)


def test_tlsimu_frames_cut_to_an_roi_in_software():
    roi = Roi(37, 101, 128, 64)
    frames = CameraFrames(make_source("harvesters", device="0", cti_file=TLSIMU), "mono8", roi=roi)
    frames.start()
    try:
        got = [frames.next_frame() for _ in range(4)]
    finally:
        frames.close()
    assert frames.frame_size_px == (512, 512) and not frames.hardware_roi
    assert np.array_equal(got[0], pattern(roi, 0))  # frame 0, exactly where the ROI says
    for frame in got[1:]:  # later frames: the same window, the pattern one step further per frame
        k = (int(frame[0, 0]) - roi.x_px - roi.y_px) % 256
        assert np.array_equal(frame, pattern(roi, k))


def test_tlsimu_devices_by_serial_number_and_refusals():
    colour = CameraFrames(make_source("harvesters", device="SN_InterfaceA_1", cti_file=TLSIMU), "mono8")
    colour.start()  # the colour camera's frames arrive as grey
    try:
        assert colour.next_frame().ndim == 2 and colour.frame_size_px == (572, 768)
    finally:
        colour.close()
    with pytest.raises(ImageSourceError, match="gives 8-bit frames but encoding is mono16"):
        CameraFrames(make_source("harvesters", cti_file=TLSIMU), "mono16").start()
    with pytest.raises(ImageSourceError, match="no GenICam device with serial number 'SN9'; found: TLSimuMono SN_InterfaceA_0"):
        CameraFrames(make_source("harvesters", device="SN9", cti_file=TLSIMU), "mono8").start()
    with pytest.raises(ImageSourceError, match="TLSimu.cti has no OffsetX / OffsetY feature.*set hardware_roi false"):
        CameraFrames(make_source("harvesters", cti_file=TLSIMU, hardware_roi=True), "mono8", roi=Roi(0, 0, 64, 64)).start()
