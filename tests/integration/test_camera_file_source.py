"""Issue 6, the OpenCV file backend: a video written with OpenCV from simulated frames goes through the camera
node and the tracker node (real processes, real DDS) and gives the same positions as the frames published directly.

Frames: the simulator's camera model (hexapole_sim.camera) renders a static bead at known positions in a
144 x 176 px frame; the camera node crops the z model's 128 x 128 ROI out of it (roi_px). Codec: FFV1, lossless,
GRAY16LE in Matroska, so the camera node's frames are the rendered ones bit for bit (checked on the wire) and the
tracker, a deterministic function of the frame, must give identical positions: the tolerance is zero. The true
positions check the chain's geometry (ROI offset, axes) on top: the tracker maps the ROI through CameraInfo.roi to
the whole frame's coordinates (its centre is the origin), as it does for the simulator's sensor. The tracker reads best effort, so a frame may be
missed while discovery settles: the camera node loops the video and the test publisher resends what was missed,
until every frame has a position by both paths (and every pass gives the same one).

Also here: camera nodes with a misconfigured backend stop at start with the reason (exit code 2).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import cv2
import genicam
import numpy as np
import pytest
from hexapole_msgs.msg import BeadPosition
from sensor_msgs.msg import CameraInfo, Image

from hexapole_common.ros_conventions import (
    CONTROL_QOS, TOPIC_BEAD_POSITION, TOPIC_CAMERA_INFO, TOPIC_IMAGE, msg_to_time, point_to_array, time_to_msg,
)
from hexapole_sim.camera import BeadCamera, camera_config
from hexapole_common.image_messages import IMAGE_QOS, camera_info_message, image_message
from hexapole_common.sensor_geometry import Roi
from hexapole_tracker.tracker_node import image_to_array

FRAMES = 40
RATE_HZ = 20.0  # slow enough that the tracker's best-effort subscription keeps every frame
FULL_PX = (144, 176)  # rows, cols of the video
ROI = (20, 8, 128, 128)  # x, y, width, height: the z model's 128 x 128 px
CAMERA_START_S, DIRECT_START_S = 100.0, 200.0  # stamps of frame 0 by either path
PIXEL_M = 100e-9


def roi_offset_m() -> np.ndarray:
    """Position of the ROI centre relative to the full frame's centre (x along columns, y along rows), m."""
    x, y, width, height = ROI
    return np.array([x + (width - 1) / 2 - (FULL_PX[1] - 1) / 2, y + (height - 1) / 2 - (FULL_PX[0] - 1) / 2, 0.0]) * PIXEL_M


def rendered_frames(seed: int = 42):
    """FRAMES noisy mono16 frames of a bead at known positions relative to the ROI centre and focus."""
    rng = np.random.default_rng(seed)
    camera = BeadCamera(config=camera_config(roi_px=FULL_PX))
    truth = np.column_stack([rng.uniform(-1e-6, 1e-6, FRAMES), rng.uniform(-1e-6, 1e-6, FRAMES), np.linspace(-2.5e-6, 2.5e-6, FRAMES)])
    frames = np.array([camera.sample_frame(camera.expected_image_e(p + roi_offset_m()), rng) for p in truth])
    return truth, frames


def write_ffv1(path, frames) -> None:
    rows, cols = frames.shape[1:]
    writer = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*"FFV1"), RATE_HZ, (cols, rows),
                             [cv2.VIDEOWRITER_PROP_DEPTH, cv2.CV_16U, cv2.VIDEOWRITER_PROP_IS_COLOR, 0])
    assert writer.isOpened()
    for frame in frames:
        writer.write(frame)
    writer.release()


def node(module: str, log, **params) -> subprocess.Popen:
    command = [sys.executable, "-m", module, "--ros-args"]
    for key, value in params.items():
        command += ["-p", f"{key}:={value}"]
    return subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)


def by_frame(messages, start_s: float) -> dict[int, list]:
    """Messages stamped start_s + k / RATE_HZ (k < 1000: one path's stamps), by the frame they show, k mod FRAMES."""
    out = {}
    for m in list(messages):
        k = (msg_to_time(m.header.stamp) - start_s) * RATE_HZ
        if -0.01 < k < 1000 and abs(k - round(k)) < 1e-6:
            out.setdefault(int(round(k)) % FRAMES, []).append(m)
    return out


