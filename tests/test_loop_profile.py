"""hexapole_bringup.loop_profile's CPU accounts: each timed call's time exclusive of the timed calls inside it."""

from __future__ import annotations

import time

from hexapole_bringup.loop_profile import CpuAccounts, summary


def busy(seconds: float) -> float:
    """Burn this thread's CPU for about `seconds`; return the CPU time it took."""
    start = time.thread_time()
    while time.thread_time() - start < seconds:
        pass
    return time.thread_time() - start


def test_nested_calls_are_split_into_exclusive_times_that_add_up():
    accounts = CpuAccounts()
    inner_own = []
    inner = accounts.timed("inner", lambda: inner_own.append(busy(0.02)))

    def outer_body():
        busy(0.01)
        inner()
        inner()
        busy(0.01)

    outer = accounts.timed("outer", outer_body)
    start = time.thread_time()
    outer()
    whole = time.thread_time() - start
    (outer_s, outer_calls), (inner_s, inner_calls) = accounts.totals[("MainThread", "outer")], accounts.totals[("MainThread", "inner")]
    assert (outer_calls, inner_calls) == (1, 2)
    assert inner_s >= sum(inner_own)  # the inner calls' own CPU is theirs, not the caller's
    assert 0.02 <= outer_s < 0.02 + (inner_s - sum(inner_own)) + 0.005  # the caller keeps only its own busy time (plus clock reads)
    assert abs(outer_s + inner_s - whole) < 0.002  # nothing counted twice, nothing lost


def test_summary_per_frame_puts_callbacks_together_and_keeps_the_rest():
    accounts = {"MainThread|executor": [0.2, 400], "MainThread|callback /a": [0.1, 100], "MainThread|timer T": [0.1, 100],
                "lockstep|core: render": [0.5, 100]}
    per_frame = summary(accounts, 100)
    assert per_frame == {"executor": 2.0, "node's own Python (callbacks, messages)": 2.0, "core: render": 5.0}
