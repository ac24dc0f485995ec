"""The simulator's truth actuator: the force model, plus yoke saturation beyond I_max = 1.5 A (Fig. 9)."""

import numpy as np
import pytest

from hexapole_control.actuator_geometry import to_actuation, to_measurement
from hexapole_control.force_model import normalised_force
from hexapole_control.inverse_force_model import InverseForceModel
from hexapole_sim.actuator_truth import ActuatorTruth

truth = ActuatorTruth()
PATTERN = np.array([1.0, -1.0, -1.0, -1.0, -1.0, -1.0])  # the one-axis pattern of the force model (all six coils at I_max): F_hat_x = 16


def calibrated_gain(i_max_a: float) -> float:
    """Force gain k_Ihat (N) a calibration at I_max measures: truth force / model force for an allocated small force, times the model's gain."""
    model = InverseForceModel(0.53e-12 * (i_max_a / 1.2) ** 2, i_max_a)
    desired = np.array([0.05e-12, -0.03e-12, 0.04e-12])
    allocation = model.allocate(desired, np.zeros(3))
    ratio = truth.force_n(np.zeros(3), allocation.currents_a) / allocation.applied_force_n
    assert np.allclose(ratio, ratio[0], rtol=1e-9)  # every axis alike (the paper's Fig. 9)
    return model.force_gain_n * ratio[0]


def knee_factor(i_max_a: float) -> float:
    """(g(S) / S)^2 with S = 3 I_max under the default bias (1, 1, -1): the module's yoke model."""
    total = 3 * i_max_a
    return ((4.5 + 0.3 * (total - 4.5)) / total) ** 2 if total > 4.5 else 1.0


def test_force_gain_is_calibrated_and_quadratic_below_the_knee():
    assert calibrated_gain(1.2) == pytest.approx(0.53e-12, rel=1e-12)
    for current in (0.4, 0.8, 1.0, 1.5):
        assert calibrated_gain(current) == pytest.approx(0.53e-12 * (current / 1.2) ** 2, rel=1e-12)


def test_gain_grows_more_slowly_beyond_the_knee():
    ideal = lambda current: 0.53e-12 * (current / 1.2) ** 2
    ratios = [calibrated_gain(c) / ideal(c) for c in (1.6, 1.8, 2.0)]
    assert ratios == pytest.approx([knee_factor(c) for c in (1.6, 1.8, 2.0)], rel=1e-9)
    assert 1.0 > ratios[0] > ratios[1] > ratios[2]
    assert np.all(np.diff([calibrated_gain(c) for c in np.linspace(1.0, 2.5, 16)]) > 0)  # still rising: saturation, not collapse


def test_the_saturation_depends_on_the_summed_current_not_on_the_commanded_force():
    model = InverseForceModel(0.53e-12 * (1.8 / 1.2) ** 2, 1.8)
    rng = np.random.default_rng(7)
    for _ in range(10):  # any allocated force, up to capacity: the same factor
        allocation = model.allocate(rng.normal(size=3) * 2e-12, rng.uniform(-5e-6, 5e-6, 3))
        assert np.sum(np.abs(allocation.currents_a)) == pytest.approx(3 * 1.8, rel=1e-12)
    # the unallocated one-axis pattern (all six coils at I_max) saturates already at 1.2 A
    force = np.linalg.norm(truth.force_n(np.zeros(3), PATTERN * 1.2))
    assert force == pytest.approx(8.48e-12 * ((4.5 + 0.3 * (7.2 - 4.5)) / 7.2) ** 2, rel=1e-3)


def test_refuses_a_slope_outside_0_1():
    with pytest.raises(ValueError, match="saturation_slope"):
        ActuatorTruth(saturation_slope=0.0)



def test_truth_equals_the_controllers_model_below_the_knee():
    model = InverseForceModel()
    rng = np.random.default_rng(4)
    for _ in range(20):
        p = rng.uniform(-20e-6, 20e-6, 3)
        allocation = model.allocate(rng.normal(size=3) * 1e-12, p)
        expected = to_measurement(model.force_gain_n * normalised_force(to_actuation(p) / model.pole_distance_m, allocation.i_hat))
        assert np.allclose(truth.force_n(p, allocation.currents_a), expected, rtol=1e-12, atol=1e-25)