def test_video_through_the_camera_node_gives_the_positions_of_the_direct_frames(probe, tmp_path, static_z_model_file):
    truth, frames = rendered_frames()
    video = tmp_path / "frames.mkv"
    write_ffv1(video, frames)
    x, y, width, height = ROI
    crops = frames[:, y:y + height, x:x + width]

    positions = probe.collect(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
    images = probe.collect(Image, TOPIC_IMAGE, CONTROL_QOS)
    infos = probe.collect(CameraInfo, TOPIC_CAMERA_INFO, CONTROL_QOS)
    log = open(tmp_path / "nodes.log", "ab")
    tracker = node("hexapole_tracker.tracker_node", log, z_model_file=str(static_z_model_file), min_position_subscribers=1)
    # looping, so that frames a best-effort reader misses while discovery settles come round again (stamps go on increasing)
    camera = node("hexapole_camera.camera_node", log, backend="video_file", path=str(video), roi_px=f"[{x},{y},{width},{height}]",
                  frame_rate_hz=RATE_HZ, start_time_s=CAMERA_START_S, loop="true", min_subscribers=2)  # the tracker and this probe
    try:
        probe.wait_for(lambda: len(by_frame(positions, CAMERA_START_S)) == FRAMES and len(by_frame(images, CAMERA_START_S)) == FRAMES, 90,
                       f"positions of all {FRAMES} frames from the camera node")
        camera.terminate()
        # the same frames, cropped with numpy, straight from a test publisher; any the tracker missed are sent again
        publisher = probe.node.create_publisher(Image, TOPIC_IMAGE, IMAGE_QOS)
        info_publisher = probe.node.create_publisher(CameraInfo, TOPIC_CAMERA_INFO, IMAGE_QOS)
        probe.wait_for(lambda: publisher.get_subscription_count() >= 2 and info_publisher.get_subscription_count() >= 2, 30,
                       "the tracker subscribing to the test publishers")
        # A writer that sees the reader may still be unseen by it: a best-effort CameraInfo sent then is dropped, and its
        # image is LOST by design (never tracked without its ROI; it would not be sent again, being seen). So a warm-up
        # pair, stamped outside the frames' stamps, goes first until the tracker answers it TRACKING: both writers reach it.
        warm_up_s = DIRECT_START_S - 10.0
        warm_up = time_to_msg(warm_up_s)

        def warmed_up() -> bool:
            info_publisher.publish(camera_info_message(FULL_PX, PIXEL_M, warm_up, "hexapole_camera", Roi(x, y, width, height)))
            publisher.publish(image_message(crops[0], "mono16", warm_up, "hexapole_camera"))
            time.sleep(0.1)
            return any(abs(msg_to_time(m.header.stamp) - warm_up_s) < 1e-9 and m.status == BeadPosition.STATUS_TRACKING for m in list(positions))

        probe.wait_for(warmed_up, 30, "the tracker answering a warm-up image from the test publishers")
        for _ in range(5):
            seen = by_frame(positions, DIRECT_START_S)
            for i in (i for i in range(FRAMES) if i not in seen):
                stamp = time_to_msg(DIRECT_START_S + i / RATE_HZ)
                info_publisher.publish(camera_info_message(FULL_PX, PIXEL_M, stamp, "hexapole_camera", Roi(x, y, width, height)))
                publisher.publish(image_message(crops[i], "mono16", stamp, "hexapole_camera"))
                time.sleep(1.0 / RATE_HZ)
            time.sleep(0.5)
        assert len(by_frame(positions, DIRECT_START_S)) == FRAMES
        assert tracker.poll() is None, (tmp_path / "nodes.log").read_text()
    finally:
        for process in (camera, tracker):
            process.terminate()
        for process in (camera, tracker):
            process.wait(timeout=10)
        log.close()

    # on the wire: the camera node's images are the rendered frames, bit for bit, with camera info of the same stamp
    for i, messages in by_frame(images, CAMERA_START_S).items():
        assert all(np.array_equal(image_to_array(m, "mono16"), crops[i]) for m in messages), i
    info = by_frame(infos, CAMERA_START_S)
    assert len(info) == FRAMES
    assert (info[0][0].width, info[0][0].height) == (FULL_PX[1], FULL_PX[0]) and info[0][0].k[0] == pytest.approx(1 / PIXEL_M)
    r = info[0][0].roi
    assert (r.x_offset, r.y_offset, r.width, r.height) == ROI  # the whole frame is the sensor, the ROI its window

    via_camera, direct = by_frame(positions, CAMERA_START_S), by_frame(positions, DIRECT_START_S)
    loops = max(len(m) for m in via_camera.values())
    for i in range(FRAMES):
        reference = direct[i][0]
        assert reference.status == BeadPosition.STATUS_TRACKING, i
        for m in via_camera[i] + direct[i]:  # every pass of the loop and every resend
            assert m.status == reference.status, i
            assert point_to_array(m.position).tolist() == point_to_array(reference.position).tolist(), i
            assert m.fit_residual == reference.fit_residual, i
    error = np.array([point_to_array(direct[i][0].position) for i in range(FRAMES)]) - (truth + roi_offset_m())  # whole-frame coordinates
    print(f"\n{sum(map(len, via_camera.values()))} positions via the camera node (up to {loops} per frame), all equal to the direct ones")
    print(f"tracked - true (static bead, small z model): rms {np.sqrt((error**2).mean(axis=0)) * 1e9} nm, "
          f"max {np.abs(error).max(axis=0) * 1e9} nm")
    assert np.all(np.abs(error[:, :2]) < 3e-9) and np.all(np.abs(error[:, 2]) < 10e-9)


def test_the_camera_node_roi_follows_a_moving_bead(probe, tmp_path, static_z_model_file):
    """Issue 10 with a real backend: a TIFF stack of 256 x 384 px frames (the sensor) in which the bead walks 12 um
    along x and 4 um along y; with roi_follows_bead the camera node cuts each frame to a 128 x 128 px ROI about the
    tracker's last position, so the bead is tracked across a field larger than the ROI: every frame whose ROI holds
    the bead in its central half is TRACKING, and every TRACKING frame is in whole-frame coordinates within 3 nm (x, y)
    and 10 nm (z) of the truth.

    Every frame reaches both readers: the camera node plays once the tracker and this probe read its images and their
    CameraInfo (its side of discovery), and both readers are reliable (the tracker's image_reliability), so the camera
    node resends what either has not acknowledged; the ROI's path is checked frame by frame."""
    rng = np.random.default_rng(6)
    frames_px = (256, 384)
    camera = BeadCamera(config=camera_config(roi_px=frames_px))
    count = 60
    truth = np.column_stack([np.linspace(-6e-6, 6e-6, count), np.linspace(2e-6, -2e-6, count), np.linspace(-2e-6, 2e-6, count)])
    stack = tmp_path / "walk.tif"
    cv2.imwritemulti(str(stack), [camera.sample_frame(camera.expected_image_e(p), rng) for p in truth])
    positions = probe.collect(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
    infos = probe.collect(CameraInfo, TOPIC_CAMERA_INFO, CONTROL_QOS)
    images = probe.collect(Image, TOPIC_IMAGE, CONTROL_QOS)
    log = open(tmp_path / "nodes.log", "ab")
    # the tracker subscribes to images once the camera node and the probe read its positions; the camera plays once the tracker
    # and the probe read its images and camera_info
    tracker = node("hexapole_tracker.tracker_node", log, z_model_file=str(static_z_model_file), min_position_subscribers=2,  # still frames
                   image_reliability="reliable")
    camera_node = node("hexapole_camera.camera_node", log, backend="tiff_stack", path=str(stack), roi_follows_bead="true",
                       frame_rate_hz=RATE_HZ, start_time_s=CAMERA_START_S, min_subscribers=2)
    try:
        probe.wait_for(lambda: len(positions) >= count and len(infos) >= count and len(images) >= count, 90,
                       f"positions, images and camera_info of the {count} frames")
    finally:
        for process in (camera_node, tracker):
            process.terminate()
        for process in (camera_node, tracker):
            process.wait(timeout=10)
        log.close()
    by_index = {int(round((msg_to_time(m.header.stamp) - CAMERA_START_S) * RATE_HZ)): m for m in positions}
    roi_at = {int(round((msg_to_time(m.header.stamp) - CAMERA_START_S) * RATE_HZ)): m.roi for m in infos}
    assert sorted(by_index) == sorted(roi_at) == list(range(count))  # every frame reached the tracker and the probe
    rois = [roi_at[k] for k in range(count)]
    moved = [r for r in rois if r.x_offset != rois[0].x_offset]
    assert len(moved) > count / 2  # the ROI moved with the bead
    # Which frames must be TRACKING follows from each frame's ROI, not from timing: the frames whose ROI holds the bead
    # within its central half (a search ROI, the whole frame here, always does). In real time the camera places a ROI on
    # the newest position it has, a few frames old on a busy machine, and the first frames' ROI is the centred one while
    # the bead is 6 um off: those are LOST until the search finds it. Every TRACKING frame is where the bead is.
    rows, cols = frames_px
    pixel_m = camera.config.sensor.pixel_size_m
    held = []
    for k, r in enumerate(rois):
        column, row = truth[k, 0] / pixel_m + (cols - 1) / 2, truth[k, 1] / pixel_m + (rows - 1) / 2
        if (abs(column - (r.x_offset + (r.width - 1) / 2)) <= r.width / 4 and abs(row - (r.y_offset + (r.height - 1) / 2)) <= r.height / 4) \
                or (r.width, r.height) != (128, 128):
            held.append(k)
    statuses = "".join("T" if by_index[k].status == BeadPosition.STATUS_TRACKING else "L" for k in range(count))
    print(f"\nstatus per frame {statuses}; {len(held)} frames with the bead in the ROI's central half, {len(moved)} ROIs moved")
    assert len(held) >= count - 10  # the ROI followed the bead: a lag of up to 16 frames keeps it in the central half
    for k in held:
        assert by_index[k].status == BeadPosition.STATUS_TRACKING, k
    for k in range(count):
        if by_index[k].status == BeadPosition.STATUS_TRACKING:
            error = point_to_array(by_index[k].position) - truth[k]
            assert np.all(np.abs(error[:2]) < 3e-9) and abs(error[2]) < 10e-9, (k, error)


def test_misconfigured_camera_nodes_stop_at_start_with_the_reason(tmp_path):
    _, frames = rendered_frames(seed=1)
    video = tmp_path / "frames.mkv"
    write_ffv1(video, frames[:3])
    cases = {
        "cannot open camera device 63": dict(backend="opencv", device="63"),
        "unknown backend 'webcam'": dict(backend="webcam"),
        "does not exist": dict(backend="video_file", path=str(tmp_path / "missing.mkv")),
        "reaches outside the 176 x 144 px frame": dict(backend="video_file", path=str(video), roi_px="[100,0,128,128]"),
        "gives 16-bit frames but encoding is mono8": dict(backend="video_file", path=str(video), encoding="mono8"),
        "has no frame rate: set frame_rate_hz": dict(backend="tiff_stack", path=str(tmp_path / "stack.tif")),
        "pixel_size_m must be finite and positive": dict(backend="video_file", path=str(video), pixel_size_m=0.0),
    }
    cv2.imwritemulti(str(tmp_path / "stack.tif"), list(frames[:2]))
    tlsimu = os.path.join(os.path.dirname(genicam.__file__), "TLSimu.cti")  # the GenICam reference producer (packages/test.txt)
    cases["has no OffsetX / OffsetY feature"] = dict(backend="harvesters", cti_file=tlsimu, encoding="mono8", hardware_roi="true",
                                                     roi_follows_bead="true")
    cases["hardware_roi needs an ROI"] = dict(backend="harvesters", cti_file=tlsimu, encoding="mono8", hardware_roi="true")
    cases["hardware_roi needs backend 'harvesters'"] = dict(backend="video_file", path=str(video), hardware_roi="true", roi_px="[0,0,64,64]")
    processes = {reason: node("hexapole_camera.camera_node", subprocess.PIPE, **params) for reason, params in cases.items()}
    for reason, process in processes.items():
        output = process.communicate(timeout=60)[0].decode()
        assert process.returncode == 2, (reason, output)
        assert reason in output, (reason, output)
        assert "simulat" not in output.lower()  # no fallback to the simulator, and no mention of one
