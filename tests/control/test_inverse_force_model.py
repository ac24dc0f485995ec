import re
from pathlib import Path

import numpy as np
import pytest

from hexapole_control.actuator_geometry import POLE_DISTANCE_M, to_actuation, to_measurement
from hexapole_control.force_model import force_n
from hexapole_control.inverse_force_model import InverseForceModel
from hexapole_control.inverse_model_error import off_centre_force_error, sphere_models

rng = np.random.default_rng(7)
model = InverseForceModel()


def forward(i_hat, position_m):
    return to_measurement(force_n(to_actuation(position_m), i_hat, model.force_gain_n, POLE_DISTANCE_M))


def test_bias_choice_and_capacity():
    assert np.allclose(model.j_di, [4, 4, -8])
    assert np.allclose(model.capacity_n(), [2.12e-12, 2.12e-12, 4.24e-12])


def test_round_trip_at_centre_is_exact_for_feasible_forces():
    for _ in range(200):
        direction = rng.normal(size=3)
        force = direction / np.linalg.norm(direction) * rng.uniform(0, 2.0e-12)  # below the 2.12 pN minimum capacity
        allocation = model.allocate(force, np.zeros(3))
        assert not allocation.saturated
        assert np.linalg.norm(forward(allocation.i_hat, np.zeros(3)) - force) <= 1e-9 * np.linalg.norm(force)


def test_infeasible_force_is_scaled_along_its_direction_and_flagged():
    force = np.array([30e-12, -10e-12, 5e-12])
    allocation = model.allocate(force, np.zeros(3))
    assert allocation.saturated and 0 < allocation.scale < 1
    assert np.max(np.abs(allocation.i_hat)) == pytest.approx(1.0)  # the largest feasible force touches a limit
    achieved = forward(allocation.i_hat, np.zeros(3))
    assert np.allclose(achieved, allocation.scale * force, rtol=1e-9)


def test_currents_never_exceed_the_maximum():
    forces = rng.normal(size=(2000, 3)) * 10.0 ** rng.uniform(-15, -9, (2000, 1))
    positions = rng.uniform(-1, 1, (2000, 3)) * np.array([60e-6, 60e-6, 20e-6])
    allocation = model.allocate(forces, positions)
    assert np.all(np.abs(allocation.currents_a) <= model.max_current_a + 1e-15)
    assert np.all(np.isfinite(allocation.currents_a))


def test_linearised_model_matches_eq7():
    allocation = model.allocate(np.array([0.5e-12, 0.2e-12, -0.3e-12]), np.array([2e-6, -1e-6, 1e-6]))
    assert np.allclose(model.linear_force_n(allocation.i_hat, np.array([2e-6, -1e-6, 1e-6])), allocation.applied_force_n, rtol=1e-9)


def test_documented_off_centre_error_table_is_current():
    """docs/inverse-model.md holds the table of the force error off centre for both models; it must match the code,
    and the exact inverse's worst error must stay below 0.01 % (the issue's goal)."""
    text = (Path(__file__).parents[2] / "docs" / "inverse-model.md").read_text()
    number = r"\s*(\d[\d.e+-]*)\s*\|"
    rows = re.findall(r"^\|" + number * 6, text, flags=re.M)
    assert len(rows) >= 5
    linear, exact = sphere_models()
    for radius_um, median_pct, max_pct, exact_median_pct, exact_max_pct, not_converged_pct in rows:
        median, worst, _ = off_centre_force_error(float(radius_um) * 1e-6, linear)
        assert float(median_pct) == pytest.approx(100 * median, abs=0.006)
        assert float(max_pct) == pytest.approx(100 * worst, abs=0.006)
        _, exact_worst, fell_back = off_centre_force_error(float(radius_um) * 1e-6, exact)
        assert float(exact_max_pct) < 0.01 and 100 * exact_worst < 0.01
        assert float(not_converged_pct) == pytest.approx(100 * fell_back, abs=0.006)
