"""scripts/watch's summary line: statistics of the interval's ticks, the safe state and the refusals shown."""

import numpy as np
from hexapole_msgs.msg import CoilCurrents, ControllerStatus

from hexapole_bringup.loop_monitor import summary_line


def status(measured_x_m: float, saturated: bool = False) -> ControllerStatus:
    s = ControllerStatus(mode="minimum_variance", gain_n_per_m=1.76e-6, saturated=saturated, rejected_setpoints=2)
    s.setpoint_m.x = 1e-6
    s.error_m.x = 1e-6 - measured_x_m
    return s


def test_summary_of_an_interval():
    xs = np.array([0.9e-6, 1.0e-6, 1.1e-6, 1.0e-6])
    applied = [CoilCurrents(currents_a=[0.5, -0.7, 0.1, 0.0, 0.2, 0.3])]
    line = summary_line([status(x, saturated=(i == 0)) for i, x in enumerate(xs)], applied)
    assert "minimum_variance 1.76 uN/m" in line and "reference [1.0, 0.0, 0.0] um" in line
    assert f"std [{round(xs.std() * 1e9, 1)}, 0.0, 0.0] nm (4 ticks)" in line
    assert "saturated 25%" in line and "max |I| 0.700 A" in line and "2 setpoints" in line and "SAFE" not in line
    applied[0].safe_state = True
    assert "SAFE STATE" in summary_line([status(1e-6)], applied)


def test_no_status_says_so():
    assert "no controller status" in summary_line([], [])
