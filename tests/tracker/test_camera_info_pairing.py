"""Images and their CameraInfo arriving on two topics in any interleaving (hexapole_tracker.camera_info_pairing): each
image comes out exactly once, with its own CameraInfo whenever that was delivered, and is given up only when its own
can no longer come (a later one came first, the wait ran out, too many wait)."""

from __future__ import annotations

import numpy as np
import pytest

from hexapole_tracker.camera_info_pairing import CameraInfoPairing


def interleaved(rng, frames: int, info_loss: float):
    """Arrival events of two in-order streams merged at random: ('image', k) and ('info', k), some infos lost."""
    images = [("image", k) for k in range(frames)]
    infos = [("info", k) for k in range(frames) if rng.random() >= info_loss]
    events, i, j = [], 0, 0
    while i < len(images) or j < len(infos):
        if j == len(infos) or (i < len(images) and rng.random() < 0.5):
            events.append(images[i])
            i += 1
        else:
            events.append(infos[j])
            j += 1
    return events, {k for _, k in infos}


@pytest.mark.parametrize("info_loss", [0.0, 0.2])
def test_any_interleaving_pairs_every_image_whose_info_came(info_loss):
    rng = np.random.default_rng(3)
    for _ in range(200):
        events, delivered = interleaved(rng, 30, info_loss)
        pairing = CameraInfoPairing(wait_s=1.0, max_pending=64, max_infos=64)  # bounds beyond any run ahead here
        out = []
        for kind, k in events:
            key = (1, k)
            out += pairing.on_image(key, f"image {k}", 0.0) if kind == "image" else pairing.on_info(key, f"info {k}")
        out += pairing.expire(2.0)  # the wait has run out for whatever still waits
        assert sorted(image for image, _ in out) == sorted(f"image {k}" for k in range(30))  # each image once
        for image, info in out:
            k = int(image.split()[1])
            # with its own whenever that was delivered
            assert info == (f"info {k}" if k in delivered else None), (image, info)
        assert pairing.waiting == 0


def test_an_orphan_is_given_up_as_soon_as_a_later_info_arrives_and_not_before():
    pairing = CameraInfoPairing(wait_s=10.0)
    assert pairing.on_image((1, 0), "orphan", 0.0) == []
    assert pairing.on_image((1, 5), "next", 0.0) == []  # the next image does not give the orphan up
    assert pairing.expire(5.0) == []
    assert pairing.on_info((1, 5), "info 5") == [("orphan", None), ("next", "info 5")]


def test_the_wait_and_the_queue_length_bound_what_waits():
    pairing = CameraInfoPairing(wait_s=0.05, max_pending=3)
    for k in range(3):
        assert pairing.on_image((1, k), k, now_s=0.01 * k) == []
    assert pairing.on_image((1, 3), 3, now_s=0.03) == [(0, None)]  # a fourth: the oldest given up
    assert pairing.expire(0.065) == [(1, None)]  # waited 55 ms of 50
    assert pairing.waiting == 2


def test_stamps_that_go_back_only_wait():
    """A bag played in a loop starts its stamps again: the new images wait for their own CameraInfo."""
    pairing = CameraInfoPairing(wait_s=1.0)
    assert pairing.on_image((9, 0), "old", 0.0) == []
    assert pairing.on_info((9, 0), "old info") == [("old", "old info")]
    assert pairing.on_image((1, 0), "new", 0.1) == []
    assert pairing.on_info((1, 0), "new info") == [("new", "new info")]


def test_infos_without_an_image_are_bounded():
    pairing = CameraInfoPairing(wait_s=1.0, max_infos=4)
    for k in range(10):
        pairing.on_info((1, k), k)
    assert pairing.on_image((1, 9), "image 9", 0.0) == [("image 9", 9)]
    assert pairing.on_image((1, 0), "image 0", 0.0) == []  # its CameraInfo was dropped long ago: it waits, then is given up
    assert pairing.expire(1.5) == [("image 0", None)]
