"""The steal-time sampler of the real-time benchmark (hexapole_bringup.hypervisor_steal): parsing, bursts, late frames."""

from __future__ import annotations

import time

from hexapole_bringup import hypervisor_steal
from hexapole_bringup.hypervisor_steal import StealEvent, late_near_steal, read_steal_ticks, summary

STAT = """cpu  2006971 11448 164343 553150 1412 0 2180 5593 0 0
cpu0 975043 6047 80141 307337 258 0 858 2771 0 0
cpu1 1031927 5401 84202 245813 1154 0 1321 2822 0 0
intr 123 4 5
"""


def test_the_steal_field_is_read_per_cpu_and_the_total_line_is_left_out():
    assert read_steal_ticks(STAT) == {0: 2771, 1: 2822}
    assert read_steal_ticks("cpu0 1 2 3\n") == {}  # an old kernel without the field


def test_a_burst_is_the_run_of_consecutive_samples_with_steal():
    tick = 0.01
    events = [StealEvent(10.00, 1, tick), StealEvent(10.02, 1, 2 * tick), StealEvent(10.04, 1, tick),  # one 40 ms burst
              StealEvent(11.00, 1, tick), StealEvent(10.5, 0, tick)]
    text = summary(events, [0, 1], window_s=10.0, period_s=0.02)
    assert text == "cpu0 10 ms (0.10%), longest 10 ms; cpu1 50 ms (0.50%), longest 40 ms"


def test_late_frames_are_counted_near_steal_on_the_loop_cpus_only():
    events = [StealEvent(5.0, 1, 0.05), StealEvent(8.0, 0, 0.05)]
    late = [4.95, 5.08, 5.2, 8.0]
    assert late_near_steal(late, events, {1}, within_s=0.1) == 2  # 4.95 and 5.08; 8.0 is near steal on cpu0 only
    assert late_near_steal(late, events, {0, 1}, within_s=0.1) == 3
    assert late_near_steal(late, [], {1}, within_s=0.1) == 0


def test_the_sampler_runs_and_stops():
    sampler = hypervisor_steal.StealSampler(period_s=0.01)
    with sampler:
        time.sleep(0.05)
    assert not sampler._thread.is_alive()
    assert all(e.steal_s > 0 for e in sampler.events)  # whatever the host did meanwhile, only increases are kept
