"""SO(3) helpers and the closed-form similarity fit."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from core.errors import GeometryError
from core.geometry.rotations import (
    fit_similarity,
    inverse_left_jacobian,
    left_jacobian,
    project_to_rotation,
    rodrigues,
    rodrigues_with_jacobian,
    skew,
)
from core.scenes.seed000 import random_rotation

vectors = st.lists(st.floats(-3, 3), min_size=3, max_size=3).map(np.array)


@settings(max_examples=200, deadline=None)
@given(vectors)
def test_rodrigues_matches_scipy_and_its_jacobians_agree(v):
    R, J = rodrigues_with_jacobian(v)
    np.testing.assert_allclose(R, Rotation.from_rotvec(v).as_matrix(), atol=1e-13)
    np.testing.assert_allclose(rodrigues(v), R, atol=1e-13)
    np.testing.assert_allclose(J, left_jacobian(v), atol=1e-13)
    if np.linalg.norm(v) < 3.0:  # J_l is singular at |v| = 2π only
        np.testing.assert_allclose(inverse_left_jacobian(v) @ J, np.eye(3), atol=1e-10)


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([(3,), (7, 3), (4, 5, 3)]))
def test_skew_is_the_cross_product(seed, shape):
    rng = np.random.default_rng(seed)
    v, w = rng.normal(size=shape), rng.normal(size=shape)
    K = skew(v)
    assert K.shape == (*shape[:-1], 3, 3)
    np.testing.assert_allclose((K @ w[..., None])[..., 0], np.cross(v, w), atol=1e-14)
    np.testing.assert_array_equal(np.swapaxes(K, -1, -2), -K)


def test_left_jacobian_is_the_derivative_of_exp():
    """exp([v + ε]×) ≈ exp([J_l(v) ε]×) exp([v]×)."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        v = rng.normal(size=3)
        eps = 1e-7 * rng.normal(size=3)
        lhs = rodrigues(v + eps)
        rhs = rodrigues(left_jacobian(v) @ eps) @ rodrigues(v)
        np.testing.assert_allclose(lhs, rhs, atol=1e-13)


def test_small_angle_branches_are_continuous():
    for angle in (1e-12, 1e-9, 1e-6, 1e-4):
        v = np.array([angle, -angle / 2, angle / 3])
        np.testing.assert_allclose(rodrigues(v), Rotation.from_rotvec(v).as_matrix(), atol=1e-15)
        K = skew(v)
        np.testing.assert_allclose(left_jacobian(v), np.eye(3) + K / 2 + K @ K / 6, atol=1e-15)


def test_project_to_rotation_never_returns_a_reflection():
    rng = np.random.default_rng(1)
    for _ in range(50):
        M = random_rotation(rng) + rng.normal(scale=0.2, size=(3, 3))
        for candidate in (M, -M):
            R = project_to_rotation(candidate)
            np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
            assert np.linalg.det(R) == pytest.approx(1.0)
    R0 = random_rotation(rng)
    np.testing.assert_allclose(project_to_rotation(R0), R0, atol=1e-14)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.5, 2.0), st.booleans())
def test_fit_similarity_recovers_a_known_transform(seed, scale, with_scale):
    rng = np.random.default_rng(seed)
    R = random_rotation(rng)
    t = rng.normal(scale=1e4, size=3)
    s = scale if with_scale else 1.0
    X = rng.normal(scale=1000, size=(6, 3))
    R_fit, t_fit, s_fit = fit_similarity(X, s * X @ R.T + t, with_scale=with_scale)
    np.testing.assert_allclose(R_fit, R, atol=1e-9)
    np.testing.assert_allclose(t_fit, t, atol=1e-6)
    assert s_fit == pytest.approx(s, rel=1e-12)


def test_fit_similarity_rules_out_reflections_and_degenerate_points():
    rng = np.random.default_rng(2)
    X = rng.normal(size=(5, 3))
    mirrored = X * [1, 1, -1]
    R, _, _ = fit_similarity(X, mirrored)
    assert np.linalg.det(R) == pytest.approx(1.0)
    with pytest.raises(GeometryError, match="one line"):
        fit_similarity(np.outer(np.arange(4), [1, 2, 3]), rng.normal(size=(4, 3)))
