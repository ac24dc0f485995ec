"""The modes of a real-time run's ticks from the probe's stamps (hexapole_bringup.realtime_modes): which frame's
command the plant held over each tick, or the previous current, or zero."""

import numpy as np
import pytest

from hexapole_bringup.realtime_modes import describe, mode_shares, tick_modes
from hexapole_control.closed_loop_theory import COMMAND, HOLD, ZERO

TS = 5_000_000  # ns
TICKS = np.arange(1, 41) * TS + 1_700_000_000 * 10**9


def answers(latency_ns: dict, skip=(), zero=(), count=36):
    """Frame j (stamp tick j) goes out at tick j + 2 and is applied latency_ns.get(j, 1 ms) after it."""
    rows = [(TICKS[j + 2] + latency_ns.get(j, 1_000_000), TICKS[j], j in zero) for j in range(count) if j not in skip]
    applied, frame, is_zero = (np.array(c) for c in zip(*rows))
    return applied, frame, is_zero


def modes_of(*args, **kwargs):
    return tick_modes(TICKS, *answers(*args, **kwargs), input_timeout_s=0.05)


def test_answers_within_the_period_are_commands_of_delay_two():
    modes = modes_of({})
    assert modes[:3] == [(2, ZERO)] * 3  # before the first applied current
    assert modes[3:39] == [(2, COMMAND)] * 36


def test_a_late_answer_is_a_held_tick_and_never_applied_when_the_next_is_on_time():
    """Frame 10's answer arrives after tick 13 (6 ms after tick 12), frame 11's within tick 13: tick 13 holds frame 9's
    current, tick 14 gets frame 11's, so frame 10's command never acts."""
    modes = modes_of({10: 6_000_000, 11: 1_500_000})
    assert modes[13] == (2, HOLD) and modes[12] == (2, COMMAND) and modes[14] == (2, COMMAND)
    assert modes[3:39].count((2, HOLD)) == 1 and (3, COMMAND) not in modes


def test_late_answers_in_a_row_act_with_their_longer_delay():
    """Frame 10 answered in tick 13 (after it), frame 11 in tick 14 just after it, frame 12 on time: tick 13 holds,
    tick 14 gets frame 10's command (delay 14 - 10 - 1 = 3), tick 15 frame 12's (frame 11's is overtaken)."""
    modes = modes_of({10: 6_000_000, 11: 5_500_000})
    assert modes[12:16] == [(2, COMMAND), (2, HOLD), (3, COMMAND), (2, COMMAND)]


def test_zero_current_and_stale_currents_are_zero():
    modes = modes_of({}, zero={20})  # the safe state answering frame 20, applied in tick 22
    assert modes[23] == (2, ZERO) and modes[24] == (2, COMMAND)
    stale = modes_of({}, skip=set(range(20, 36)))  # nothing after frame 19's answer (stamped 1 ms into tick 21): held while
    assert stale[22] == (2, COMMAND)  # not older than input_timeout_s = 10 ticks, then zero
    assert stale[23:32] == [(2, HOLD)] * 9 and stale[32:] == [(2, ZERO)] * (len(TICKS) - 32)


def test_shares_and_description():
    shares = mode_shares([(2, COMMAND)] * 6 + [(3, COMMAND), (2, HOLD), (2, HOLD), (2, ZERO)])
    assert shares == {(2, COMMAND): 0.6, (2, HOLD): 0.2, (3, COMMAND): 0.1, (2, ZERO): 0.1}
    assert describe(shares) == "2: 60.00%, 3: 10.00%, held: 20.00%, zero: 10.00%"


def test_bad_input_is_refused():
    applied, frame, zero = answers({})
    with pytest.raises(ValueError, match="one length"):
        tick_modes(TICKS, applied, frame[:-1], zero, 0.05)
    with pytest.raises(ValueError, match="strictly increasing"):
        tick_modes(TICKS[::-1], applied, frame, zero, 0.05)
