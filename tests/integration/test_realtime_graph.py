"""The node graph in real time (200 Hz wall-clock timer): the bead is trapped and frames are answered."""

from __future__ import annotations

import numpy as np
from hexapole_msgs.msg import BeadPosition, CoilCurrents

from hexapole_common.ros_conventions import CONTROL_QOS, TOPIC_APPLIED, TOPIC_BEAD_POSITION, point_to_array, stamp_key
from hexapole_bringup.graph import CONTROLLER, SIMULATOR, Graph

FRAMES = 600  # 3 s at 200 Hz
SETTLE = 200  # frames after the bead is back in the trap, before the window starts
RECENT = 50  # frames that show the loop running: most answered, and the bead near the origin
# Before the controller is up the bead diffuses freely (about 1.8 um per axis in 10 s of a slow start-up), and a
# loop whose first frames are answered late pulls it back more slowly; the window starts once the loop is really
# running, not a fixed number of frames after its first answer (which once left the bead 1.8 um out at CI).
SIGMA = 80e-9  # the spread per axis under P at 1 uN/m (exact theory 80 nm, docs/theory.md)
# The P law, not minimum variance: in real time a missed deadline adds a sample of delay, and the minimum-variance
# law designed for d = 2 is unstable at d = 3 (pole radius 1.18), while P at 1 uN/m keeps radius 0.84 (docs/graph.md).


def test_realtime_graph_traps_and_answers_frames(probe, params_file, tmp_path):
    path = params_file({SIMULATOR: {"seed": 11}, CONTROLLER: {"mode": "proportional", "proportional_gain_n_per_m": 1.0e-6}})
    positions = probe.collect(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
    applied = probe.collect(CoilCurrents, TOPIC_APPLIED, CONTROL_QOS)

    def trapped() -> bool:  # most recent frames answered, and the bead laterally within 4 sigma of the origin (all 100 values: 99 % for a trapped bead)
        recent = list(positions[-RECENT - 20:-20])  # 20 frames (0.1 s) back, so that their answers have arrived
        if len(recent) < RECENT:
            return False
        answers = {stamp_key(m.measurement_stamp) for m in list(applied)[-4 * RECENT:]}
        answered = sum(stamp_key(m.header.stamp) in answers for m in recent)
        lateral = np.array([point_to_array(m.position)[:2] for m in recent])
        return answered >= 0.9 * RECENT and bool(np.all(np.abs(lateral) < 4 * SIGMA))

    with Graph(path, tmp_path / "logs", time_mode="realtime"):
        probe.wait_for(trapped, 120, "the real-time loop to close and trap the bead")
        start = len(positions) + SETTLE
        # 20 frames (0.1 s) beyond the window, so that the answers to its last frames have arrived
        probe.wait_for(lambda: len(positions) >= start + FRAMES + 20, 120, f"{FRAMES} frames after settling")
        window = list(positions[start:start + FRAMES])
        answered_stamps = {stamp_key(m.measurement_stamp) for m in list(applied)}

    measured = np.array([point_to_array(m.position) for m in window])
    assert np.all(np.abs(measured[:, :2].mean(axis=0)) < 3 * SIGMA)  # lateral: trapped at the origin
    assert np.all(measured.std(axis=0) < 150e-9)  # per axis; some missed deadlines widen it a little
    assert np.all(measured.std(axis=0) > SIGMA / 2)  # and the bead moves: a plant that never steps gives 0

    currents = np.array([list(m.currents_a) for m in applied])
    assert np.all(np.isfinite(currents)) and np.abs(currents).max() <= 1.2

    # A frame is answered when an applied current carries its stamp as measurement_stamp. The machine is
    # shared and noisy (other jobs, Python GC, DDS): real time cannot promise every frame, so 90 % is asked.
    answered = sum(stamp_key(m.header.stamp) in answered_stamps for m in window)
    assert answered / FRAMES >= 0.9, f"{answered} of {FRAMES} frames answered"
