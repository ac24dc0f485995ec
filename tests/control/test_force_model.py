import numpy as np
import pytest

from hexapole_control.force_model import normalised_field, normalised_force, pole_charges
from hexapole_control.inverse_force_model import force_jacobian_currents, force_jacobian_position

rng = np.random.default_rng(20130401)


def eq4(i):
    """Paper eq. (4), the force at the centre, each axis."""
    pairs = [(0, 1), (2, 3), (4, 5)]
    sums = [i[a] + i[b] for a, b in pairs]
    out = []
    for axis, (a, b) in enumerate(pairs):
        others = sum(sums) - sums[axis]
        out.append(2 * (i[a] - i[b]) * (2 * sums[axis] - others))
    return np.array(out)


@pytest.mark.parametrize("trial", range(20))
def test_centre_force_is_eq4(trial):
    currents = rng.uniform(-1, 1, 6)
    assert np.allclose(normalised_force(np.zeros(3), currents), eq4(currents), rtol=1e-12, atol=1e-12)


def test_analytic_gradient_matches_finite_differences_off_centre():
    for _ in range(10):
        p, i = rng.uniform(-0.1, 0.1, 3), rng.uniform(-1, 1, 6)
        q = pole_charges(i)
        h = 1e-6
        fd = [(np.sum(normalised_field(p + h * e, q) ** 2) - np.sum(normalised_field(p - h * e, q) ** 2)) / (2 * h) for e in np.eye(3)]
        assert np.allclose(normalised_force(p, i), fd, rtol=1e-7, atol=1e-9)


def test_common_mode_removal():
    assert np.allclose(pole_charges(np.ones(6)), 0.0)
    p, i = rng.uniform(-0.1, 0.1, 3), rng.uniform(-0.5, 0.5, 6)
    assert np.allclose(normalised_force(p, i), normalised_force(p, i + 0.3))


def currents_from(c, d_i):
    return np.ravel(np.column_stack([(c + d_i) / 2, (c - d_i) / 2]))


@pytest.mark.parametrize("trial", range(5))
def test_jacobians_eq6_eq8_by_finite_differences(trial):
    c = rng.uniform(-1, 1, 3)
    h = 1e-5
    j_di = np.column_stack([(normalised_force(np.zeros(3), currents_from(c, h * e)) - normalised_force(np.zeros(3), currents_from(c, -h * e))) / (2 * h) for e in np.eye(3)])
    j_p = np.column_stack([(normalised_force(h * e, currents_from(c, np.zeros(3))) - normalised_force(-h * e, currents_from(c, np.zeros(3)))) / (2 * h) for e in np.eye(3)])
    assert np.allclose(j_di, np.diag(force_jacobian_currents(c)), atol=1e-7)
    assert np.allclose(j_p, np.diag(force_jacobian_position(c)), atol=1e-5)
    assert np.isclose(np.trace(j_di), 0.0, atol=1e-7)
    assert np.all(np.diag(j_p) >= 0)  # anti-spring: the open loop is unstable (Earnshaw)
