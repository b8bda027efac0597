"""Network calibration: exactness, gauge, the Jacobian, efficiency, schemes, diagnostics."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.errors import GeometryError, InputError
from core.instruments.transmitter import Transmitter
from core.network import (
    DistanceConstraint,
    KnownPoint,
    calibrate_network,
    initial_estimate,
    network_problem,
)
from core.network.model import NetworkModel, NetworkState, nominal_internals
from core.scenes import seed001 as sc

SIGMA = 1e-5
ARCSEC = sc.ARCSEC


def exact_frame_distances():
    frame = sc.table_i_frame()
    return [
        (i, j, float(np.linalg.norm(frame[i] - frame[j]))) for i, j, _ in sc.frame_distance_pairs()
    ]


def heading(R):
    return np.arctan2(R[1, 0], R[0, 0])


@pytest.fixture(scope="module")
def hall():
    return sc.hall_network(np.random.default_rng(21), transmitters=4, bars=25)


def hall_problem(hall, angles, internal="none", **kw):
    return network_problem(
        [s.transmitter for s in hall.stations],
        angles,
        sigma=SIGMA,
        distances=hall.distances,
        internal=internal,
        **kw,
    )


# ---------------------------------------------------------------- exactness and the gauge
@pytest.mark.parametrize("jacobian", ["sparse", "dense"])
@pytest.mark.parametrize("form", ["angle", "paper"])
def test_001_distance_scheme_recovers_the_true_network(jacobian, form):
    stations = sc.table_i_stations()
    frame = sc.table_i_frame()
    problem = network_problem(
        [s.transmitter for s in stations],
        sc.observe(stations, frame),
        sigma=SIGMA,
        distances=exact_frame_distances(),
        internal="none",
    )
    cal = calibrate_network(problem, jacobian=jacobian, form=form)
    np.testing.assert_allclose(cal.receivers, frame, atol=1e-6)
    for estimated, true in zip(cal.stations, stations, strict=True):
        np.testing.assert_allclose(estimated.translation, true.translation, atol=1e-6)
        np.testing.assert_allclose(estimated.rotation, true.rotation, atol=1e-10)
    # 001's gauge holds exactly: T1 at the origin turned about Z only, T2 on the XZ plane.
    np.testing.assert_array_equal(cal.stations[0].translation, 0.0)
    np.testing.assert_allclose(cal.stations[0].rotation[:, 2], [0, 0, 1], atol=1e-15)
    assert cal.stations[1].translation[1] == 0.0
    np.testing.assert_array_equal(cal.station_covariances[0][3:, 3:], 0.0)
    assert cal.check.rms < 1e-6
    assert cal.gauge == "001"
    assert cal.initial_method == "frame"


def test_a_common_scan_angle_bias_is_a_turn_of_the_head_and_is_absorbed():
    """Table I's constant 15″ on both angles: each station's heading takes it up, exactly,
    and positions computed with the calibrated stations carry no error from it."""
    stations = sc.table_i_stations()
    frame = sc.table_i_frame()
    biased = sc.TABLE_I_ERROR.apply(sc.observe(stations, frame), np.random.default_rng(0))
    problem = network_problem(
        [s.transmitter for s in stations],
        biased,
        sigma=SIGMA,
        distances=exact_frame_distances(),
        internal="none",
    )
    cal = calibrate_network(problem)
    np.testing.assert_allclose(cal.receivers, frame, atol=1e-6)
    for s in cal.stations:
        # Angles read 15″ late: the station's X axis stands 15″ clockwise of the true one.
        assert heading(s.rotation) == pytest.approx(-15 * ARCSEC, abs=1e-12)
    tests = np.array(sc.TABLE_V_RECEIVERS)
    test_angles = sc.TABLE_I_ERROR.apply(sc.observe(stations, tests), np.random.default_rng(1))
    from core.network import intersect

    with_calibrated = intersect(cal.stations, test_angles).points
    with_true = intersect(stations, test_angles).points
    np.testing.assert_allclose(with_calibrated, tests, atol=1e-5)
    assert np.all(np.linalg.norm(with_true - tests, axis=1) > 0.5)


def test_001_coordinate_scheme_uses_the_known_points_as_datum():
    stations = sc.table_i_stations()
    frame = sc.table_i_frame()
    problem = network_problem(
        [s.transmitter for s in stations],
        sc.observe(stations, frame),
        sigma=SIGMA,
        known_points=[(m, frame[m]) for m in range(5)],
        internal="none",
    )
    cal = calibrate_network(problem, scale_by_variance_factor=False)
    assert cal.gauge == "datum"
    assert cal.initial_method == "known points"
    np.testing.assert_allclose(cal.receivers[5], frame[5], atol=1e-6)
    np.testing.assert_array_equal(cal.receivers[:5], frame[:5])  # fixed, not estimated
    np.testing.assert_allclose(cal.stations[0].translation, 0.0, atol=1e-6)  # estimated now
    assert np.all(np.diag(cal.station_covariances[0]) > 0)
    np.testing.assert_array_equal(cal.receiver_covariances[:5], 0.0)
    np.testing.assert_allclose(cal.known_point_residuals, 0.0)
    assert len(cal.parameter_names) == 12 + 3


def test_weighted_known_points_pull_with_their_sigma():
    stations = sc.table_i_stations()
    frame = sc.table_i_frame()
    shifted = frame[0] + [0.0, 0.0, 0.5]  # a control point 0.5 mm off
    known = [KnownPoint(0, tuple(shifted), 0.05)] + [
        KnownPoint(m, tuple(frame[m]), 0.05) for m in range(1, 5)
    ]
    problem = network_problem(
        [s.transmitter for s in stations],
        sc.observe(stations, frame),
        sigma=SIGMA,
        known_points=known,
        internal="none",
    )
    cal = calibrate_network(problem)
    assert cal.receiver_covariances[0][2, 2] > 0  # estimated, not fixed
    # The point settles between where the angles put it and its control value.
    assert 100.0 < cal.receivers[0, 2] < 100.5
    assert cal.known_point_residuals[0, 2] == pytest.approx(cal.receivers[0, 2] - 100.5)
    assert cal.variance_factor > 1.0


# ---------------------------------------------------------------- the Jacobian
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), form=st.sampled_from(["angle", "paper"]))
def test_analytic_jacobian_matches_finite_differences(hall, seed, form):
    rng = np.random.default_rng(seed)
    problem = hall_problem(
        hall,
        hall.angles(rng, SIGMA),
        internal=[("phi1", "delta_z"), "all", (), ("theta_off",)],
        known_points=[KnownPoint(3, tuple(hall.points[3] + 0.1), 0.2)],
    )
    state = NetworkState(
        np.stack([s.rotation for s in hall.stations]),
        np.stack([s.translation for s in hall.stations]),
        nominal_internals(problem),
        hall.points.copy(),
    )
    model = NetworkModel(problem, state, form)
    x = rng.normal(size=model.layout.size) * 1e-4
    J = model.jacobian(x).toarray()
    columns = rng.choice(model.layout.size, 25, replace=False)
    for c in columns:
        h = np.zeros_like(x)
        h[c] = 1e-6
        numeric = (model.residuals(x + h) - model.residuals(x - h)) / 2e-6
        np.testing.assert_allclose(J[:, c], numeric, rtol=1e-5, atol=1e-5 * np.abs(J).max())


def test_swarm_residuals_equal_the_single_evaluation(hall):
    rng = np.random.default_rng(5)
    problem = hall_problem(hall, hall.angles(rng, SIGMA), internal="all")
    model = NetworkModel(problem, initial_estimate(problem).state, "paper")
    X = rng.normal(size=(7, model.layout.size)) * 1e-3
    batch = model.paper_residuals_batch(X)
    for x, row in zip(X, batch, strict=True):
        np.testing.assert_allclose(row, model.residuals(x), atol=1e-9)


# ---------------------------------------------------------------- larger networks
def test_network_without_a_frame_starts_from_relative_orientation(hall):
    rng = np.random.default_rng(6)
    problem = hall_problem(hall, hall.angles(rng, SIGMA), internal="all")
    start = initial_estimate(problem)
    assert start.method == "relative orientation"
    sparse = calibrate_network(problem)
    dense = calibrate_network(problem, jacobian="dense")
    np.testing.assert_allclose(sparse.receivers, dense.receivers, atol=1e-6)
    np.testing.assert_allclose(sparse.internals, dense.internals, atol=1e-9)
    # Errors against the truth are what the covariance says they are: their Mahalanobis
    # length over all receiver coordinates is χ² with 150 degrees of freedom (σ ≈ 17).
    names = sparse.parameter_names
    columns = [i for i, n in enumerate(names) if n.split(".")[0].startswith("R")]
    err = (sparse.receivers - hall.points).ravel()
    C = sparse.covariance_apriori[np.ix_(columns, columns)]
    chi2 = err @ np.linalg.solve(C, err)
    assert len(columns) == 150
    assert 150 - 4 * 17 < chi2 < 150 + 4 * 17
    for k, s in enumerate(hall.stations):
        error = sparse.internals[k] - np.array(s.transmitter.to_inclinations())
        assert np.all(np.abs(error) < 4 * np.sqrt(np.diag(sparse.internal_covariances[k])))


@pytest.mark.slow
def test_calibration_reaches_the_cramer_rao_bound(hall):
    """Monte Carlo over the angle noise: the scatter of the calibrated parameters matches
    the a-priori covariance (JᵀWJ)⁻¹, and the variance factor averages 1."""
    rng = np.random.default_rng(7)
    trials = 40
    estimates, factors = [], []
    truth_state = NetworkState(
        np.stack([s.rotation for s in hall.stations]),
        np.stack([s.translation for s in hall.stations]),
        np.array([s.transmitter.to_inclinations() for s in hall.stations]),
        hall.points.copy(),
    )
    for _ in range(trials):
        problem = hall_problem(hall, hall.angles(rng, SIGMA), internal=("theta_off",))
        cal = calibrate_network(problem, initial=truth_state)
        x = np.concatenate(
            [
                np.stack([s.translation for s in cal.stations]).ravel(),
                cal.internals[:, 2],
                cal.receivers[:5].ravel(),
            ]
        )
        estimates.append(x)
        factors.append(cal.variance_factor)
    estimates = np.array(estimates)
    truth = np.concatenate(
        [
            np.stack([s.translation for s in hall.stations]).ravel(),
            [s.transmitter.to_inclinations().theta_off for s in hall.stations],
            hall.points[:5].ravel(),
        ]
    )
    problem = hall_problem(hall, hall.angles(rng, 0.0), internal=("theta_off",))
    bound_cal = calibrate_network(problem, scale_by_variance_factor=False)
    S = len(hall.stations)
    bound = np.concatenate(
        [
            np.einsum("kii->ki", bound_cal.station_covariances[:, 3:, 3:]).ravel(),
            bound_cal.internal_covariances[:, 2, 2],
            np.einsum("mii->mi", bound_cal.receiver_covariances[:5]).ravel(),
        ]
    )
    free = bound > 0
    ratio = np.mean((estimates[:, free] - truth[free]) ** 2, axis=0) / bound[free]
    assert np.mean(ratio) == pytest.approx(1.0, abs=0.2)
    assert np.all(ratio < 3.0)
    assert np.mean(factors) == pytest.approx(1.0, abs=0.05)
    assert S == 4


# ---------------------------------------------------------------- diagnostics
def test_a_gross_error_in_the_calibration_is_named(hall):
    rng = np.random.default_rng(8)
    angles = hall.angles(rng, SIGMA)
    seen = np.argwhere(np.isfinite(angles[2, :, 0]))
    m = int(seen[7, 0])
    angles[2, m, 0] += 40 * SIGMA
    cal = calibrate_network(hall_problem(hall, angles))
    assert cal.suspect == (2, m, 0)
    assert abs(cal.normalized_residuals[2, m, 0]) > cal.critical_value
    clean = calibrate_network(hall_problem(hall, hall.angles(rng, SIGMA)))
    assert clean.suspect is None


def test_result_reports_parameters_with_uncertainty(hall):
    rng = np.random.default_rng(9)
    cal = calibrate_network(hall_problem(hall, hall.angles(rng, SIGMA), internal=("delta_z",)))
    rows = cal.parameters()
    assert len(rows) == len(cal.parameter_names) == cal.covariance.shape[0]
    names = [r[0] for r in rows]
    assert {"T1.rz", "T2.delta_z", "R1.x"} <= set(names)
    dz = rows[names.index("T2.delta_z")]
    assert dz[1] == pytest.approx(cal.internals[1, 3])
    assert dz[3] == "mm"
    assert dz[2] == pytest.approx(np.sqrt(cal.internal_covariances[1, 3, 3]))
    assert cal.redundancy == cal.determinacy.redundancy
    assert cal.residuals.shape == (4, 50, 2)
    assert np.nanmax(np.abs(cal.residuals)) < 6 * SIGMA
    assert cal.distance_residuals.shape == (25,)
    assert cal.check.rms < 0.5
    assert 0 < cal.iterations <= cal.evaluations


# ---------------------------------------------------------------- bad input
def test_bad_problems_are_refused_readably():
    stations = sc.table_i_stations()
    txs = [s.transmitter for s in stations]
    angles = sc.observe(stations, sc.table_i_frame())
    with pytest.raises(InputError, match=r"shape \(2, receivers, 2\)"):
        network_problem(txs, angles[0])
    with pytest.raises(InputError, match="two different receivers"):
        network_problem(txs, angles, distances=[(0, 0, 100.0)])
    with pytest.raises(InputError, match="positive length"):
        network_problem(txs, angles, distances=[(0, 1, -4.0)])
    with pytest.raises(InputError, match="twice"):
        network_problem(txs, angles, distances=[(0, 1, 400.0), (1, 0, 400.0)])
    with pytest.raises(InputError, match=r"not in 0\.\.5"):
        network_problem(txs, angles, known_points=[(9, (0, 0, 0))])
    with pytest.raises(InputError, match="Unknown internal"):
        network_problem(txs, angles, internal=["phi3"])
    with pytest.raises(InputError, match="2 transmitters"):
        network_problem(txs, angles, internal=["all", "none", "all"])
    with pytest.raises(InputError, match="gauge"):
        network_problem(txs[:1], angles[:1], distances=exact_frame_distances())
    turned = Transmitter.from_normals(
        [0.6, 0.0, 0.8], [-0.5, 0.5, np.sqrt(0.5)], fan_directions=[[0, 1, 0], [1, 1, 0]]
    )
    with pytest.raises(InputError, match=r"canonical\(\)"):
        network_problem([turned, txs[1]], angles)
    network_problem([turned, txs[1]], angles, internal=["none", "all"])  # fine with fixed internals
    problem = network_problem(txs, angles, distances=exact_frame_distances(), internal="none")
    with pytest.raises(InputError, match="algorithm"):
        calibrate_network(problem, algorithm="ga")
    with pytest.raises(InputError, match="jacobian"):
        calibrate_network(problem, jacobian="numeric")


def test_an_inconsistent_frame_distance_is_named():
    stations = sc.table_i_stations()
    distances = [
        DistanceConstraint(i, j, d * (3.0 if (i, j) == (0, 5) else 1.0))
        for i, j, d in exact_frame_distances()
    ]
    problem = network_problem(
        [s.transmitter for s in stations],
        sc.observe(stations, sc.table_i_frame()),
        sigma=SIGMA,
        distances=distances,
        internal="none",
    )
    with pytest.raises(GeometryError, match=r"R1–R6 \(2163\.331 mm\) does not fit"):
        calibrate_network(problem)


def test_garbage_problems_are_refused_readably():
    stations = sc.table_i_stations()
    txs = [s.transmitter for s in stations]
    angles = sc.observe(stations, sc.table_i_frame())
    with pytest.raises(InputError, match="must be numbers"):
        network_problem(txs, [["x"] * 2] * 2)
    with pytest.raises(InputError, match="A distance must be"):
        network_problem(txs, angles, distances=[("R1", "R2", 400.0)])
    with pytest.raises(InputError, match="A distance must be"):
        network_problem(txs, angles, distances=[(0,)])
    with pytest.raises(InputError, match="A known point must be"):
        network_problem(txs, angles, known_points=[(0, "here")])
    with pytest.raises(InputError, match="Transmitter objects"):
        network_problem(["T1", "T2"], angles)
