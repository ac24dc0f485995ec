"""The tracker node with a ROI that moves on the sensor (issue 10): positions mapped through CameraInfo.roi, search
frames, and bad input (no CameraInfo, a roi of another size or off the sensor, another pixel size, a bead that left
the ROI): LOST, counted and logged, never a wrong TRACKING position. The node is built in process and its callbacks
called directly (no DDS traffic)."""

from __future__ import annotations

import numpy as np
import pytest
from published_messages import keep_published
from builtin_interfaces.msg import Time

from hexapole_sim.camera import CameraConfig
from hexapole_sim.image_backend import CameraBackend
from hexapole_common.image_messages import camera_info_message, image_message
from hexapole_common.sensor_geometry import Roi, SensorGeometry
from hexapole_tracker.tracker_node import DEFAULTS, load_tracker

SENSOR = SensorGeometry()


@pytest.fixture(scope="module")
def model_file(z_model, tmp_path_factory):
    path = tmp_path_factory.mktemp("zm") / "z.npz"
    z_model.save(path, {"note": "test_tracker_node_roi"})
    return path


@pytest.fixture(params=["best_effort"])
def node(model_file, request):
    rclpy = pytest.importorskip("rclpy")
    from hexapole_tracker.tracker_node import TrackerNode

    rclpy.init(args=["--ros-args", "-p", f"z_model_file:={model_file}", "-p", f"image_reliability:={request.param}"])
    tracker_node = TrackerNode()
    published = []
    tracker_node.position_pub.publish = keep_published(published)
    yield tracker_node, published
    tracker_node.destroy_node()
    rclpy.try_shutdown()


class Camera:
    """Frames of the simulated camera in any ROI, with their messages."""

    def __init__(self) -> None:
        self.backend = CameraBackend(seed=4, config=CameraConfig(SENSOR))
        self.count = 0

    def messages(self, bead_m, roi: Roi, info_roi: Roi | None = None, pixel_size_m: float = SENSOR.pixel_size_m):
        self.count += 1
        stamp = Time(sec=1, nanosec=5_000_000 * self.count)
        frame = self.backend.frame(np.atleast_2d(bead_m), 0.0, roi)
        info = camera_info_message(SENSOR.sensor_px, pixel_size_m, stamp, "hexapole_camera", roi if info_roi is None else info_roi)
        return info, image_message(frame, SENSOR.encoding, stamp, "hexapole_camera")


def test_positions_anywhere_on_the_sensor_come_through_the_roi(node):
    tracker_node, published = node
    camera = Camera()
    rng = np.random.default_rng(2)
    truths = []
    for _ in range(6):
        truth = np.array([*rng.uniform(-90e-6, 90e-6, 2), rng.uniform(-6e-6, 6e-6)])
        info, image = camera.messages(truth, SENSOR.roi_about(truth[:2] + rng.uniform(-10, 10, 2) * SENSOR.pixel_size_m))
        tracker_node._on_image(image)  # the image first: it waits for its CameraInfo
        assert len(published) == len(truths)  # not yet published
        tracker_node._on_camera_info(info)
        truths.append(truth)
    search_truth = np.array([31e-6, -12e-6, 2e-6])  # a search frame, 3 x 3 ROIs, the bead off its centre
    info, image = camera.messages(search_truth, SENSOR.roi_about([25e-6, -5e-6], (384, 384)))
    tracker_node._on_camera_info(info)
    tracker_node._on_image(image)
    truths.append(search_truth)
    assert [m.status for m in published] == [0] * len(truths)
    error = np.array([[m.position.x, m.position.y, m.position.z] for m in published]) - truths
    assert np.all(np.abs(error) < [5e-9, 5e-9, 25e-9])  # one noisy frame each: a few CRBs (0.3-0.7 nm lateral, 2-8 nm axial)
    assert tracker_node.search_frames == 1


def test_bad_camera_info_and_a_bead_outside_the_roi_are_lost(node):
    tracker_node, published = node
    camera = Camera()
    good = np.array([10e-6, 5e-6, 1e-6])
    roi = SENSOR.roi_about(good[:2])
    info, image = camera.messages(good, roi)  # a valid position first: the one kept while LOST
    tracker_node._on_camera_info(info)
    tracker_node._on_image(image)
    cases = {
        "no camera_info": camera.messages(good, roi)[1],
        "roi of another size": camera.messages(good, roi, Roi(roi.x_px, roi.y_px, 128, 96)),
        "roi off the sensor": camera.messages(good, roi, Roi(1990, roi.y_px, 128, 128)),
        "another pixel size": camera.messages(good, roi, pixel_size_m=108e-9),
        "bead jumped out of the roi": camera.messages(good + [9e-6, 0.0, 0.0], roi),
        "bead at the roi's edge": camera.messages(good + [5.9e-6, -5.9e-6, 0.0], roi),
    }
    for name, case in cases.items():
        if isinstance(case, tuple):
            tracker_node._on_camera_info(case[0])
            tracker_node._on_image(case[1])
        else:
            tracker_node._on_image(case)
    tracker_node.pairing.wait_s = 0.0  # as the timer does once camera_info_wait_s has passed
    tracker_node._flush_pending()
    statuses = [m.status for m in published]
    assert statuses[0] == 0 and len(statuses) == 1 + len(cases)
    assert all(s != 0 for s in statuses[1:]), statuses  # LOST or OUT_OF_RANGE: never TRACKING
    kept = [(m.position.x, m.position.y, m.position.z) for m in published[1:]]
    assert all(p == kept[0] for p in kept) and abs(kept[0][0] - good[0]) < 5e-9  # the last valid position, no NaN
    assert tracker_node.bad_camera_info == 4


