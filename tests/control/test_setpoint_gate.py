import numpy as np

from hexapole_control.setpoint_gate import SetpointGate


def test_gate_keeps_last_valid_setpoint_and_counts_rejections():
    gate = SetpointGate()
    assert gate.offer([10e-6, -5e-6, 2e-6], "hexapole_measurement") is None
    for bad, frame in (([np.nan, 0, 0], "hexapole_measurement"), ([0, np.inf, 0], ""), ([60e-6, 0, 0], ""), ([0, 0, 10e-6], ""), ([0, 0, 0], "map")):
        assert gate.offer(bad, frame) is not None
    assert gate.rejected == 5
    assert np.allclose(gate.setpoint_m, [10e-6, -5e-6, 2e-6])
