"""The closed loop through images: simulator camera backend -> tracker node -> controller, in lock-step.

The z model is calibrated on the simulated camera (a small calibration:
+-3 um, few frames per step: conftest.py's z_model_file). Checks: the bead
stays trapped under minimum-variance control (the exact statistical match
through images is a later step), every applied current is finite and within
the limit, the tracker's positions follow the true bead, and every frame is
answered.
"""

from __future__ import annotations


import time

import numpy as np
from geometry_msgs.msg import PointStamped
from hexapole_msgs.msg import BeadPosition, CoilCurrents

from hexapole_common.ros_conventions import CONTROL_QOS, TOPIC_APPLIED, TOPIC_BEAD_POSITION, TOPIC_TRUE_POSITION, point_to_array, stamp_key
from hexapole_bringup.graph import CONTROLLER, SIMULATOR, TRACKER, Graph

SIGMA = 63e-9  # minimum-variance spread per axis with the position backend (exact theory 62-66 nm)
FRAMES = 500


def test_camera_loop_traps_the_bead(probe, params_file, tmp_path, z_model_file):
    path = params_file({SIMULATOR: {"seed": 5, "min_position_subscribers": 3, "min_applied_subscribers": 2},
                        TRACKER: {"z_model_file": str(z_model_file), "min_position_subscribers": 3}})
    positions = probe.collect(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
    applied = probe.collect(CoilCurrents, TOPIC_APPLIED, CONTROL_QOS)
    truth = probe.collect(PointStamped, TOPIC_TRUE_POSITION, CONTROL_QOS)
    with Graph(path, tmp_path / "logs", with_tracker=True) as graph:
        probe.wait_for(lambda: len(positions) >= 20, 60, "the first tracked frames")
        started, first = time.monotonic(), len(positions)
        probe.wait_for(lambda: len(positions) >= FRAMES, 60, f"{FRAMES} tracked frames")
        rate = (len(positions) - first) / (time.monotonic() - started)
        time.sleep(0.3)
        assert all(graph.running().values()), graph.running()
    print(f"\nlock-step through images: {rate:.1f} frames/s")

    statuses = np.array([m.status for m in positions[:FRAMES]])
    assert np.all(statuses == BeadPosition.STATUS_TRACKING), np.unique(statuses, return_counts=True)
    measured = np.array([point_to_array(m.position) for m in positions[:FRAMES]])
    assert np.all(np.isfinite(measured))
    held = measured[100:]
    mean, std = held.mean(axis=0), held.std(axis=0)
    print(f"mean {mean * 1e9} nm, std {std * 1e9} nm")
    assert np.all(np.abs(mean[:2]) < 3 * SIGMA)
    assert abs(mean[2] + 26e-9) < 3 * SIGMA  # the buoyancy offset
    assert np.all((40e-9 < std) & (std < 120e-9))

    # the tracked exposure averages follow the true bead: about 11 nm rms (exposure averaging), far below the spread
    true_at = {stamp_key(m.header.stamp): point_to_array(m.point) for m in truth}
    pairs = [(point_to_array(m.position), true_at[stamp_key(m.header.stamp)]) for m in positions[100:FRAMES]
             if stamp_key(m.header.stamp) in true_at]
    assert len(pairs) > 300
    difference = np.array([a - b for a, b in pairs])
    rms = np.sqrt((difference**2).mean(axis=0))
    print(f"tracked - true rms {rms * 1e9} nm")
    assert np.all(rms < 30e-9)

    answered = {stamp_key(m.measurement_stamp) for m in applied}
    unanswered = [i for i, m in enumerate(positions[:FRAMES]) if stamp_key(m.header.stamp) not in answered]
    assert not unanswered, f"frames without an answer at the probe: {unanswered[:10]} ({len(unanswered)})"  # lock-step matching
    currents = np.array([list(m.currents_a) for m in applied])
    assert currents.size and np.all(np.isfinite(currents)) and np.abs(currents).max() <= 1.2


def test_rendering_ahead_publishes_the_same_messages(probe, params_file, tmp_path, z_model_file):
    """The simulator renders frame k + 1 - d during tick k, once the tracker has answered frame k - d (camera_render_ahead,
    the default): a seeded lock-step run through images must publish the same images, ROIs, positions and applied
    currents, message for message, as one that renders every frame at its own tick. The ROI follows the bead by whole
    pixels as it diffuses, so a frame rendered before the tracker's answer had placed its ROI would differ."""
    from sensor_msgs.msg import CameraInfo, Image

    from hexapole_common.ros_conventions import TOPIC_CAMERA_INFO, TOPIC_IMAGE

    frames = 150
    runs = {}
    images = probe.collect(Image, TOPIC_IMAGE, CONTROL_QOS)  # one subscription each, emptied before each run
    infos = probe.collect(CameraInfo, TOPIC_CAMERA_INFO, CONTROL_QOS)
    positions = probe.collect(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
    applied = probe.collect(CoilCurrents, TOPIC_APPLIED, CONTROL_QOS)
    for ahead in (True, False):
        path = params_file({SIMULATOR: {"seed": 13, "max_ticks": frames, "camera_render_ahead": ahead, "min_position_subscribers": 3,
                                        "min_image_subscribers": 2, "min_applied_subscribers": 2},
                            TRACKER: {"z_model_file": str(z_model_file), "min_position_subscribers": 3}})
        for received in (images, infos, positions, applied):
            received.clear()

        def complete() -> bool:
            answered = {stamp_key(m.measurement_stamp) for m in list(applied)}
            return len(images) >= frames and len(infos) >= frames and len(positions) >= frames and \
                all(stamp_key(m.header.stamp) in answered for m in positions[:frames])

        with Graph(path, tmp_path / f"logs-ahead-{ahead}", with_tracker=True):
            probe.wait_for(complete, 180, f"{frames} frames, their positions and answers")
            time.sleep(0.2)  # nothing more may come: max_ticks
        assert len(images) == len(infos) == len(positions) == frames
        answers = {stamp_key(m.measurement_stamp): list(m.currents_a) for m in list(applied)}
        runs[ahead] = [(stamp_key(i.header.stamp), bytes(i.data), (c.roi.x_offset, c.roi.y_offset, c.roi.width, c.roi.height),
                        stamp_key(p.header.stamp), p.status, point_to_array(p.position).tolist(), answers[stamp_key(p.header.stamp)])
                       for i, c, p in zip(images[:frames], infos[:frames], positions[:frames])]
    ahead, own_tick = runs[True], runs[False]
    assert len({frame[2] for frame in ahead}) >= 3  # the ROI moved: the test can see a ROI placed too early
    assert all(frame[0] == frame[3] for frame in ahead)  # images, infos and positions in frame order
    assert ahead == own_tick


def test_replayed_images_reproduce_the_recorded_positions(probe, params_file, tmp_path, z_model_file):
    """Issue 5: images (and their CameraInfo: the ROI's place on the sensor) recorded from a live camera loop, written to an MCAP bag and replayed by the player into a
    fresh tracker with the same z model, give the positions the live tracker published, frame by frame; replayed into
    a tracker with another z model (another calibration of the same camera) they are re-analysed: new positions,
    as close to the true bead as the live ones.

    No frame may be lost, on a quiet or a busy machine: in lock-step the launcher gives the tracker reliable images
    (image_reliability), so the live part's every frame is tracked; the bag keeps the simulator's reliable offer and the
    replay goes to topics of its own (the probe's readers do not count as the tracker) into a tracker that reads them
    reliably, so the player's wait for subscribers (its side of discovery) is enough: it resends what the tracker has not
    acknowledged. Every replayed frame is checked."""
    import subprocess
    import sys

    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import CameraInfo, Image

    from rosbags.interfaces import QosReliability

    from hexapole_bag.bag_writer import BagWriter
    from hexapole_bag.qos import make_qos
    from hexapole_common.ros_conventions import TOPIC_CAMERA_INFO, TOPIC_IMAGE
    from hexapole_sim.camera import BeadCamera
    from hexapole_bringup.z_calibration_run import calibrate_offline, stage_steps_m

    frames = 120
    path = params_file({SIMULATOR: {"seed": 9, "max_ticks": frames, "min_position_subscribers": 3, "min_image_subscribers": 2},
                        TRACKER: {"z_model_file": str(z_model_file), "min_position_subscribers": 3}})
    images = probe.collect(Image, TOPIC_IMAGE, CONTROL_QOS)  # reliable: the simulator waits for this reader too
    infos = probe.collect(CameraInfo, TOPIC_CAMERA_INFO, CONTROL_QOS)  # where each image's ROI lies on the sensor
    positions = probe.collect(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
    truth = probe.collect(PointStamped, TOPIC_TRUE_POSITION, CONTROL_QOS)
    with Graph(path, tmp_path / "logs", with_tracker=True):
        probe.wait_for(lambda: len(images) >= frames and len(positions) >= frames, 120, f"{frames} images and positions")
    live = {stamp_key(m.header.stamp): m for m in positions}
    true_at = {stamp_key(m.header.stamp): point_to_array(m.point) for m in truth}
    bag = tmp_path / "images"
    with BagWriter(bag) as writer:
        # offered reliable, as the simulator's camera offers (IMAGE_QOS): the player offers what was recorded (rosbag2's rule)
        connection = writer.add_topic(TOPIC_IMAGE, "sensor_msgs/msg/Image", [make_qos(QosReliability.RELIABLE)])
        info_connection = writer.add_topic(TOPIC_CAMERA_INFO, "sensor_msgs/msg/CameraInfo", [make_qos(QosReliability.RELIABLE)])
        info_at = {stamp_key(m.header.stamp): m for m in infos}
        for image in images[:frames]:
            stamp_ns = image.header.stamp.sec * 1_000_000_000 + image.header.stamp.nanosec
            writer.write(info_connection, stamp_ns, serialize_message(info_at[stamp_key(image.header.stamp)]))
            writer.write(connection, stamp_ns, serialize_message(image))

    replay_topics = {TOPIC_IMAGE: "/replay/image_raw", TOPIC_CAMERA_INFO: "/replay/camera_info"}

    tracker_logs: list[str] = []

    def replay_through(model_file) -> list:
        mark = len(positions)
        tracker = subprocess.Popen([sys.executable, "-m", "hexapole_tracker.tracker_node", "--ros-args", "-p", f"z_model_file:={model_file}",
                                    "-p", "min_position_subscribers:=1", "-p", "image_reliability:=reliable",
                                    *[a for old, new in replay_topics.items() for a in ("-r", f"{old}:={new}")]],
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            player = subprocess.run([sys.executable, "-m", "hexapole_bag.player_node", str(bag), "--rate", "0.25", "--wait-for-subscribers", "60", "--delay", "1",
                                     "--remap", *[f"{old}:={new}" for old, new in replay_topics.items()]],
                                    capture_output=True, text=True, timeout=120)
            assert player.returncode == 0, player.stdout + player.stderr
            probe.wait_for(lambda: len(positions) - mark >= frames, 60, "every replayed frame tracked")
        finally:
            tracker.terminate()
            tracker_logs.append(tracker.communicate(timeout=10)[0][-3000:])  # shown when an assertion below fails
        return positions[mark:]

    replayed = replay_through(z_model_file)
    # a quarter of the recording's 200 Hz: the reliable reader's 100 frames absorb a tracker warming up on a busy machine
    assert sorted(stamp_key(m.header.stamp) for m in replayed) == sorted(stamp_key(m.header.stamp) for m in images[:frames])
    for message in replayed:
        original = live[stamp_key(message.header.stamp)]
        assert message.status == original.status
        assert point_to_array(message.position).tolist() == point_to_array(original.position).tolist()

    other_model = tmp_path / "other_z_model.npz"
    # as the first (conftest.py), its acceptance thresholds measured on frames with a Brownian bead's motion blur, as the
    # loop's frames have: a still-bead calibration refuses some of them (seen: the first 5 of one run LOST)
    calibrate_offline(BeadCamera(), stage_steps_m(3e-6, 150e-9), frames_per_step=10, positions=3, seed=12, blur_m=30e-9).save(
        other_model, {"source": "test_camera_loop.py: a second calibration"})
    reanalysed = replay_through(other_model)
    assert len(reanalysed) == frames
    statuses = [m.status for m in reanalysed]
    assert all(status == BeadPosition.STATUS_TRACKING for status in statuses), (statuses, tracker_logs[-1])
    known = [m for m in reanalysed if stamp_key(m.header.stamp) in true_at]  # the truth topic is not waited for: its first few may be missed
    assert len(known) >= 0.8 * frames
    new = np.array([point_to_array(m.position) for m in known])
    old = np.array([point_to_array(live[stamp_key(m.header.stamp)].position) for m in known])
    true = np.array([true_at[stamp_key(m.header.stamp)] for m in known])
    assert np.any(new[:, 2] != old[:, 2])  # another z model: another z for the same image
    rms_new, rms_old = np.sqrt(((new - true) ** 2).mean(axis=0)), np.sqrt(((old - true) ** 2).mean(axis=0))
    print(f"\nre-analysed with another z model: rms vs truth {rms_new * 1e9} nm (live {rms_old * 1e9} nm)")
    assert np.all(rms_new < 30e-9)


def test_real_time_images_are_rendered_from_their_own_exposure(probe, params_file, tmp_path, z_model_file):
    """In real time the simulator renders each frame at the end of the tick before it is published (camera_render_ahead):
    every tracked position must still be the exposure of its own stamp. Against the true bead at that stamp the
    tracked positions are off by the exposure averaging (about 11 nm rms); against the true bead one tick later by
    the bead's motion in a tick (37-40 nm measured under this P law), which a frame rendered from the wrong exposure
    would show (38-44 nm from its own stamp's truth when the render was broken on purpose). The P law, as in
    test_realtime_graph.py: robust to the late answers of a busy machine."""
    # no buoyant weight: the bead would sink out of this z model's +-3 um in the second or two before the loop closes
    path = params_file({SIMULATOR: {"seed": 7, "buoyancy": False}, CONTROLLER: {"mode": "proportional", "proportional_gain_n_per_m": 1.0e-6},
                        TRACKER: {"z_model_file": str(z_model_file)}})
    positions = probe.collect(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
    truth = probe.collect(PointStamped, TOPIC_TRUE_POSITION, CONTROL_QOS)
    with Graph(path, tmp_path / "logs", time_mode="realtime", with_tracker=True):
        probe.wait_for(lambda: sum(m.status == BeadPosition.STATUS_TRACKING for m in list(positions)) >= 700, 120,
                       "700 tracked frames in real time")
    true_stamps = [stamp_key(m.header.stamp) for m in truth]
    index = {key: i for i, key in enumerate(true_stamps)}
    same, next_tick = [], []
    for m in list(positions)[100:]:
        i = index.get(stamp_key(m.header.stamp))
        if m.status == BeadPosition.STATUS_TRACKING and i is not None and i + 1 < len(truth):
            tracked = point_to_array(m.position)
            same.append(tracked - point_to_array(truth[i].point))
            next_tick.append(tracked - point_to_array(truth[i + 1].point))
    assert len(same) >= 300, f"{len(same)} tracked frames paired with the true bead"
    rms, rms_next = (np.sqrt((np.array(d) ** 2).mean(axis=0)) for d in (same, next_tick))
    print(f"\nreal time through images: tracked - true rms {rms * 1e9} nm, against the next tick's {rms_next * 1e9} nm")
    assert np.all(rms < 30e-9), rms
    assert np.all(rms_next > 2 * rms), (rms, rms_next)  # the pairing can tell a frame one tick off
