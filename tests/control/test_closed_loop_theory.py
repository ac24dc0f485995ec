import numpy as np
import pytest

from hexapole_control.bead import BeadProperties
from hexapole_control.closed_loop_theory import LoopModel, loop_statistics

bead = BeadProperties()
FIG8_GAINS = [0.32, 0.64, 0.96, 1.28, 1.44, 1.68, 1.92, 2.16]
PHYSICS_MD_STD_NM = [121, 93, 82, 78, 77, 77, 79, 83]  # the discrete theory column of docs/physical-models.md


def model(law, gain, **kw):
    return LoopModel(law, gain, bead.drag_n_s_per_m, bead.diffusion_m2_per_s, **kw)


def test_point_sampled_p_sweep_reproduces_physics_md():
    stds = [loop_statistics(model("proportional", k * 1e-6, exposure_time_s=0.0)).measured_std_m * 1e9 for k in FIG8_GAINS]
    assert np.allclose(stds, PHYSICS_MD_STD_NM, atol=0.6)


@pytest.mark.parametrize("delay", [1, 2, 3])
def test_point_sampled_minimum_variance_is_d_plus_one_eps(delay):
    gain = bead.drag_n_s_per_m / ((delay + 1) * 0.005)
    stats = loop_statistics(model("minimum_variance", gain, delay_steps=delay, exposure_time_s=0.0))
    assert stats.measured_std_m == pytest.approx(np.sqrt((delay + 1) * 2 * bead.diffusion_m2_per_s * 0.005), rel=1e-6)


def test_exposure_averaging_lowers_the_measured_minimum_variance_std():
    """The paper's explanation of its 63 nm against 68 nm in theory (Sec. IV-D)."""
    gain = bead.drag_n_s_per_m / 0.015
    point = loop_statistics(model("minimum_variance", gain, exposure_time_s=0.0)).measured_std_m
    averaged = loop_statistics(model("minimum_variance", gain)).measured_std_m
    assert point == pytest.approx(67.8e-9, abs=0.1e-9)
    assert 61e-9 < averaged < 64e-9


def test_unstable_gain_is_refused():
    with pytest.raises(ValueError, match="unstable"):
        loop_statistics(model("proportional", 4e-6))
