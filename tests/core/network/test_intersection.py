"""Intersection: exactness, the Cramér–Rao bound, independent references, robust weights,
batch mode and bad input."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import optimize
from scipy.spatial.transform import Rotation

from core.errors import InputError, TooFewObservationsError
from core.instruments.transmitter import Transmitter, wrap_angle
from core.network import intersect, predict_covariance
from core.network.stations import Station
from core.scenes.seed001 import observe, table_i_stations, table_i_transmitter
from core.stats.robust import HUBER, IGG, RobustWeights

DEG = np.pi / 180
SIGMA = 1e-5


def four_stations():
    """Table I's pair plus two stations across the room, turned to face it."""
    tx = table_i_transmitter()
    turn = Rotation.from_euler("z", 180, degrees=True).as_matrix()
    tilt = Rotation.from_euler("xyz", [1.5, -2.0, 175.0], degrees=True).as_matrix()
    return (
        *table_i_stations(),
        Station(tx, turn, np.array([9000.0, 16000.0, 400.0])),
        Station(tx, tilt, np.array([1000.0, 15000.0, -300.0])),
    )


def room_points(rng, n):
    return np.c_[
        rng.uniform(1000, 9000, n), rng.uniform(4000, 12000, n), rng.uniform(-1500, 1500, n)
    ]


def reference_ml_point(stations, angles, sigma, start):
    """ML point by scipy's least squares on Station.predict_angles with numerical derivatives:
    independent of FieldCal's Gauss–Newton and analytic Jacobian."""
    observed = np.isfinite(angles)

    def residuals(p):
        predicted = np.stack([s.predict_angles(p[None])[0] for s in stations])
        return (wrap_angle(angles - predicted) / sigma)[observed]

    return optimize.least_squares(residuals, start, xtol=1e-15, ftol=1e-15, gtol=1e-15).x


# ---------------------------------------------------------------- exactness
@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    count=st.integers(2, 4),
    method=st.sampled_from(["ml", "linear"]),
)
def test_noise_free_angles_give_the_points_back(seed, count, method):
    rng = np.random.default_rng(seed)
    stations = []
    for _ in range(count):
        phi1 = rng.uniform(35, 55) * DEG
        tx = Transmitter.from_inclinations(
            phi1, -phi1, rng.uniform(-100, -80) * DEG, rng.uniform(-1, 1)
        )
        R = Rotation.from_euler(
            "xyz", [*rng.uniform(-3, 3, 2), rng.uniform(-180, 180)], degrees=True
        )
        stations.append(Station(tx, R.as_matrix(), rng.uniform(-8000, 8000, 3) * [1, 1, 0.1]))
    points = rng.uniform(-6000, 6000, (50, 3)) * [1, 1, 0.2]
    angles = observe(stations, points)
    result = intersect(stations, angles, method=method)
    ok = result.determined
    assert ok.mean() > 0.5
    np.testing.assert_allclose(result.points[ok], points[ok], atol=1e-6)
    assert np.isnan(result.points[~ok]).all()


def test_one_fan_missing_still_intersects_and_residuals_are_consistent():
    stations = four_stations()
    rng = np.random.default_rng(1)
    points = room_points(rng, 30)
    angles = observe(stations, points) + rng.normal(scale=SIGMA, size=(4, 30, 2))
    angles[0, :, 1] = np.nan  # T1 lost fan 2 everywhere
    angles[2, :10] = np.nan  # the third station misses ten points entirely
    result = intersect(stations, angles, sigma=SIGMA)
    assert result.determined.all()
    assert np.isnan(result.residuals[0, :, 1]).all()
    assert np.isnan(result.weights[2, :10]).all()
    np.testing.assert_array_equal(result.redundancy, np.where(np.arange(30) < 10, 2, 4))
    # Residuals in mm are the distances from the observed planes (001 eq 37's e).
    for s, station in enumerate(stations):
        seen = np.isfinite(angles[s])
        e = station.transmitter.plane_residuals(
            station.to_tx(result.points), np.nan_to_num(angles[s])
        )
        np.testing.assert_allclose(result.residuals_mm[s][seen], e[seen], atol=1e-9)
        predicted = station.predict_angles(result.points)
        np.testing.assert_allclose(
            result.residuals[s][seen], wrap_angle(angles[s] - predicted)[seen], atol=1e-15
        )


