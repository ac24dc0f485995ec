"""Playback timing on a simulated clock (exact), QoS adaptation, the player's topic and type selection."""

from __future__ import annotations

import threading

import pytest
from rosbags.interfaces import QosDurability, QosReliability

from hexapole_bag.playback import Playback, parse_remaps, resolve_classes, select_topics
from hexapole_bag.qos import adapted_policies, incompatible, make_qos

MS = 1_000_000
BAG = [("/a", 1000 * MS, b"a0"), ("/b", 1002 * MS, b"b0"), ("/a", 1010 * MS, b"a1"), ("/a", 1010 * MS, b"a2"),
       ("/b", 1500 * MS, b"b1")]  # irregular intervals, two at the same time


class FakeClock:
    """time.monotonic and time.sleep of a simulated clock: sleeping advances it exactly."""

    def __init__(self, start: float = 100.0) -> None:
        self.now = start

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds


def play(rate=1.0, loop=False, stop_after=None, clock=None):
    clock = clock or FakeClock()
    published = []
    stop = threading.Event()

    def publish(topic, data):
        published.append((clock(), topic, data))
        if stop_after is not None and len(published) >= stop_after:
            stop.set()

    playback = Playback(lambda: iter(BAG), rate, loop, clock=clock, sleep=clock.sleep, stop=stop)
    stats = playback.run(publish)
    return published, stats, playback


@pytest.mark.parametrize("rate", [1.0, 2.0, 0.5])
def test_messages_go_out_at_their_original_times_divided_by_the_rate(rate):
    published, stats, playback = play(rate)
    assert [(t, d) for _, t, d in published] == [(t, d) for t, _, d in BAG]
    start = published[0][0]
    for (when, _, _), (_, stamp, _) in zip(published, BAG):
        assert when - start == pytest.approx((stamp - BAG[0][1]) * 1e-9 / rate, abs=1e-12)
    assert stats.published == {"/a": 3, "/b": 2} and stats.passes == 1
    assert playback.bag_time_ns() == BAG[-1][1]  # after the end /clock stays where it was (the last message here)


def test_a_late_message_does_not_delay_the_next():
    clock = FakeClock()
    late = {"done": False}

    def source():
        for item in BAG:
            if item[2] == b"a1" and not late["done"]:
                clock.now += 0.3  # a 300 ms stall of the machine while reading
                late["done"] = True
            yield item

    published = []
    stats = Playback(source, 1.0, clock=clock, sleep=clock.sleep).run(lambda t, d: published.append(clock()))
    start = published[0]
    assert published[2] - start == pytest.approx(0.302)  # a1 is late...
    assert published[4] - start == pytest.approx(0.5)  # ...b1 is on time: the schedule is absolute
    # the player reports its lateness: a1 0.292 s, a2 (due with a1) 0.292 s, the others on time
    assert stats.max_lateness_s == pytest.approx(0.292) and stats.median_lateness_s() == pytest.approx(0.0)


def test_loop_restarts_bag_time_and_stop_ends_it():
    published, stats, _ = play(loop=True, stop_after=12)
    assert len(published) == 12 and stats.passes == 3
    first_of_second_pass = published[5][0]
    assert first_of_second_pass - published[4][0] == pytest.approx(0.0)  # starts again right after the end
    assert published[6][0] - first_of_second_pass == pytest.approx(0.002)


def test_bag_time_follows_the_wall_clock_times_the_rate():
    clock = FakeClock()
    times = []
    playback = Playback(lambda: iter(BAG), 2.0, clock=clock, sleep=clock.sleep)
    assert playback.bag_time_ns() is None
    playback.run(lambda t, d: times.append(playback.bag_time_ns()) if t == "/b" and d == b"b1" else None)
    assert times == [pytest.approx(1500 * MS, abs=1000)]


def test_bad_rate_and_remaps_are_refused():
    with pytest.raises(ValueError):
        Playback(lambda: iter(BAG), 0.0)
    assert parse_remaps(["/a:=/x", "/b:=/y/z"]) == {"/a": "/x", "/b": "/y/z"}
    for bad in ("/a", ":=/x", "/a:="):
        with pytest.raises(ValueError, match="OLD:=NEW"):
            parse_remaps([bad])


def test_topic_selection_and_unknown_types():
    recorded = {"/clock": "rosgraph_msgs/msg/Clock", "/a": "std_msgs/msg/String", "/thing": "fake_msgs/msg/Thing"}
    chosen, warnings = select_topics(recorded, None, clock=True)
    assert chosen == ["/a", "/thing"] and "recorded /clock is not played" in warnings[0]
    chosen, warnings = select_topics(recorded, ["/a", "/missing"], clock=False)
    assert chosen == ["/a"] and "/missing" in warnings[0]
    classes, unknown = resolve_classes({t: recorded[t] for t in ("/a", "/thing")},
                                       lambda m: str if m == "std_msgs/msg/String" else None)
    assert classes == {"/a": str} and unknown == {"/thing": "fake_msgs/msg/Thing"}


def test_qos_is_adapted_to_every_offer():
    reliable, best_effort = make_qos(QosReliability.RELIABLE), make_qos(QosReliability.BEST_EFFORT)
    latched = make_qos(durability=QosDurability.TRANSIENT_LOCAL)
    assert adapted_policies([reliable, reliable]) == (QosReliability.RELIABLE, QosDurability.VOLATILE)
    assert adapted_policies([reliable, best_effort]) == (QosReliability.BEST_EFFORT, QosDurability.VOLATILE)
    assert adapted_policies([latched]) == (QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL)
    assert adapted_policies([latched, reliable])[1] == QosDurability.VOLATILE
    assert incompatible(best_effort, QosReliability.RELIABLE, QosDurability.VOLATILE) == ["offers best_effort, subscribed reliable"]
    assert incompatible(reliable, QosReliability.BEST_EFFORT, QosDurability.VOLATILE) == []
    assert incompatible(reliable, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL)
