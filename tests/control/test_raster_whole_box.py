"""Closed loop over the whole workspace box (5 x 5 x 3 points, +-50 um lateral, +-9 um axial), offline.

Each point is a bead held at its setpoint by the minimum-variance law (no
buoyancy here: the inverse model's own effect alone;
hexapole_experiments.whole_box_raster runs it). With the exact inverse every
point's std matches the exact theory and its mean error is zero; with eq. (9)
the far points keep the steady offset that the uncancelled bias force
predicts (inverse_model_error.steady_offset_m). Tolerances: standard errors
of the std and of the mean of one point's record from the theory's
autocovariance; with 225 (point, axis) pairs a single-pair bound of 4 SE keeps
the chance of any false failure near 1.4 %, and the share beyond 3 SE and the
mean square of the z-scores are checked against what the standard errors claim.
"""

from __future__ import annotations

import numpy as np
import pytest

from hexapole_control.exact_inverse_force_model import ExactInverseForceModel
from hexapole_control.inverse_force_model import InverseForceModel
from hexapole_experiments.whole_box_raster import GRID_M, expected, predicted_offsets_m, raster_deviation_m

N = 2000


@pytest.fixture(scope="module")
def exact_run():
    return raster_deviation_m(ExactInverseForceModel(), N, seed=81)


def test_exact_inverse_gives_the_same_trap_everywhere_in_the_box(exact_run):
    std_expected, std_rel_se, mean_se = expected(ExactInverseForceModel(), N)
    std_z = (exact_run.std(axis=0) / std_expected - 1) / std_rel_se  # (points, 3)
    mean_z = exact_run.mean(axis=0) / mean_se
    assert np.all(np.abs(std_z) <= 4), np.abs(std_z).max()
    assert np.all(np.abs(mean_z) <= 4), np.abs(mean_z).max()
    for z in (std_z, mean_z):  # 225 pairs: beyond 3 SE at the nominal 0.27 % rate, so a handful at most
        assert np.sum(np.abs(z) > 3) <= 3
        assert np.mean(z**2) == pytest.approx(1.0, abs=4 * np.sqrt(2 / z.size))  # the spread the standard errors claim


def test_eq9_leaves_the_predicted_offsets_at_the_far_points(exact_run):
    linear = InverseForceModel()
    measured = raster_deviation_m(linear, N, seed=81)
    _, _, mean_se = expected(linear, N)
    predicted = predicted_offsets_m(linear)
    mean = measured.mean(axis=0)
    assert np.all(np.abs(mean - predicted) <= 4 * mean_se), np.abs((mean - predicted) / mean_se).max()
    far = np.linalg.norm(GRID_M[:, :2], axis=1) > 60e-6  # the four lateral corners, three heights each
    dof = 3 * np.sum(far)
    eq9_chi2 = np.sum((mean[far] / mean_se) ** 2)
    exact_chi2 = np.sum((exact_run.mean(axis=0)[far] / mean_se) ** 2)
    assert eq9_chi2 > dof + 10 * np.sqrt(2 * dof)  # the degradation is real: far from zero
    assert abs(exact_chi2 - dof) < 4 * np.sqrt(2 * dof)  # and the exact inverse has none
    assert np.max(np.linalg.norm(predicted, axis=1)) > 20e-9


def test_the_report_section_beyond_the_paper_lists_every_configuration():
    """scripts/reproduce-paper --beyond-paper appends this section; six rows, exact-inverse offsets zero where predicted."""
    from hexapole_experiments.whole_box_raster import beyond_the_paper_markdown

    text = beyond_the_paper_markdown(n_steps=400)
    rows = [line for line in text.splitlines() if line.startswith("| eq. 9") or line.startswith("| exact")]
    assert len(rows) == 6
    predicted = [float(row.split("|")[5]) for row in rows]
    assert predicted[3] == 0.0 and predicted[5] == 0.0 and predicted[0] > 20.0  # exact/no buoyancy, observer; eq. 9's corner