# ---------------------------------------------------------------- references
def test_ml_point_matches_an_independent_least_squares_solution():
    stations = four_stations()
    rng = np.random.default_rng(2)
    points = room_points(rng, 8)
    sigma = np.array([1.0, 2.0, 0.5, 1.5])[:, None, None] * SIGMA * np.ones((4, 8, 2))
    angles = observe(stations, points) + rng.normal(size=(4, 8, 2)) * sigma
    result = intersect(stations, angles, sigma=sigma)
    for m in range(8):
        ref = reference_ml_point(stations, angles[:, m], sigma[:, m], points[m])
        np.testing.assert_allclose(result.points[m], ref, atol=1e-7)


def test_linear_solution_is_001_eq_15():
    """A p = B with one row per observed plane (001 eq 21), solved by eq 15."""
    stations = four_stations()
    rng = np.random.default_rng(3)
    point = room_points(rng, 1)
    angles = observe(stations, point) + rng.normal(scale=SIGMA, size=(4, 1, 2))
    A, B = [], []
    for s, station in enumerate(stations):
        # eqs 17–20 written out: the tx-frame plane [n, d] mapped by [[R, V], [0, 1]]⁻ᵀ.
        n_tx = station.transmitter.normals_at(angles[s])[0]
        d_tx = station.transmitter.offsets
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = station.rotation, station.translation
        planes_world = np.linalg.inv(M).T @ np.c_[n_tx, d_tx].T
        A.extend(planes_world[:3].T)
        B.extend(-planes_world[3])
    A, B = np.array(A), np.array(B)
    expected = np.linalg.solve(A.T @ A, A.T @ B)
    result = intersect(stations, angles, method="linear")
    np.testing.assert_allclose(result.points[0], expected, atol=1e-9)


def test_covariance_is_the_cramer_rao_bound_and_matches_prediction():
    stations = four_stations()
    rng = np.random.default_rng(4)
    points = room_points(rng, 20)
    angles = observe(stations, points) + rng.normal(scale=SIGMA, size=(4, 20, 2))
    result = intersect(stations, angles, sigma=SIGMA)
    # Numerical Fisher information from the forward model alone, at the estimated point.
    for m in range(0, 20, 5):
        J = np.zeros((8, 3))
        for i in range(3):
            h = np.zeros(3)
            h[i] = 1e-3
            plus = observe(stations, (result.points[m] + h)[None])[:, 0].ravel()
            minus = observe(stations, (result.points[m] - h)[None])[:, 0].ravel()
            J[:, i] = wrap_angle(plus - minus) / 2e-3 / SIGMA
        crb = np.linalg.inv(J.T @ J)
        np.testing.assert_allclose(result.covariances[m], crb, rtol=1e-5, atol=1e-9)
    # Predicted at the true points: the same to first order in the estimation error.
    predicted = predict_covariance(stations, points, SIGMA)
    scale = np.trace(predicted, axis1=1, axis2=2)[:, None, None]
    np.testing.assert_allclose(predicted / scale, result.covariances / scale, atol=1e-4)


