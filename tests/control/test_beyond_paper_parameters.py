"""Controller parameters of the exact inverse and the disturbance observer: defaults, refusals, the servo they build."""

import numpy as np

from hexapole_control import controller_parameters as cp
from hexapole_control.controllers import DisturbanceRejectingController, MinimumVarianceController
from hexapole_control.exact_inverse_force_model import ExactInverseForceModel
from hexapole_control.inverse_force_model import InverseForceModel


def test_defaults_exact_inverse_and_plain_law():
    servo = cp.make_servo(dict(cp.DEFAULTS))
    assert type(servo.inverse_model) is ExactInverseForceModel
    assert type(servo.controller) is MinimumVarianceController  # the paper's law unless asked otherwise


def test_linearised_and_disturbance_rejection_are_selectable():
    servo = cp.make_servo({**cp.DEFAULTS, "inverse_model": "linearised", "disturbance_rejection": True})
    assert type(servo.inverse_model) is InverseForceModel
    assert isinstance(servo.controller, DisturbanceRejectingController)
    assert servo.controller.observer.alpha == np.float64(-np.expm1(-0.005 / cp.DEFAULTS["disturbance_observer_time_constant_s"]))
    lateral = cp.make_servo({**cp.DEFAULTS, "mode": "lateral", "disturbance_rejection": True})
    assert type(lateral.controller) is MinimumVarianceController  # the z calibration keeps the plain law


def test_bad_values_are_refused_with_the_reason():
    assert "inverse_model" in cp.check({**cp.DEFAULTS, "inverse_model": "newton"})
    for tau in (0.0, -1.0, float("nan"), 0.001):
        assert "disturbance_observer_time_constant_s" in cp.check({**cp.DEFAULTS, "disturbance_observer_time_constant_s": tau})
    assert {"inverse_model", "disturbance_rejection", "disturbance_observer_time_constant_s"} <= cp.LIVE_PARAMETERS
    assert {"inverse_model", "disturbance_rejection", "disturbance_observer_time_constant_s"} <= set(cp.DESCRIPTIONS)
