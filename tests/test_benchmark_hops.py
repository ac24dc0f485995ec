"""benchmark_loop.hop_rows: where a real-time run's answers lost their time, from the stamps of its saved messages."""

import numpy as np

from hexapole_bringup.benchmark_loop import hop_rows

TS_NS, DELAY = 5_000_000, 2


def raw_run(frames: int, late: dict[int, tuple[float, float]], unanswered: set[int]) -> dict:
    """A saved run's arrays: frame n exposed at n t_s, published at its tick (+ d t_s); its command stamped 1 ms after
    the tick and applied 1 ms later, except the late ones (ms after the tick: command, applied) and the unanswered."""
    stamps = np.arange(frames, dtype=np.int64) * TS_NS + 10**12
    answered = [n for n in range(frames) if n not in unanswered]
    command_ms = {n: late.get(n, (1.0, 2.0))[0] for n in answered}
    applied_ms = {n: late.get(n, (1.0, 2.0))[1] for n in answered}
    tick = lambda n: stamps[n] + DELAY * TS_NS  # noqa: E731
    return {
        "sample_time_s": TS_NS * 1e-9, "delay_steps": DELAY, "window_s": np.array([0.0, 1e12]),
        "frame_receipt_s": np.full(frames, 1.0), "frame_stamp_ns": stamps,
        "command_measurement_stamp_ns": stamps[answered],
        "command_stamp_ns": np.array([tick(n) + round(command_ms[n] * 1e6) for n in answered], dtype=np.int64),
        "applied_measurement_stamp_ns": stamps[answered],
        "applied_stamp_ns": np.array([tick(n) + round(applied_ms[n] * 1e6) for n in answered], dtype=np.int64),
    }


def test_hops_name_the_late_frames_and_the_hop_they_lost_time_in():
    rows = hop_rows(raw_run(200, late={10: (7.0, 9.0), 11: (1.0, 6.5)}, unanswered={50}))
    (label_all, all_frames), (label_late, late_frames) = rows
    assert all_frames.startswith("1.00 / ") and "; 1.00 / " in all_frames  # medians: 1 ms to the controller, 1 ms on to the output
    assert "3 late frames (1 without a command)" in label_late
    to_controller, to_output = late_frames.split("; ")
    assert to_controller.startswith("4.00 / ")  # the median of 7 and 1 ms (the unanswered frame has no command)
    assert to_output.startswith("3.75 / ")  # the median of 2 and 5.5 ms


def test_runs_saved_without_the_commands_give_no_hop_rows():
    raw = raw_run(20, late={}, unanswered=set())
    del raw["command_stamp_ns"]
    assert hop_rows(raw) == []