@pytest.mark.slow
def test_ml_reaches_the_bound_and_beats_the_linear_solution():
    """Monte Carlo: ML scatter equals (JᵀJ)⁻¹ and is smaller than 001's unweighted eq 15 when
    one station is much farther away than the others (its planes' distance errors grow)."""
    tx = table_i_transmitter()
    stations = (
        *table_i_stations(),
        Station(
            tx,
            Rotation.from_euler("z", 180, degrees=True).as_matrix(),
            np.array([5000.0, 40000.0, 0.0]),
        ),
    )
    point = np.array([[4000.0, 6000.0, 300.0]])
    trials = 4000
    rng = np.random.default_rng(5)
    angles = np.repeat(observe(stations, point), trials, axis=1)
    angles = angles + rng.normal(scale=SIGMA, size=angles.shape)
    ml = intersect(stations, angles, sigma=SIGMA)
    linear = intersect(stations, angles, sigma=SIGMA, method="linear")
    bound = predict_covariance(stations, point, SIGMA)[0]
    scatter = np.cov((ml.points - point).T)
    # The sample covariance of 4000 draws is within a few percent of the bound.
    np.testing.assert_allclose(np.trace(scatter), np.trace(bound), rtol=0.08)
    mse_ml = np.mean(np.sum((ml.points - point) ** 2, axis=1))
    mse_linear = np.mean(np.sum((linear.points - point) ** 2, axis=1))
    assert mse_linear > 1.1 * mse_ml
    assert mse_ml == pytest.approx(np.trace(bound), rel=0.08)


# ---------------------------------------------------------------- robust
@pytest.mark.parametrize("robust", ["igg", "huber"])
@pytest.mark.parametrize("method", ["ml", "linear"])
def test_without_gross_errors_robust_is_exactly_least_squares(robust, method):
    stations = four_stations()
    rng = np.random.default_rng(6)
    points = room_points(rng, 200)
    # Noise well inside k0 (so no weight leaves 1 — the case 001 describes below eq 42).
    angles = observe(stations, points) + rng.normal(scale=0.2 * SIGMA, size=(4, 200, 2))
    plain = intersect(stations, angles, sigma=SIGMA, method=method)
    robust_result = intersect(stations, angles, robust, sigma=SIGMA, method=method)
    assert np.nanmax(np.abs(plain.normalized_residuals)) < HUBER.k0
    np.testing.assert_array_equal(robust_result.points, plain.points)
    np.testing.assert_array_equal(robust_result.weights, np.ones((4, 200, 2)))
    assert robust_result.robust_iterations == 0


def test_igg_rejects_a_gross_error_and_gives_the_solution_without_it():
    stations = four_stations()
    rng = np.random.default_rng(7)
    points = room_points(rng, 50)
    angles = observe(stations, points) + rng.normal(scale=SIGMA, size=(4, 50, 2))
    s_bad = rng.integers(0, 4, 50)
    j_bad = rng.integers(0, 2, 50)
    corrupted = angles.copy()
    corrupted[s_bad, np.arange(50), j_bad] += rng.choice([-1, 1], 50) * 60 * SIGMA
    result = intersect(stations, corrupted, "igg", sigma=SIGMA)
    without = angles.copy()
    without[s_bad, np.arange(50), j_bad] = np.nan
    reference = intersect(stations, without, sigma=SIGMA)
    caught = result.rejected[s_bad, np.arange(50), j_bad]
    assert caught.mean() >= 0.9
    # Where the gross error is the only observation that lost weight, the robust point is
    # the least-squares point without it.
    alone = caught & (np.nansum(result.weights, axis=(0, 2)) == 7)
    assert alone.mean() > 0.5
    np.testing.assert_allclose(result.points[alone], reference.points[alone], atol=1e-6)
    plain = intersect(stations, corrupted, sigma=SIGMA)
    err_robust = np.linalg.norm(result.points - points, axis=1)
    err_plain = np.linalg.norm(plain.points - points, axis=1)
    assert np.median(err_robust) < 0.5 * np.median(err_plain)
    # A rejected observation's standardized residual shows its full error.
    assert np.all(np.abs(result.normalized_residuals[result.rejected]) > IGG.k1)


