"""Pairing each image with the CameraInfo of its stamp, as the two arrive on two topics.

An image and its CameraInfo (where its ROI lies on the sensor, docs/field-of-view.md) travel on two DDS topics, so
either may come first and by any margin: a reliable writer resends a sample the reader missed after its next
heartbeat, and a busy machine delays one callback behind the other. Each topic keeps its own order, though (DDS
delivers a writer's samples in order), and that decides when an image's CameraInfo will never come:

- the CameraInfo of the image's stamp arrives: the pair is ready (whichever came first waited for the other);
- a CameraInfo of a *later* stamp arrives first: the image's own was lost (best effort) or never sent, so the image
  is given up (the caller marks it LOST, never tracking without knowing its ROI). With reliable delivery a CameraInfo
  lost on the wire is not skipped: it holds back every later one until the writer repairs the gap, while the images
  keep coming, so many images may wait at once (`max_pending` must cover the wait);
- it has waited `wait_s` of wall time (its CameraInfo may never come: the last frame of a stream, a publisher without
  CameraInfo), or more than `max_pending` images wait: the oldest are given up.

Nothing here reads a clock: the caller passes the time (monotonic seconds), so the rules are tested without waiting.
Stamps are compared as (sec, nanosec) pairs; a stream whose stamps go back (a bag played in a loop) only makes an image
wait for its own CameraInfo, never gives it up early.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

StampKey = tuple[int, int]
Ready = tuple[Any, Any]  # (image, its CameraInfo, or None when given up)


@dataclass
class CameraInfoPairing:
    """Images waiting for their CameraInfo and CameraInfos waiting for their image, matched by stamp."""

    wait_s: float  # wall time an image waits for its CameraInfo, s
    max_pending: int = 16  # images waiting at most (the oldest is given up beyond)
    max_infos: int = 16  # CameraInfos without an image kept at most (the oldest dropped beyond)
    _infos: dict = field(default_factory=dict)  # stamp key -> CameraInfo
    _pending: list = field(default_factory=list)  # (arrival time s, stamp key, image), in arrival order

    def on_info(self, key: StampKey, info: Any) -> list[Ready]:
        """A CameraInfo arrived: the images it pairs with or proves orphaned, in arrival order."""
        ready: list[Ready] = []
        kept = []
        for entry in self._pending:
            _, image_key, image = entry
            if image_key == key:
                ready.append((image, info))
                info = None  # used
            elif image_key < key:
                ready.append((image, None))  # a later CameraInfo came first: this image's own never will
            else:
                kept.append(entry)
        self._pending = kept
        if info is not None:
            self._infos[key] = info
            while len(self._infos) > self.max_infos:
                self._infos.pop(next(iter(self._infos)))
        return ready

    def on_image(self, key: StampKey, image: Any, now_s: float) -> list[Ready]:
        """An image arrived at now_s: ready at once with its CameraInfo if that came first, else it waits."""
        info = self._infos.pop(key, None)
        if info is not None:
            return [(image, info)]
        self._pending.append((now_s, key, image))
        ready: list[Ready] = []
        while len(self._pending) > self.max_pending:
            ready.append((self._pending.pop(0)[2], None))
        return ready

    def expire(self, now_s: float) -> list[Ready]:
        """Images that have waited longer than wait_s: given up, in arrival order."""
        ready: list[Ready] = []
        while self._pending and self._pending[0][0] < now_s - self.wait_s:
            ready.append((self._pending.pop(0)[2], None))
        return ready

    @property
    def waiting(self) -> int:
        """Images waiting for their CameraInfo."""
        return len(self._pending)
