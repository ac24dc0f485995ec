import numpy as np

from hexapole_control.setpoint_gate import SetpointGate


def test_gate_keeps_last_valid_setpoint_and_counts_rejections():
    gate = SetpointGate()
    assert gate.offer([10e-6, -5e-6, 2e-6], "hexapole_measurement") is None
    for bad, frame in (([np.nan, 0, 0], "hexapole_measurement"), ([0, np.inf, 0], ""), ([60e-6, 0, 0], ""), ([0, 0, 10e-6], ""), ([0, 0, 0], "map")):
        assert gate.offer(bad, frame) is not None
    assert gate.rejected == 5
    assert np.allclose(gate.setpoint_m, [10e-6, -5e-6, 2e-6])


def test_setpoints_the_camera_cannot_measure_are_refused_with_the_reason():
    """Through images (issue 10): outside the field of view where a tracking ROI fits on the sensor, or outside the
    z model's range less its margin, a setpoint inside the workspace box is refused with the reason."""
    from hexapole_common.sensor_geometry import SensorGeometry
    from hexapole_tracker.tracker_geometry import measurable_limits

    lateral, _ = measurable_limits(SensorGeometry(sensor_px=(1024, 1024)), None)  # a smaller sensor: +-44.2 um trackable
    gate = SetpointGate(field_of_view_half_width_m=lateral, z_range_m=(-2.7e-6, 2.7e-6))
    assert gate.offer([40e-6, -40e-6, 2.5e-6], "") is None
    assert "field of view" in gate.offer([48e-6, 0.0, 0.0], "")
    assert "field of view" in gate.offer([0.0, -45e-6, 0.0], "")
    assert "z model's range" in gate.offer([0.0, 0.0, 3e-6], "")
    assert "z model's range" in gate.offer([0.0, 0.0, -2.8e-6], "")
    assert gate.rejected == 4 and np.allclose(gate.setpoint_m, [40e-6, -40e-6, 2.5e-6])
    default = measurable_limits(SensorGeometry(), None)  # the default 204.8 um sensor: the +-50 um workspace box governs
    assert min(default[0]) > 50e-6 and default[1] == (0.0, 0.0)
