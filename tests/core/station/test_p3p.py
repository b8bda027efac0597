"""The vectorized P3P start (issue 22) against the scalar one it replaced
(:mod:`tests.core.station.p3p_reference`): the same triangles, the same roots, the same
first start; and the true pose among the roots of noise-free data."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.errors import GeometryError
from core.geometry.rotations import fit_similarity
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import Transmitter
from core.scenes.seed000 import (
    Pose,
    random_rotation,
    seed000_array,
    seed000_postures,
    seed000_transmitter,
    simulate_angles,
)
from core.station import resection as rs
from tests.core.station.p3p_reference import p3p_depths_scalar, well_spread_triples_scalar

SIGMA = 1e-5


def hexagon(radius=300.0, z=0.0):
    angle = np.linspace(0.0, 2 * np.pi, 7)[:-1]
    return ReceiverArray(np.c_[radius * np.cos(angle), radius * np.sin(angle), np.full(6, z)])


def roots_of(bearings, x):
    triangles = rs._triangles(np.ascontiguousarray(x, dtype=float).tobytes(), 1)
    depths, _ = rs._p3p_depths(bearings[triangles.index], triangles.squared, triangles.weights)
    return depths


def random_triangle(rng, distance, noise):
    x = rng.normal(size=(3, 3)) * rng.uniform(100, 600)
    T = rng.normal(size=3)
    P = x @ random_rotation(rng).T + distance * T / np.linalg.norm(T)
    b = P / np.linalg.norm(P, axis=1, keepdims=True)
    b = b + rng.normal(scale=noise, size=b.shape) if noise else b
    return b / np.linalg.norm(b, axis=1, keepdims=True), x, np.linalg.norm(P, axis=1)


@pytest.mark.parametrize("distance", [2e3, 1e4, 3e4])
@pytest.mark.parametrize("noise", [0.0, 1e-5, 1e-4])
def test_every_root_of_the_scalar_start_is_found_and_every_root_is_one(distance, noise):
    rng = np.random.default_rng(int(distance) + int(noise * 1e6))
    for _ in range(150):
        b, x, _ = random_triangle(rng, distance, noise)
        old = p3p_depths_scalar(b, x)
        new = roots_of(b, x)
        for root in old:
            assert len(new), "a root of the scalar start was lost"
            assert np.min(np.abs(new - root).max(axis=1)) <= 1e-8 * root.max()
        # Each root reproduces the triangle's sides.
        for s in new:
            P = s[:, None] * b
            for i, j in ((0, 1), (0, 2), (1, 2)):
                side = np.linalg.norm(x[i] - x[j])
                assert abs(np.linalg.norm(P[i] - P[j]) - side) <= 1e-7 * side


def test_noise_free_depths_are_among_the_roots():
    rng = np.random.default_rng(5)
    for distance in (2e3, 1e4, 3e4):
        for _ in range(100):
            b, x, true = random_triangle(rng, distance, 0.0)
            new = roots_of(b, x)
            assert np.min(np.abs(new - true).max(axis=1)) <= 1e-7 * true.max()


@pytest.mark.parametrize("m", [3, 4, 6, 8])
def test_the_triangles_are_the_scalar_starts(m):
    rng = np.random.default_rng(m)
    arrays = [rng.normal(size=(m, 3)) * 300 for _ in range(30)]
    arrays += [seed000_array().positions[:m], hexagon().positions[:m]]
    for x in arrays:
        for count in (1, 4):
            old = well_spread_triples_scalar(x, count)
            assert rs._well_spread_triples(x, count).tolist() == [list(t) for t in old]


def test_bearings_are_the_transmitters_rays():
    tx, array = seed000_transmitter(), seed000_array()
    for pose in seed000_postures():
        theta = simulate_angles(tx, array, pose, np.random.default_rng(1), sigma=SIGMA)
        origins, directions = tx.rays(theta)
        o, d = rs._bearings(tx, theta)
        np.testing.assert_allclose(o, origins, atol=1e-12)
        np.testing.assert_allclose(d, directions, atol=1e-15)


def test_triangle_poses_are_the_rigid_fits():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(5, 3)) * 300
    triangles = rs._triangles(x.tobytes(), 4)
    which = np.arange(len(triangles.index))
    R = np.stack([random_rotation(rng) for _ in which])
    T = rng.normal(size=(len(which), 3)) * 1e4
    corners = np.einsum("lij,lnj->lni", R, x[triangles.index]) + T[:, None]
    R_fit, T_fit = rs._triangle_poses(triangles, which, corners)
    for i in which:
        R_ref, T_ref, _ = fit_similarity(x[triangles.index[i]], corners[i], with_scale=False)
        np.testing.assert_allclose(R_fit[i], R_ref, atol=1e-12)
        np.testing.assert_allclose(T_fit[i], T_ref, atol=1e-8)


def scalar_first_start(tx, x, theta, sig, observed, full):
    """The P3P start as it was chosen before issue 22: triple after triple, each root
    scored, until a root fits every observed angle within 1e6 × its noise."""
    origins, bearings = tx.rays(theta[full])
    x_full = x[full]
    scored = []
    for tri in well_spread_triples_scalar(x_full, 4):
        idx = list(tri)
        for s in p3p_depths_scalar(bearings[idx], x_full[idx]):
            try:
                P = origins[idx] + s[:, None] * bearings[idx]
                R, T, _ = fit_similarity(x_full[idx], P, with_scale=False)
            except GeometryError:
                continue
            scored.append((rs._angle_chi2(tx, x, theta, sig, observed, R, T), R, T))
        scored.sort(key=lambda item: item[0])
        if scored and scored[0][0] < 1e6 * np.count_nonzero(observed):
            break
    return scored[0][1:] if scored else None


def first_p3p_start(tx, x, theta, sig, observed, full):
    p3p = rs._P3PStarts(tx, x, theta, sig, observed, full)
    options = rs._validated_options("so3", "p3p", True, 0.001, 1e8, 200)
    planes = rs._MeasuredPlanes(tx, x, theta, observed)
    return rs._first_start(tx, x, theta, sig, observed, full, planes, options, False, p3p)


def in_front(rng, distance):
    """A random pose whose receivers all face the seed-000 transmitter."""
    azimuth = rng.uniform(-np.pi, np.pi)
    elevation = np.radians(rng.uniform(-10.0, 10.0))
    T = distance * np.array(
        [
            np.cos(elevation) * np.cos(azimuth),
            np.cos(elevation) * np.sin(azimuth),
            np.sin(elevation),
        ]
    )
    return Pose(random_rotation(rng), T)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    distance=st.floats(2e3, 3e4),
    which=st.sampled_from(["hexagon", "random plate", "seed000"]),
)
def test_first_start_is_the_scalar_one_and_the_true_pose_is_a_root(seed, distance, which):
    tx = seed000_transmitter()
    rng = np.random.default_rng(seed)
    if which == "hexagon":
        array = hexagon(rng.uniform(100, 500))
    elif which == "random plate":
        array = ReceiverArray(np.c_[rng.uniform(-400, 400, size=(6, 2)), np.zeros(6)])
    else:
        array = seed000_array()
    for _ in range(100):
        pose = in_front(rng, distance)
        true = tx.predict_angles(pose.apply(array.positions), unreachable="nan")
        if np.isfinite(true).all():
            break
    else:
        return
    x, full, sig = array.positions, np.ones(len(array), dtype=bool), np.full(true.shape, SIGMA)
    # Noise-free, and the fans through the origin (d2 = 0) so that the receivers' lines meet
    # there, as P3P assumes: the true pose is a root of every triangle.
    concentric = Transmitter(tx.normals, np.zeros(2))
    exact = concentric.predict_angles(pose.apply(x), unreachable="nan")
    observed = np.isfinite(exact)
    if not observed.all():
        return
    _, triple, starts = rs._P3PStarts(concentric, x, exact, sig, observed, full).scored()
    assert len(np.unique(triple)) == min(4, len(x) - 2 if len(x) < 6 else 4)
    for t in np.unique(triple):
        found = [s for s, k in zip(starts, triple, strict=True) if k == t]
        # Far away, thin triangles lose digits (as the scalar start did): 1e-7 of the range.
        assert min(np.abs(s.translation - pose.translation).max() for s in found) < 1e-7 * distance
    # With noise: the first start is the scalar implementation's, to rounding.
    theta = np.mod(true + rng.normal(scale=SIGMA, size=true.shape), 2 * np.pi)
    observed = np.isfinite(theta)
    _, T_reference = scalar_first_start(tx, x, theta, sig, observed, full)
    start = first_p3p_start(tx, x, theta, sig, observed, full)
    assert np.abs(start.translation - T_reference).max() < 1e-9 * distance


def test_a_coplanar_resection_is_the_scalar_starts_result():
    """Through resect: the hexagonal plate at the seed-000 postures, noise 1e-5 rad."""
    tx, array = seed000_transmitter(), hexagon()
    rng = np.random.default_rng(9)
    for pose in seed000_postures():
        theta = simulate_angles(tx, array, pose, rng, sigma=SIGMA)
        result = rs.resect(tx, array, theta, sigma=SIGMA, initial="p3p")
        assert result.initial_method == "p3p"
        sig = np.full(theta.shape, SIGMA)
        full = np.ones(len(array), dtype=bool)
        R0, T0 = scalar_first_start(tx, array.positions, theta, sig, np.isfinite(theta), full)
        planes = rs._MeasuredPlanes(tx, array.positions, theta, np.isfinite(theta))
        options = rs._validated_options("so3", "auto", True, 0.001, 1e8, 200)
        reference = rs._solve_from(
            tx, array, theta, sig, np.isfinite(theta), planes, rs._Start(R0, T0, "p3p"), options
        )
        np.testing.assert_allclose(result.translation, reference.translation, atol=1e-6)


def test_a_flat_plate_starts_from_the_planar_linear_estimate_and_ends_where_p3p_does():
    """A coplanar array's first start is the planar form of 000's linear estimate (nine
    unknowns); the refined pose is the one the P3P start leads to."""
    tx, array = seed000_transmitter(), hexagon()
    rng = np.random.default_rng(22)
    for pose in seed000_postures():
        theta = simulate_angles(tx, array, pose, rng, sigma=SIGMA)
        planar = rs.resect(tx, array, theta, sigma=SIGMA)
        assert planar.initial_method == "planar linear"
        p3p = rs.resect(tx, array, theta, sigma=SIGMA, initial="p3p")
        np.testing.assert_allclose(planar.translation, p3p.translation, atol=1e-6)
        np.testing.assert_allclose(planar.rotation, p3p.rotation, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_the_planar_linear_estimate_is_exact_for_noise_free_angles(seed):
    rng = np.random.default_rng(seed)
    tx = seed000_transmitter()
    # A random flat plate (6–8 receivers in a tilted plane off the array origin).
    count = int(rng.integers(6, 9))
    in_plane = rng.uniform(-400.0, 400.0, (count, 2))
    tilt = random_rotation(rng)
    positions = np.c_[in_plane, np.zeros(count)] @ tilt.T + rng.uniform(-200, 200, 3)
    array = ReceiverArray(positions, tuple(f"P{i}" for i in range(count)))
    pose = in_front(rng, rng.uniform(2e3, 3e4))
    theta = simulate_angles(tx, array, pose, rng, sigma=0.0)
    observed = np.isfinite(theta)
    full = observed.all(axis=1)
    planes = rs._MeasuredPlanes(tx, array.positions, theta, observed)
    _, centre, basis = rs._array_plane(np.ascontiguousarray(array.positions[full]).tobytes())
    start = rs._planar_linear_initial(planes, full[planes.receivers], centre, basis)
    if np.count_nonzero(full) < 5:
        assert start is None
        return
    assert start is not None
    R, T = start
    # Exact up to 000's D = 0 (fan 2's 0.1 mm offset is left out of the linear system).
    np.testing.assert_allclose(R, pose.rotation, atol=1e-3)
    np.testing.assert_allclose(T, pose.translation, atol=1.0)


@settings(max_examples=200, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    squeeze=st.floats(1e-3, 1.0),
    scale=st.floats(1e-6, 1e6),
)
def test_the_orthonormal_pair_is_the_polar_factor_numpy_finds(seed, squeeze, scale):
    """The written-out polar decomposition of a 3 × 2 matrix against numpy's SVD (U Vᵀ and
    the mean singular value), from nearly parallel to orthogonal columns at any scale."""
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(3, 2)) @ np.diag([1.0, squeeze]) @ rotation_2d(rng.uniform(0, 7))
    M *= scale
    U, singular, Vt = np.linalg.svd(M, full_matrices=False)
    pair = rs._orthonormal_pair(M[:, 0], M[:, 1])
    if not singular[1] > 0.1 * singular[0]:
        assert pair is None
        return
    assert pair is not None
    u, v, mean = pair
    np.testing.assert_allclose(np.c_[u, v], U @ Vt, atol=1e-10)
    assert mean == pytest.approx(singular.mean(), rel=1e-10)


def rotation_2d(angle: float) -> np.ndarray:
    return np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])


def test_a_3d_array_short_of_receivers_does_not_take_the_planar_start(monkeypatch):
    """Five receivers of the seed-000 array (not flat) leave 000's linear estimate without
    its six; the planar form would model them wrongly, so it is not tried and P3P starts
    them, as before."""
    tried = []
    planar = rs._planar_linear_initial
    monkeypatch.setattr(rs, "_planar_linear_initial", lambda *a: tried.append(1) or planar(*a))
    tx, array = seed000_transmitter(), seed000_array()
    rng = np.random.default_rng(5)
    theta = simulate_angles(tx, array, seed000_postures()[0], rng, sigma=SIGMA)
    theta[5] = np.nan
    result = rs.resect(tx, array, theta, sigma=SIGMA)
    assert result.initial_method == "p3p"
    assert not tried
    # The same guard lets a flat plate through.
    plate = hexagon()
    rs.resect(tx, plate, simulate_angles(tx, plate, seed000_postures()[0], rng, sigma=SIGMA))
    assert tried
