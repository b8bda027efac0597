"""Derivatives of the scan angles with respect to 001's internal parameters (φ1, φ2, θoff, Δz),
added to Transmitter for network calibration; checked against finite differences of the
forward model and against identities of the parametrization."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from core.errors import InputError
from core.instruments.transmitter import Transmitter

DEG = np.pi / 180


def random_points(rng, tx, n=8):
    az = rng.uniform(-np.pi, np.pi, n)
    el = rng.uniform(-25, 25, n) * DEG
    return tx.point_from_direction(az, el, rng.uniform(1500.0, 15000.0, n))


def numerical_inclination_jacobian(q, sign, points):
    out = np.zeros((len(points), 2, 4))
    for i in range(4):
        h = np.zeros(4)
        h[i] = 1e-7 if i < 3 else 1e-4
        plus = Transmitter.from_inclinations(*(q + h), rotation_sign=sign).predict_angles(points)
        minus = Transmitter.from_inclinations(*(q - h), rotation_sign=sign).predict_angles(points)
        out[:, :, i] = (plus - minus) / (2 * h[i])
    return out


@settings(max_examples=60, deadline=None)
@given(
    phi1=st.floats(20, 70),
    phi2=st.floats(-70, -20),
    theta_off=st.floats(-150, -30),
    delta_z=st.floats(-2, 2),
    sign=st.sampled_from([1, -1]),
    seed=st.integers(0, 2**31 - 1),
)
def test_angle_derivatives_match_finite_differences(phi1, phi2, theta_off, delta_z, sign, seed):
    q = np.array([phi1 * DEG, phi2 * DEG, theta_off * DEG, delta_z])
    tx = Transmitter.from_inclinations(*q, rotation_sign=sign)
    points = random_points(np.random.default_rng(seed), tx)
    # At a fan's elevation limit θ(q) has a square-root singularity, where central
    # differences lose their accuracy (a point 0.01° from it: 2e-7 relative at h = 1e-7).
    elevation = np.arctan2(points[:, 2], np.hypot(points[:, 0], points[:, 1]))
    assume(np.all(np.abs(np.abs(elevation)[:, None] - tx.elevation_limits()) > 0.5 * DEG))
    theta, jac = tx.inclination_jacobian(points)
    assume(np.all(np.isfinite(theta)))
    np.testing.assert_allclose(theta, tx.predict_angles(points), atol=1e-14)
    numeric = numerical_inclination_jacobian(q, sign, points)
    np.testing.assert_allclose(jac, numeric, atol=2e-7)


def test_structure_of_the_derivatives():
    tx = Transmitter.from_inclinations(45 * DEG, -45 * DEG, -90 * DEG, 0.1)
    points = random_points(np.random.default_rng(3), tx, 20)
    _, jac = tx.inclination_jacobian(points)
    # Plane 1 depends on φ1 only; plane 2 not on φ1.
    assert np.all(jac[:, 0, 1:] == 0.0)
    assert np.all(jac[:, 1, 0] == 0.0)
    # θoff turns plane 2 about the axis like the head does: n2(θ) = Rz(sθ + θoff) n2⁰, so
    # θ2 + s θoff is invariant and ∂θ2/∂θoff = −s exactly.
    np.testing.assert_allclose(jac[:, 1, 2], -1.0, atol=1e-12)
    clockwise = Transmitter.from_inclinations(45 * DEG, -45 * DEG, -90 * DEG, 0.1, rotation_sign=-1)
    _, jac_cw = clockwise.inclination_jacobian(points)
    np.testing.assert_allclose(jac_cw[:, 1, 2], 1.0, atol=1e-12)


def test_plane_jacobian_is_the_derivative_of_the_plane_distance():
    q = np.array([47 * DEG, -43 * DEG, -88 * DEG, 0.4])
    tx = Transmitter.from_inclinations(*q)
    rng = np.random.default_rng(4)
    points = random_points(rng, tx)
    angles = tx.predict_angles(points) + rng.normal(scale=1e-4, size=(len(points), 2))
    jac = tx.inclination_plane_jacobian(points, angles)
    for i in range(4):
        h = np.zeros(4)
        h[i] = 1e-6
        plus = Transmitter.from_inclinations(*(q + h)).plane_residuals(points, angles)
        minus = Transmitter.from_inclinations(*(q - h)).plane_residuals(points, angles)
        np.testing.assert_allclose(jac[:, :, i], (plus - minus) / 2e-6, rtol=1e-6, atol=1e-6)


def test_unreachable_points_give_nan_rows_and_non_standard_frames_are_refused():
    tx = Transmitter.from_inclinations(45 * DEG, -45 * DEG, -90 * DEG, 0.1)
    theta, jac = tx.inclination_jacobian(np.array([[1000.0, 0, 5000.0], [5000.0, 0, 100.0]]))
    assert np.isnan(theta[0]).all()
    assert np.isnan(jac[0]).all()
    assert np.isfinite(jac[1]).all()
    turned = Transmitter.from_normals(
        [0.6, -0.0, 0.8], [-0.5, 0.5, np.sqrt(0.5)], fan_directions=[[0, 1, 0], [1, 1, 0]]
    )
    with pytest.raises(InputError, match=r"canonical\(\)"):
        turned.inclination_jacobian(np.array([[5000.0, 100.0, 0.0]]))


def test_inclination_planes_vectorized_equal_the_constructor():
    from core.instruments.transmitter import inclination_planes

    rng = np.random.default_rng(5)
    q = np.c_[
        rng.uniform(30, 60, 12) * DEG,
        rng.uniform(-60, -30, 12) * DEG,
        rng.uniform(-120, -60, 12) * DEG,
        rng.uniform(-1, 1, 12),
    ]
    normals, offsets = inclination_planes(*q.reshape(3, 4, 4).transpose(2, 0, 1))
    assert normals.shape == (3, 4, 2, 3)
    assert offsets.shape == (3, 4, 2)
    for (a, b), row in zip(np.ndindex(3, 4), q, strict=True):
        tx = Transmitter.from_inclinations(*row)
        # (The constructor renormalizes, which may move the last bit.)
        np.testing.assert_allclose(normals[a, b], tx.normals, atol=1e-15)
        np.testing.assert_allclose(offsets[a, b], tx.offsets, atol=1e-15)
