"""The simulator's truth actuator: the force model, plus pole saturation beyond 1.5 A (Fig. 9)."""

import numpy as np
import pytest

from hexapole_control.actuator_geometry import to_actuation, to_measurement
from hexapole_control.force_model import normalised_force
from hexapole_control.inverse_force_model import InverseForceModel
from hexapole_sim.actuator_truth import ActuatorTruth

truth = ActuatorTruth()
PATTERN = np.array([1.0, -1.0, -1.0, -1.0, -1.0, -1.0])  # the x-axis pattern of physics.md: F_hat_x = 16


def gain_at(i_max_a: float) -> float:
    """Force gain k_Ihat (N) the truth model gives at I_max, from the centre force of PATTERN."""
    force = truth.force_n(np.zeros(3), PATTERN * i_max_a)
    return np.linalg.norm(force) / np.linalg.norm(normalised_force(np.zeros(3), PATTERN))


def test_force_gain_is_calibrated_and_quadratic_below_the_knee():
    assert gain_at(1.2) == pytest.approx(0.53e-12, rel=1e-12)
    for current in (0.4, 0.8, 1.0, 1.5):
        assert gain_at(current) == pytest.approx(0.53e-12 * (current / 1.2) ** 2, rel=1e-12)
    assert np.linalg.norm(truth.force_n(np.zeros(3), PATTERN * 1.2)) == pytest.approx(8.48e-12, rel=1e-3)


def test_gain_grows_more_slowly_beyond_the_knee():
    ideal = lambda current: 0.53e-12 * (current / 1.2) ** 2
    ratios = [gain_at(c) / ideal(c) for c in (1.6, 1.8, 2.0)]
    assert all(r < 1.0 for r in ratios) and ratios[0] > ratios[1] > ratios[2]
    assert np.all(np.diff([gain_at(c) for c in np.linspace(1.0, 2.5, 16)]) > 0)  # still rising: saturation, not collapse


def test_truth_equals_the_controllers_model_below_the_knee():
    model = InverseForceModel()
    rng = np.random.default_rng(4)
    for _ in range(20):
        p = rng.uniform(-20e-6, 20e-6, 3)
        allocation = model.allocate(rng.normal(size=3) * 1e-12, p)
        expected = to_measurement(model.force_gain_n * normalised_force(to_actuation(p) / model.pole_distance_m, allocation.i_hat))
        assert np.allclose(truth.force_n(p, allocation.currents_a), expected, rtol=1e-12, atol=1e-25)
