"""The 95 % figures from a covariance: closed-form cases, Monte Carlo, invariances."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats
from scipy.spatial.transform import Rotation

from core.errors import InputError
from core.uncertainty.coverage import (
    coordinate_expanded,
    ellipsoid,
    mean_radial_error,
    radial_probability,
    radial_quantile,
    radial_quantile_exact,
)


def random_covariances(rng, n):
    A = rng.normal(size=(n, 3, 3)) * rng.uniform(0.01, 3, (n, 3, 1))
    return A @ A.transpose(0, 2, 1)


@pytest.mark.parametrize("method", [radial_quantile, radial_quantile_exact])
def test_closed_form_cases(method):
    # Isotropic: ‖δ‖/σ is χ with 3 degrees of freedom.
    assert method(4.0 * np.eye(3)) == pytest.approx(2 * np.sqrt(stats.chi2.ppf(0.95, 3)), rel=1e-7)
    # All the error along one line: the two-sided normal 1.96 σ.
    assert method(np.diag([0, 0, 9.0])) == pytest.approx(3 * 1.959963984540054, rel=1e-7)
    # In a plane, isotropic: Rayleigh, σ √(−2 ln 0.05).
    assert method(np.diag([1.0, 1.0, 0])) == pytest.approx(np.sqrt(-2 * np.log(0.05)), rel=1e-7)
    assert method(np.zeros((3, 3))) == 0.0
    assert np.isnan(method(np.full((3, 3), np.nan)))


def test_fast_table_agrees_with_the_exact_quadrature():
    C = random_covariances(np.random.default_rng(0), 3000)
    np.testing.assert_allclose(radial_quantile(C), radial_quantile_exact(C), rtol=1e-5)


def test_radius_and_mean_error_against_monte_carlo():
    rng = np.random.default_rng(1)
    for C in [*random_covariances(rng, 3), np.diag([1.0, 0.3, 0.001])]:
        d = np.linalg.norm(rng.multivariate_normal(np.zeros(3), C, size=400_000), axis=1)
        r = radial_quantile(C)
        assert np.mean(d <= r) == pytest.approx(0.95, abs=0.002)
        assert mean_radial_error(C) == pytest.approx(d.mean(), rel=0.005)


def test_probability_and_quantile_are_inverse():
    C = random_covariances(np.random.default_rng(2), 50)
    for p in (0.5, 0.95, 0.99):
        np.testing.assert_allclose(radial_probability(C, radial_quantile(C, p)), p, atol=1e-6)


@settings(max_examples=40, deadline=None)
@given(
    sigmas=st.lists(st.floats(1e-3, 10), min_size=3, max_size=3),
    rotvec=st.lists(st.floats(-3, 3), min_size=3, max_size=3),
    scale=st.floats(0.01, 100),
)
def test_radius_is_rotation_invariant_and_scales_with_the_errors(sigmas, rotvec, scale):
    C = np.diag(np.square(sigmas))
    R = Rotation.from_rotvec(rotvec).as_matrix()
    r = radial_quantile(C)
    assert radial_quantile(R @ C @ R.T) == pytest.approx(r, rel=1e-6)
    assert radial_quantile(scale**2 * C) == pytest.approx(scale * r, rel=1e-6)
    # Between the one-dimensional and the isotropic factor of the largest σ.
    assert 1.9599 * max(sigmas) <= r * (1 + 1e-9)
    assert r <= 2.7955 * max(sigmas) * (1 + 1e-9)


def test_per_coordinate_and_ellipsoid_figures():
    C = np.diag([4.0, 1.0, 0.25])
    np.testing.assert_allclose(coordinate_expanded(C), 1.959963985 * np.array([2, 1, 0.5]))
    axes, directions = ellipsoid(C)
    np.testing.assert_allclose(axes, np.sqrt(stats.chi2.ppf(0.95, 3)) * np.array([2, 1, 0.5]))
    np.testing.assert_allclose(np.abs(directions[:, 0]), [1, 0, 0], atol=1e-12)


def test_bad_covariances_are_refused():
    with pytest.raises(InputError, match="positive semi-definite"):
        radial_quantile(np.diag([1.0, -1.0, 1.0]))
    with pytest.raises(InputError, match=r"\(\.\.\., 3, 3\)"):
        radial_quantile(np.eye(2))
    with pytest.raises(InputError, match="probability"):
        radial_quantile(np.eye(3), 1.5)