def test_huber_down_weights_without_rejecting():
    stations = four_stations()
    rng = np.random.default_rng(8)
    points = room_points(rng, 40)
    angles = observe(stations, points) + rng.normal(scale=SIGMA, size=(4, 40, 2))
    angles[1, :, 0] += 40 * SIGMA
    result = intersect(stations, angles, "huber", sigma=SIGMA)
    plain = intersect(stations, angles, sigma=SIGMA)
    assert not result.rejected.any()
    assert np.all(result.weights[1, :, 0] < 0.5)
    assert np.mean(np.linalg.norm(result.points - points, axis=1)) < 0.5 * np.mean(
        np.linalg.norm(plain.points - points, axis=1)
    )


def test_with_two_stations_a_gross_error_is_detected_but_cannot_be_located():
    """Four observations, three unknowns: one redundant observation, so every standardized
    residual of a point has the same magnitude — detection, never localization."""
    stations = table_i_stations()
    rng = np.random.default_rng(9)
    points = room_points(rng, 100)
    angles = observe(stations, points) + rng.normal(scale=SIGMA, size=(2, 100, 2))
    angles[0, :50, 0] += 200 * SIGMA
    result = intersect(stations, angles, "igg", sigma=SIGMA)
    w = np.abs(result.normalized_residuals)
    np.testing.assert_allclose(w, np.broadcast_to(w[:1, :, :1], w.shape), rtol=1e-4)
    assert result.unresolved[:50].all()
    assert result.unresolved[50:].mean() < 0.05
    plain = intersect(stations, angles, sigma=SIGMA)
    np.testing.assert_array_equal(result.points[:50], plain.points[:50])


def test_robust_scale_from_the_batch():
    stations = four_stations()
    rng = np.random.default_rng(10)
    points = room_points(rng, 300)
    # The a-priori sigma is 3× too small; the MAD scale finds the real one.
    angles = observe(stations, points) + rng.normal(scale=3 * SIGMA, size=(4, 300, 2))
    result = intersect(stations, angles, "igg", sigma=SIGMA, scale="mad")
    assert result.scale == pytest.approx(3.0, rel=0.1)
    assert result.rejected.mean() < 0.02
    naive = intersect(stations, angles, "igg", sigma=SIGMA)
    assert naive.rejected.mean() > 0.1


def test_robust_weight_functions():
    u = np.array([0.0, 1.0, 1.5, 2.0, 3.0, 4.0, -5.0])
    # 001 eq 42: weight 1 below c = k0, c/|u| up to b = k1, 0 from b on.
    np.testing.assert_allclose(IGG.weights(u), [1, 1, 1, 0.75, 0, 0, 0])
    np.testing.assert_allclose(
        HUBER.weights(u), [1, 1, 1.345 / 1.5, 1.345 / 2, 1.345 / 3, 1.345 / 4, 1.345 / 5]
    )
    # One rejection per estimate and round: the largest |u| beyond k1.
    u = np.array([[4.0, 0.5], [5.0, 0.2], [3.5, 0.1]])
    w, inseparable = IGG.reweight(u, np.ones((3, 2)))
    np.testing.assert_allclose(w[:, 0], [1.5 / 4, 0, 1.5 / 3.5])
    np.testing.assert_allclose(w[:, 1], 1.0)
    assert not inseparable.any()
    # A rejected observation stays rejected; the next worst goes.
    w2, _ = IGG.reweight(np.array([[4.0], [5.0], [1.0]]), np.array([[1.0], [0.0], [1.0]]))
    np.testing.assert_allclose(w2[:, 0], [0, 0, 1])
    # Residuals that move together cannot be told apart: nothing is rejected.
    w3, inseparable = IGG.reweight(u, np.ones((3, 2)), lambda a, b: np.array([0.999, 0.2]))
    np.testing.assert_allclose(w3[:, 0], 1.5 / u[:, 0])
    np.testing.assert_array_equal(inseparable, [True, False])
    with pytest.raises(InputError):
        RobustWeights("igg", 3.0, 1.0)
    with pytest.raises(InputError, match="robust"):
        intersect(four_stations(), np.zeros((4, 1, 2)), robust="hampel")


