"""machine_stops: stops seen on every CPU at once by SCHED_FIFO 99 sleepers, and late frames near them."""

import time

from hexapole_bringup.machine_stops import Gap, MachineStop, MachineStopProbe, late_near, machine_stops


def test_a_stop_is_a_gap_on_every_cpu_at_the_same_moment():
    gaps = [
        Gap(10.000, 0, 0.025), Gap(10.001, 1, 0.026),  # both CPUs: one stop of at least 25 ms
        Gap(20.000, 0, 0.030),  # one CPU only: that CPU's own work (an interrupt), not the machine
        Gap(30.000, 0, 0.012), Gap(30.020, 1, 0.012),  # 20 ms apart: two separate gaps, not one stop
    ]
    assert machine_stops(gaps, [0, 1]) == [MachineStop(10.000, 0.025)]
    assert len(machine_stops(gaps, [0])) == 3  # on a one-CPU machine every gap is the machine's


def test_late_frames_near_a_stop_are_counted():
    stops = [MachineStop(10.0, 0.03), MachineStop(50.0, 0.01)]
    assert late_near([9.95, 10.05, 10.2, 49.99, 70.0], stops, 0.1) == 3
    assert late_near([1.0], [], 0.1) == 0


def test_the_probe_runs_its_sleepers_or_says_why_not():
    with MachineStopProbe(gap_s=0.5) as probe:  # a 0.5 s gap: nothing on a working machine
        time.sleep(0.3)
    assert probe.refused == "" or "not permitted" in probe.refused  # without the right to SCHED_FIFO: the reason
    assert all(gap.cpu in probe.cpus for gap in probe.gaps)


def test_an_invalid_priority_is_refused_with_the_reason():
    probe = MachineStopProbe(priority=100).start()  # SCHED_FIFO priorities end at 99
    probe.stop()
    assert "Invalid argument" in probe.refused and probe.gaps == []