@pytest.mark.parametrize("node", ["reliable"], indirect=True)
def test_reliable_images_wait_for_their_camera_info_until_a_later_one_comes(node):
    """image_reliability 'reliable' (lock-step, replay): an image waits for its own CameraInfo however late (a reliable
    writer resends after a heartbeat), also while the next image arrives; it is LOST for want of one only when a
    CameraInfo of a later stamp comes first (each topic keeps its order) or after reliable_camera_info_wait_s."""
    tracker_node, published = node
    camera = Camera()
    truth = np.array([3e-6, -2e-6, 1e-6])
    first_info, first = camera.messages(truth, SENSOR.roi_about(truth[:2]))
    second_info, second = camera.messages(truth, SENSOR.roi_about(truth[:2]))
    tracker_node._on_image(first)
    tracker_node._on_image(second)  # the next image before the first's CameraInfo: both wait
    tracker_node._flush_pending()
    assert published == [] and tracker_node.pairing.waiting == 2
    tracker_node._on_camera_info(first_info)
    tracker_node._on_camera_info(second_info)
    assert [m.status for m in published] == [0, 0]
    _, orphan = camera.messages(truth, SENSOR.roi_about(truth[:2]))  # its CameraInfo never comes
    info, image = camera.messages(truth, SENSOR.roi_about(truth[:2]))
    tracker_node._on_image(orphan)
    tracker_node._on_image(image)
    assert len(published) == 2
    tracker_node._on_camera_info(info)  # a later stamp's CameraInfo: the orphan is LOST, then the image tracked
    assert [m.status for m in published] == [0, 0, 1, 0] and tracker_node.bad_camera_info == 1  # TRACKING, LOST, TRACKING
    _, last = camera.messages(truth, SENSOR.roi_about(truth[:2]))  # the stream's last image, its CameraInfo lost
    tracker_node._on_image(last)
    tracker_node._flush_pending()
    assert len(published) == 4  # within reliable_camera_info_wait_s
    tracker_node.pairing.wait_s = 0.0
    tracker_node._flush_pending()
    assert [m.status for m in published][-1] == 1 and tracker_node.bad_camera_info == 2


def test_an_unknown_image_reliability_is_refused_at_start(model_file):
    rclpy = pytest.importorskip("rclpy")
    from hexapole_tracker.tracker_node import TrackerNode

    rclpy.init(args=["--ros-args", "-p", f"z_model_file:={model_file}", "-p", "image_reliability:=sometimes"])
    try:
        with pytest.raises(ValueError, match="image_reliability"):
            TrackerNode()
    finally:
        rclpy.try_shutdown()


def test_a_z_model_of_another_roi_is_refused_at_start(model_file):
    with pytest.raises(ValueError, match="ROI"):
        load_tracker(dict(DEFAULTS, z_model_file=str(model_file), roi_px=[96, 96]))


def test_the_node_gives_the_tracker_each_frame_s_roi_on_the_sensor_for_the_flat_field(node):
    """Tracker.track gets the sensor row, col of the tracked ROI's pixel (0, 0) (CameraInfo.roi; of the crop in a search
    frame), the coordinates of the z model's flat field (docs/tracking.md "The flat field")."""
    tracker_node, published = node
    camera, origins = Camera(), []
    track = tracker_node.tracker.track
    tracker_node.tracker.track = lambda frame, roi_origin_px=None: origins.append(roi_origin_px) or track(frame, roi_origin_px)
    roi = SENSOR.roi_about([40e-6, -20e-6])
    info, image = camera.messages([40e-6, -20e-6, 1e-6], roi)
    tracker_node._on_camera_info(info)
    tracker_node._on_image(image)
    search = SENSOR.roi_about([25e-6, -5e-6], (384, 384))
    info, image = camera.messages([31e-6, -12e-6, 2e-6], search)
    tracker_node._on_camera_info(info)
    tracker_node._on_image(image)
    assert [m.status for m in published] == [0, 0]
    assert origins[0] == (roi.y_px, roi.x_px)
    crop = SENSOR.roi_about([31e-6, -12e-6])  # the search frame's crop is centred on its bead (within a pixel)
    assert abs(origins[1][0] - crop.y_px) <= 1 and abs(origins[1][1] - crop.x_px) <= 1