# ---------------------------------------------------------------- batch
def test_batch_shape_is_receivers_by_epochs_and_matches_flat():
    stations = four_stations()
    rng = np.random.default_rng(11)
    points = room_points(rng, 7)
    angles = observe(stations, points)
    stream = angles[:, None] + rng.normal(scale=SIGMA, size=(4, 25, 7, 2))  # (S, E, R, 2)
    batch = intersect(stations, stream, "igg", sigma=SIGMA)
    assert batch.points.shape == (25, 7, 3)
    assert batch.covariances.shape == (25, 7, 3, 3)
    assert batch.residuals.shape == (4, 25, 7, 2)
    flat = intersect(stations, stream.reshape(4, -1, 2), "igg", sigma=SIGMA)
    np.testing.assert_allclose(batch.points.reshape(-1, 3), flat.points, atol=1e-9)
    one = intersect(stations, stream[:, 3], "igg", sigma=SIGMA)
    np.testing.assert_allclose(batch.points[3], one.points, atol=1e-9)


# ---------------------------------------------------------------- geometry and bad input
def test_points_that_cannot_be_fixed_are_nan_not_nonsense():
    stations = table_i_stations()
    points = np.array([[5000.0, 8000.0, 0.0], [3000.0, 0.0, 0.0], [5000.0, 9000.0, 200.0]])
    angles = observe(stations, points)
    angles[1, 2] = np.nan  # the third point is seen by T1 only
    result = intersect(stations, angles)
    np.testing.assert_array_equal(result.determined, [True, False, False])
    assert np.isnan(result.points[1:]).all()
    assert np.isnan(result.covariances[1:]).all()
    covariance = predict_covariance(stations, points[:2])
    assert np.isfinite(covariance[0]).all()
    assert np.isnan(covariance[1]).all()
    with pytest.raises(TooFewObservationsError, match="No point is determined"):
        intersect(stations, angles[:, 1:])


def test_bad_input_is_refused_readably():
    stations = table_i_stations()
    good = observe(stations, np.array([[5000.0, 8000.0, 0.0]]))
    with pytest.raises(InputError, match=r"shape \(2, N, 2\)"):
        intersect(stations, good[0])
    with pytest.raises(InputError, match="infinity"):
        intersect(stations, np.where(np.isfinite(good), np.inf, good))
    with pytest.raises(InputError, match="sigmas"):
        intersect(stations, good, sigma=-1.0)
    with pytest.raises(InputError, match="do not fit"):
        intersect(stations, good, sigma=np.ones(5))
    with pytest.raises(TooFewObservationsError, match="two stations"):
        intersect(stations[:1], good[:1])
    with pytest.raises(InputError, match="proper rotation"):
        intersect([(stations[0].transmitter, 2 * np.eye(3), np.zeros(3)), stations[1]], good)
    with pytest.raises(InputError, match=r"\(transmitter, rotation, translation\)"):
        intersect([stations[0], "T2"], good)
    with pytest.raises(InputError, match="method"):
        intersect(stations, good, method="bundle")
    with pytest.raises(InputError, match="finite"):
        predict_covariance(stations, np.array([[np.nan, 0, 0]]))


@pytest.mark.parametrize("shape", [(2, 0, 2), (2, 0, 5, 2), (2, 4, 0, 2)])
def test_zero_points_are_refused_naming_the_angles(shape):
    """Issue 21 finding 7: zero points raised IndexError."""
    with pytest.raises(InputError, match="angles hold no points"):
        intersect(table_i_stations(), np.zeros(shape))


