"""AnswerStamp: an answer in lock-step carries its tick's time even when the node's clock lags a tick."""

from __future__ import annotations

import numpy as np

from hexapole_control.answer_stamp import AnswerStamp

TS = 5_000_000  # ns


def test_a_late_clock_is_corrected_to_the_tick_and_a_right_one_kept():
    stamp, delay = AnswerStamp(), 2 * TS
    rng = np.random.default_rng(3)
    ticks = 1_000_000_000 + TS * np.arange(1, 500)
    late = rng.random(len(ticks)) < 0.2  # the node's clock still shows the previous tick
    late[0] = False  # the first answer sees its clock (the simulator publishes tick 0's clock well before frame 0)
    for tick_s, is_late in zip(ticks, late):
        clock_ns = int(tick_s - TS if is_late else tick_s)
        assert stamp(clock_ns, int(tick_s - delay)) == tick_s


def test_a_restarted_simulation_forgets_the_old_lag():
    stamp = AnswerStamp()
    assert stamp(10_000_000_000, 9_990_000_000) == 10_000_000_000  # lag 10 ms
    assert stamp(1_000_000_000, 999_000_000) == 1_000_000_000  # the clock went back: the lag is learnt again (1 ms), not 10 ms kept
    assert stamp(1_005_000_000, 1_004_000_000) == 1_005_000_000
