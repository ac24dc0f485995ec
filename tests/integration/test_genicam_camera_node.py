"""The camera node on a GenTL producer the project did not write (TLSimu, the GenICam reference simulated camera
of the genicam 1.5.0 wheel), through harvesters and real DDS: with roi_follows_bead it cuts a 128 x 128 px ROI out of
TLSimu's 512 x 512 px frames about the position this test publishes as the tracker's, grows it to the search ROI
after lost frames, and says in CameraInfo where each ROI sits on the 512 x 512 px sensor.

TLSimu's frames are a test pattern, (column + row + k) mod 256 in frame k, so every published ROI must hold that
pattern's slope (the pixel-exact placement is tests/camera/test_genicam_tlsimu.py's)."""

from __future__ import annotations

import os
import subprocess
import sys

import genicam
import numpy as np
from hexapole_msgs.msg import BeadPosition
from sensor_msgs.msg import CameraInfo, Image

from hexapole_common.ros_conventions import CONTROL_QOS, TOPIC_BEAD_POSITION, TOPIC_CAMERA_INFO, TOPIC_IMAGE, fill_xyz
from hexapole_common.sensor_geometry import Roi, SensorGeometry
from hexapole_tracker.tracker_node import image_to_array

TLSIMU = os.path.join(os.path.dirname(genicam.__file__), "TLSimu.cti")


def test_the_camera_node_follows_a_bead_on_a_genicam_camera(probe, tmp_path):
    infos = probe.collect(CameraInfo, TOPIC_CAMERA_INFO, CONTROL_QOS)
    images = probe.collect(Image, TOPIC_IMAGE, CONTROL_QOS)
    positions = probe.node.create_publisher(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
    log = open(tmp_path / "camera.log", "ab")
    command = [sys.executable, "-m", "hexapole_camera.camera_node", "--ros-args", "-p", "backend:=harvesters", "-p", f"cti_file:={TLSIMU}",
               "-p", "encoding:=mono8", "-p", "roi_follows_bead:=true", "-p", "search_after_lost_frames:=2"]
    camera = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    sensor = SensorGeometry(sensor_px=(512, 512), bit_depth=8)

    def publish(status: int, position_m) -> None:
        msg = BeadPosition()
        msg.status = status
        fill_xyz(msg.position, position_m)
        positions.publish(msg)

    def rois_since(mark: int) -> list[Roi]:
        return [Roi(m.roi.x_offset, m.roi.y_offset, m.roi.width, m.roi.height) for m in infos[mark:]]

    try:
        probe.wait_for(lambda: len(infos) >= 5 and positions.get_subscription_count() >= 1, 60, "camera_info from the TLSimu camera")
        assert rois_since(len(infos) - 1)[0] == sensor.centred_roi()  # no position yet: the ROI about the sensor's centre
        here_m = (10e-6, -5e-6, 0.0)
        wanted = sensor.roi_about(here_m)
        mark = len(infos)
        probe.wait_for(lambda: publish(BeadPosition.STATUS_TRACKING, here_m) or wanted in rois_since(mark), 30, f"the ROI at {wanted}")
        mark = len(infos)
        probe.wait_for(lambda: publish(BeadPosition.STATUS_LOST, here_m) or any(r.shape == (384, 384) for r in rois_since(mark)), 30,
                       "the search ROI after lost frames")
        search = next(r for r in rois_since(mark) if r.shape == (384, 384))
        assert search == sensor.roi_about(here_m, (384, 384))
    finally:
        camera.terminate()
        camera.wait(timeout=10)
        log.close()
    sizes = {(m.width, m.height) for m in infos}
    assert sizes == {(512, 512)}, sizes  # CameraInfo's image size is the sensor's
    for image in images[-20:]:
        frame = image_to_array(image, "mono8").astype(int)
        rows, cols = np.mgrid[:frame.shape[0], :frame.shape[1]]
        assert image.encoding == "mono8" and np.array_equal((frame - frame[0, 0]) % 256, (rows + cols) % 256)
