import numpy as np
import pytest

from hexapole_control.bead import BeadProperties
from hexapole_control.controllers import MinimumVarianceController, ProportionalController, paper_stability_bound_n_per_m

bead = BeadProperties()
TS = 0.005


def test_paper_constants():
    assert bead.drag_n_s_per_m == pytest.approx(2.64e-8, rel=1e-3)
    assert bead.brownian_step_std_m(TS) == pytest.approx(39e-9, rel=0.01)
    assert MinimumVarianceController.optimal_gain_n_per_m(bead.drag_n_s_per_m, TS) == pytest.approx(1.76e-6, rel=1e-3)


def test_proportional_bound_is_the_discrete_one():
    bound = paper_stability_bound_n_per_m("proportional", 2, TS, bead.drag_n_s_per_m)
    assert bound == pytest.approx(0.6180 * bead.drag_n_s_per_m / TS, rel=1e-3)
    assert bound == pytest.approx(3.27e-6, rel=0.005)


@pytest.mark.parametrize("delay", [1, 2, 3, 4])
def test_minimum_variance_is_deadbeat(delay):
    """Noise-free integrator with a d-step delay under the optimal law: after a step of the setpoint
    the bead is there one sample later and stays; the measurement shows it d samples after that."""
    gain = MinimumVarianceController.optimal_gain_n_per_m(bead.drag_n_s_per_m, TS, delay)
    law = MinimumVarianceController(gain, delay)
    x, pipeline = 0.0, [0.0] * delay
    true, measured = [], []
    for _ in range(3 * delay + 6):
        force = law.desired_force(np.array(1e-7 - pipeline[0]))
        law.commit(force)
        measured.append(pipeline[0])
        pipeline = pipeline[1:] + [x]
        x = x + TS / bead.drag_n_s_per_m * float(force)
        true.append(x)
    assert np.allclose(true, 1e-7, rtol=1e-12)
    assert np.allclose(measured[: delay + 1], 0.0) and np.allclose(measured[delay + 1:], 1e-7, rtol=1e-12)


def test_laws_broadcast_gains_over_batches():
    law = ProportionalController(np.array([1e-6, 2e-6]))
    assert np.allclose(law.desired_force(np.ones((2, 3)) * 1e-7), [[1e-13] * 3, [2e-13] * 3])
