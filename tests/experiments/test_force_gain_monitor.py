"""k_Ihat monitoring over long offline records: a 10 % change of the true gain is flagged within the
predicted time and not before; at the true gain there is no false alarm over 10 minutes of record."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hexapole_control import controller_parameters
from hexapole_experiments.force_gain_monitor import DEFAULT_UPDATE_PERIOD_S, DEFAULT_WINDOW_S, ForceGainEstimate, ForceGainMonitor
from hexapole_sim import simulator_parameters
from hexapole_sim.closed_loop import run_offline_loop

P_SIM, P_CTRL = dict(simulator_parameters.DEFAULTS), dict(controller_parameters.DEFAULTS)
TS = P_SIM["sample_time_s"]
GAIN = P_CTRL["minimum_variance_gain_n_per_m"]


def deviations(beads, seconds, seed, gain_change_at_s=None, factor=1.1):
    """Deviation from the reference (ticks, beads, 3) of the default minimum-variance loop, the simulator's
    true force gain multiplied by `factor` from gain_change_at_s on (while running: same plant and servo)."""
    plant = simulator_parameters.make_plant({**P_SIM, "seed": seed}, batch=beads)
    servo = controller_parameters.make_servo(P_CTRL)
    n = int(round(seconds / TS))
    first = n if gain_change_at_s is None else int(round(gain_change_at_s / TS))
    records = [run_offline_loop(plant, servo, first, P_CTRL["max_current_a"])]
    if first < n:
        plant.actuator = dataclasses.replace(plant.actuator, force_gain_n=factor * plant.actuator.force_gain_n)
        records.append(run_offline_loop(plant, servo, n - first, P_CTRL["max_current_a"]))
    return np.concatenate([r.setpoint_m - r.measured_m for r in records])[:, :, :] * -1.0  # measured minus reference


def monitor_windows_apart():
    """Updates between two estimates whose windows do not overlap."""
    monitor = ForceGainMonitor(P_SIM, P_CTRL)
    return -(-monitor.window // monitor.update_every)


def monitor_run(deviation):
    """The estimates (time, estimate) of one monitor fed one bead's record."""
    monitor = ForceGainMonitor(P_SIM, P_CTRL)
    out = []
    for k, d in enumerate(deviation):
        estimate = monitor.add(k * TS, d, "minimum_variance", GAIN, np.zeros(3))
        if estimate is not None:
            out.append(estimate)
    return out


def test_a_ten_percent_gain_change_is_flagged_within_the_predicted_time_and_not_before():
    change_s = DEFAULT_WINDOW_S + 3 * DEFAULT_UPDATE_PERIOD_S
    seconds = change_s + DEFAULT_WINDOW_S + 2 * DEFAULT_UPDATE_PERIOD_S
    record = deviations(beads=2, seconds=seconds, seed=61, gain_change_at_s=change_s)
    for bead in range(record.shape[1]):
        estimates = monitor_run(record[:, bead])
        before = [e for e in estimates if e.time_s < change_s]
        after = [e for e in estimates if e.time_s >= change_s]
        assert before and not any(e.warning for e in before), [(e.time_s, e.deviation_in_se) for e in before]
        relative_se = np.mean([e.force_gain_se_n / e.force_gain_n for e in before])
        share = 3 * relative_se / 0.1  # share of the window that must hold new data (module doc)
        assert 0 < share < 1
        monitor = ForceGainMonitor(P_SIM, P_CTRL)
        # first beyond the threshold after share x window, warned confirm_updates - 1 updates later (module doc),
        # within the next update of each: the prediction, and within one window plus one update as the issue asks
        predicted = change_s + (share * monitor.window + monitor.confirm_updates * monitor.update_every) * TS
        latest = change_s + (monitor.window + monitor.update_every) * TS
        flagged = [e.time_s for e in after if e.warning]
        assert flagged and flagged[0] <= min(predicted + monitor.update_every * TS, latest), \
            (bead, predicted, [(e.time_s, round(e.deviation_in_se, 2)) for e in after])
        full = [e for e in after if e.time_s >= change_s + monitor.window * TS]
        for e in full:  # a window of new data only: the new gain within 4 SE
            assert e.force_gain_n == pytest.approx(1.1 * P_CTRL["force_gain_n"], abs=4 * e.force_gain_se_n)


@pytest.mark.slow
def test_no_false_alarm_over_ten_minutes_at_the_true_gain():
    """One bead held for 11 minutes at the true gain: every update of the 10 minutes after the first full window.

    A warning needs the estimate beyond 3 SE on one side for half a window (6 successive updates); the
    Gaussian approximation of the overlapping windows puts a false alarm somewhere in 10 minutes at 0.8 %
    (2.9 % if the SEs are 14 % optimistic; `python -m hexapole_experiments.force_gain_monitor`), so this fails
    by chance about once in 35-130 seeds. Without the confirmation a single crossing would already warn:
    13-33 %, which is why the rule exists. The estimates also carry no bias beyond their standard errors
    (their non-overlapping windows are independent)."""
    record = deviations(beads=1, seconds=DEFAULT_WINDOW_S + 600.0 + DEFAULT_UPDATE_PERIOD_S, seed=62)
    estimates = monitor_run(record[:, 0])
    assert len(estimates) >= int(600.0 / (DEFAULT_UPDATE_PERIOD_S * 1.03)), len(estimates)
    assert not any(e.warning for e in estimates), [(e.time_s, round(e.deviation_in_se, 2)) for e in estimates if e.beyond_threshold]
    z = np.array([e.deviation_in_se for e in estimates[::monitor_windows_apart()]])
    assert len(z) >= 10
    assert abs(z.mean()) < 3 / np.sqrt(len(z)) * max(1.0, z.std(ddof=1))


def test_the_warning_needs_the_crossing_to_persist_on_one_side(monkeypatch):
    """The confirmation rule alone, with the fits replaced by given deviations: a crossing that flips sides or
    pauses starts the count again."""
    monitor = ForceGainMonitor(P_SIM, P_CTRL, confirm_s=3 * 1024 * TS)
    assert monitor.confirm_updates == 3
    configured = monitor.configured_force_gain_n
    deviations_se = iter([4.0, 4.0, -4.0, -4.0, -4.0, 2.0, 5.0, 5.0, 5.0, 5.0])
    monkeypatch.setattr(monitor, "estimate", lambda record, law, gain, time_s: ForceGainEstimate(
        time_s, configured * (1 + 0.01 * next(deviations_se)), 0.01 * configured, configured, record.shape[0], 3.0))
    warnings = []
    for k in range(monitor.window + 9 * monitor.update_every):
        estimate = monitor.add(k * TS, np.zeros(3), "minimum_variance", GAIN, np.zeros(3))
        if estimate is not None:
            warnings.append((estimate.beyond_for, estimate.warning))
    assert warnings == [(1, False), (2, False), (1, False), (2, False), (3, True), (0, False), (1, False), (2, False),
                        (3, True), (4, True)]