def test_long_batches_are_solved_in_blocks_with_the_same_result(monkeypatch):
    from core.network import intersection

    stations = four_stations()
    rng = np.random.default_rng(12)
    points = room_points(rng, 60)
    angles = observe(stations, points) + rng.normal(scale=2 * SIGMA, size=(4, 60, 2))
    angles[1, ::7, 0] += 50 * SIGMA
    whole = intersect(stations, angles, "igg", sigma=SIGMA, scale="mad")
    predicted = predict_covariance(stations, points, SIGMA)
    monkeypatch.setattr(intersection, "_BLOCK_POINTS", 7)
    blocked = intersect(stations, angles, "igg", sigma=SIGMA, scale="mad")
    np.testing.assert_allclose(blocked.points, whole.points, atol=1e-9)
    # Blocks change the shapes BLAS multiplies, so weights and scale agree to rounding only.
    np.testing.assert_allclose(blocked.weights, whole.weights, rtol=1e-9, atol=0)
    assert blocked.scale == pytest.approx(whole.scale, rel=1e-12)
    assert blocked.rejected.sum() >= 8
    np.testing.assert_array_equal(predict_covariance(stations, points, SIGMA), predicted)


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    angle=st.floats(-np.pi, np.pi),
    axis=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(0.1, 1)),
    shift=st.tuples(*[st.floats(-1e5, 1e5)] * 3),
)
def test_moving_the_world_moves_the_points(seed, angle, axis, shift):
    """Intersection is equivariant: the same angles with every pose re-expressed in another
    world frame (q = R p + t) give the points in that frame."""
    rng = np.random.default_rng(seed)
    stations = four_stations()
    points = room_points(rng, 10)
    angles = observe(stations, points) + rng.normal(scale=SIGMA, size=(4, 10, 2))
    R = Rotation.from_rotvec(angle * np.array(axis) / np.linalg.norm(axis)).as_matrix()
    t = np.array(shift)
    moved = [Station(s.transmitter, R @ s.rotation, R @ s.translation + t) for s in stations]
    here = intersect(stations, angles, "igg", sigma=SIGMA)
    there = intersect(moved, angles, "igg", sigma=SIGMA)
    np.testing.assert_allclose(there.points, here.points @ R.T + t, atol=1e-6)
    scale = np.trace(here.covariances, axis1=1, axis2=2)[:, None, None]
    np.testing.assert_allclose(
        there.covariances / scale, R @ here.covariances @ R.T / scale, atol=1e-6
    )
    np.testing.assert_allclose(there.weights, here.weights, atol=1e-4)


def test_garbage_input_is_refused_readably():
    stations = table_i_stations()
    with pytest.raises(InputError, match="must be numbers"):
        intersect(stations, [[["a", "b"]], [["c", "d"]]])
    with pytest.raises(InputError, match="must be numbers"):
        intersect(stations, np.zeros((2, 1, 2)), sigma="tiny")
    with pytest.raises(InputError, match="must be numbers"):
        predict_covariance(stations, [[b"\x00\x01", 2, 3]])


def test_the_batch_speaks_like_every_solver_result():
    """Issue 16: a pooled global test and notes, as every result's diagnostics block."""
    rng = np.random.default_rng(16)
    stations = four_stations()
    points = room_points(rng, 50)
    clean = np.array(observe(stations, points), dtype=float)
    noisy = clean + rng.normal(scale=SIGMA, size=clean.shape)
    result = intersect(stations, noisy, sigma=SIGMA)
    diagnostics = result.diagnostics
    assert diagnostics.converged
    assert diagnostics.redundancy == int(result.redundancy.sum())
    assert 0.5 < diagnostics.variance_factor < 1.6
    assert diagnostics.global_test_passed
    assert "50 points intersected" in result.summary()
    # Noise ten times what the sigmas say fails the pooled test; a point one station
    # alone sees is counted in the notes.
    noisy = clean + rng.normal(scale=10 * SIGMA, size=clean.shape)
    noisy[1:, 0] = np.nan
    bad = intersect(stations, noisy, sigma=SIGMA).diagnostics
    assert bad.global_test_passed is False
    assert any("1 of 50 points not determined" in note for note in bad.notes)
