"""Predicted point uncertainty against the real solvers: resection with array-calibration
error, network intersection with station-calibration error."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.errors import InputError
from core.network import Station, predict_covariance
from core.scenes import seed001 as sc
from core.scenes.seed000 import Pose, seed000_array, seed000_postures, seed000_transmitter
from core.station.postures import combine_postures
from core.station.resection import resect
from core.uncertainty.points import (
    AngleNoise,
    combination_weights,
    facing_postures,
    predict_network,
    predict_resection,
    simulate_network,
    simulate_resection,
)

NEST = np.array([9558.6, 1474.0, -1126.5])  # 000 Table 4's average, mm
SIGMA = 1e-5


@pytest.fixture(scope="module")
def scene():
    return seed000_transmitter(), seed000_array()


def table3_rotations():
    return np.array([p.rotation for p in seed000_postures()])


def assert_covariance_matches(samples, predicted, rtol):
    """Sample covariance against a prediction, direction by direction along its axes."""
    lam, vec = np.linalg.eigh(predicted)
    projected = (samples - samples.mean(axis=0)) @ vec
    np.testing.assert_allclose(projected.std(axis=0, ddof=1), np.sqrt(lam), rtol=rtol)


# ---------------------------------------------------------------- resection
def test_angle_part_is_the_resection_covariance(scene):
    tx, array = scene
    R = table3_rotations()[1]
    prediction = predict_resection(
        tx, array, NEST, postures=R, noise=AngleNoise.of_reading(SIGMA), array_sigma=0.0
    )
    # Independent reference: the solver's own a-priori covariance on exact angles.
    angles = tx.predict_angles(Pose(R, NEST).apply(array.positions))
    solved = resect(tx, array, angles, SIGMA)
    np.testing.assert_allclose(
        prediction.covariance[0], solved.covariance_apriori[3:, 3:], rtol=1e-6
    )
    assert np.all(prediction.components["array calibration"] == 0)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("postures", "combination"),
    [(None, "weighted"), (4, "weighted"), ("table3", "weighted"), ("table3", "average")],
)
def test_resection_prediction_matches_monte_carlo_with_array_error(scene, postures, combination):
    tx, array = scene
    postures = table3_rotations() if postures == "table3" else postures
    kwargs = {
        "postures": postures,
        "noise": AngleNoise.of_reading(SIGMA),
        "array_sigma": 0.1,
        "combination": combination,
    }
    prediction = predict_resection(tx, array, NEST, **kwargs)
    samples = simulate_resection(tx, array, NEST, trials=4000, rng=7, **kwargs)
    # 4000 trials: 1.1 % standard error on a standard deviation.
    assert_covariance_matches(samples, prediction.covariance[0], rtol=0.05)
    np.testing.assert_allclose(samples.mean(axis=0), NEST, atol=0.15)


def test_array_calibration_dominates_as_000_finds(scene):
    # 000 §4.2.1: with a 0.1 mm array calibration and 2″ angles the array's error is what
    # Table 4's 1–2.6 mm spread is made of. The paper's Average row is the plain mean.
    tx, array = scene
    kwargs = {
        "postures": table3_rotations(),
        "noise": AngleNoise.of_reading(SIGMA),
        "array_sigma": 0.1,
    }
    p = predict_resection(tx, array, NEST, combination="average", **kwargs)
    assert p.share("array calibration")[0] > 0.8
    assert 1.0 < p.std[0, 0] < 3.0
    assert p.share("array calibration")[0] + p.share("angle noise")[0] == pytest.approx(1.0)
    # The program's weighted combination plays the postures against each other and
    # cancels part of the shared array error: never worse than the mean, here much better.
    w = predict_resection(tx, array, NEST, **kwargs)
    assert np.all(np.linalg.eigvalsh(p.covariance[0] - w.covariance[0]) > -1e-12)
    assert w.std[0, 0] < 0.8 * p.std[0, 0]
    assert "000 Table 4's Average" in p.assumptions
    assert "as the program does" in w.assumptions


def test_array_error_is_shared_by_postures_and_does_not_average(scene):
    tx, array = scene
    R = table3_rotations()[2]
    one = predict_resection(tx, array, NEST, postures=R, array_sigma=0.1)
    same_four = predict_resection(tx, array, NEST, postures=np.stack([R] * 4), array_sigma=0.1)
    np.testing.assert_allclose(
        same_four.components["angle noise"], one.components["angle noise"] / 4, rtol=1e-9
    )
    np.testing.assert_allclose(
        same_four.components["array calibration"], one.components["array calibration"], rtol=1e-9
    )
    # Different postures decorrelate it in part: the mean of the four Table 3 postures
    # has a smaller array error than the postures have on average.
    varied = predict_resection(
        tx, array, NEST, postures=table3_rotations(), array_sigma=0.1, combination="average"
    )
    singles = [
        np.trace(
            predict_resection(tx, array, NEST, postures=R, array_sigma=0.1).components[
                "array calibration"
            ][0]
        )
        for R in table3_rotations()
    ]
    varied_array = np.trace(varied.components["array calibration"][0])
    assert varied_array < 0.9 * np.mean(singles)
    # Identical postures: the weighted combination has nothing to play off, it is the mean.
    weighted = predict_resection(tx, array, NEST, postures=np.stack([R] * 4), array_sigma=0.1)
    np.testing.assert_allclose(weighted.covariance, same_four.covariance, rtol=1e-9)


@pytest.mark.parametrize("tip", [False, True])
def test_weighted_prediction_is_what_combine_postures_computes(scene, tip):
    # The solver's own combination (core.station.postures) on exact angles: its covariance
    # is the prediction's — the array's error and the calibrated tip's, one each, shared by
    # the postures, and their angle noise, independent.
    tx, array = scene
    array = array.__class__(array.positions, array.names, 0.1)
    tip_covariance = np.array(
        [[0.012, -0.001, 0.003], [-0.001, 0.016, 0.004], [0.003, 0.004, 0.018]]
    )
    tip_covariance = tip_covariance if tip else None
    poses = seed000_postures()
    noise = AngleNoise(per_revolution=4.6e-6, revolutions=100)
    results = [
        resect(
            tx, array, tx.predict_angles(Pose(p.rotation, NEST).apply(array.positions)), noise.sigma
        )
        for p in poses
    ]
    solved = combine_postures(results, tx=tx, array=array, tip_covariance=tip_covariance)
    predicted = predict_resection(
        tx, array, NEST, postures=table3_rotations(), noise=noise, tip_covariance=tip_covariance
    )
    np.testing.assert_allclose(predicted.covariance[0], solved.covariance, rtol=1e-6)
    assert ("probe tip" in predicted.components) == tip
    weights = combination_weights(
        tx, array, NEST, postures=table3_rotations(), noise=noise, tip_covariance=tip_covariance
    )
    np.testing.assert_allclose(weights.sum(axis=0), np.eye(3), atol=1e-9)
    points = np.array([r.probe for r in results])
    np.testing.assert_allclose(np.einsum("pab,pb->a", weights, points), solved.point, atol=1e-6)


@pytest.mark.slow
def test_weight_draws_give_the_sigma_a_capture_gives_on_average(scene):
    # The program weights each reading by the standard error its capture estimates from
    # 100 revolutions (±7 %); the weighted combination's cancellation of the shared array
    # error suffers from it. The draws predict the mean of what combine_postures reports.
    tx, array = scene
    array = array.__class__(array.positions, array.names, 0.1)
    noise = AngleNoise(per_revolution=4.6e-6, revolutions=100)
    R = table3_rotations()
    exact = predict_resection(tx, array, NEST, postures=R, noise=noise)
    drawn = predict_resection(tx, array, NEST, postures=R, noise=noise, weight_draws=64)
    again = predict_resection(tx, array, NEST, postures=R, noise=noise, weight_draws=64)
    np.testing.assert_array_equal(drawn.covariance, again.covariance)  # seeded
    assert drawn.std[0, 0] > 1.05 * exact.std[0, 0]
    rng = np.random.default_rng(3)
    angles = [tx.predict_angles(Pose(r, NEST).apply(array.positions)) for r in R]
    variances = []
    for _ in range(60):
        estimated = [noise.sigma * np.sqrt(rng.chisquare(99, a.shape) / 99) for a in angles]
        results = [resect(tx, array, a, s) for a, s in zip(angles, estimated, strict=True)]
        variances.append(np.diag(combine_postures(results, tx=tx, array=array).covariance))
    np.testing.assert_allclose(drawn.std[0], np.sqrt(np.mean(variances, axis=0)), rtol=0.06)
    # Readings given directly (one revolution) have no estimated σ: no draws.
    direct = AngleNoise.of_reading(noise.sigma)
    one = predict_resection(tx, array, NEST, postures=R, noise=direct, weight_draws=64)
    np.testing.assert_allclose(one.covariance, exact.covariance, rtol=1e-12)


def test_angle_noise_of_a_front_ends_timing():
    # 10 ns on the strobe and on the crossing at 50 Hz: 2π 50 √2 10 ns = 0.92″ per revolution;
    # a 100 MHz clock's ticks add 10 ns/√12 in quadrature; 2 s average 100 revolutions.
    noise = AngleNoise.of_timing(10e-9, 50.0, 2.0)
    assert noise.per_revolution == pytest.approx(2 * np.pi * 50 * np.sqrt(2) * 10e-9)
    assert noise.revolutions == 100
    ticked = AngleNoise.of_timing(10e-9, 50.0, 2.0, tick_hz=100e6)
    assert ticked.per_revolution == pytest.approx(noise.per_revolution * np.sqrt(1 + 1 / 12))
    with pytest.raises(InputError):
        AngleNoise.of_timing(10e-9, 0.0, 2.0)


def test_array_covariance_matrix_equals_the_scalar_sigma(scene):
    tx, array = scene
    a = predict_resection(tx, array, NEST, array_sigma=0.2)
    b = predict_resection(tx, array, NEST, array_covariance=0.04 * np.eye(18))
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-12)
    # An error of the whole array along its own frame moves only the probe it defines.
    c = predict_resection(tx, array.__class__(array.positions, position_sigma=0.2), NEST)
    np.testing.assert_allclose(a.covariance, c.covariance, rtol=1e-12)


def test_station_frame_is_the_tx_frame_turned(scene):
    tx, array = scene
    R = Rotation.from_rotvec([0.02, -0.01, 1.2]).as_matrix()
    t = np.array([1000.0, -2000.0, 300.0])
    world = NEST @ R.T + t
    in_tx = predict_resection(tx, array, NEST, array_sigma=0.1)
    in_world = predict_resection(Station(tx, R, t), array, world, array_sigma=0.1)
    np.testing.assert_allclose(in_world.covariance[0], R @ in_tx.covariance[0] @ R.T, rtol=1e-6)
    assert in_world.frame == "world"
    np.testing.assert_allclose(in_world.radius(), in_tx.radius(), rtol=1e-6)


def test_facing_postures_hold_the_probe_down_towards_the_transmitter():
    R = facing_postures([[5000.0, 5000.0, -1000.0]], turns=[0.0, np.pi / 2])
    assert R.shape == (1, 2, 3, 3)
    np.testing.assert_allclose(R[0, 0] @ [0, 0, 1], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(R[0, 0] @ [1, 0, 0], -np.array([1, 1, 0]) / np.sqrt(2))
    np.testing.assert_allclose(np.linalg.det(R), 1.0)


def test_points_the_fans_cannot_reach_are_not_determined(scene):
    tx, array = scene
    p = predict_resection(tx, array, [[2000.0, 0.0, 3000.0], NEST])  # 56° up; the nest
    np.testing.assert_array_equal(p.determined, [False, True])
    assert np.all(np.isnan(p.covariance[0]))
    assert np.isnan(p.radius()[0])
    # Several postures, weighted, with draws: the same, also when no point is covered.
    for probes in ([[2000.0, 0.0, 3000.0], NEST], [[2000.0, 0.0, 3000.0]]):
        q = predict_resection(tx, array, probes, postures=4, weight_draws=2)
        assert not q.determined[0]
        assert np.all(np.isnan(q.covariance[0]))
    assert q.determined.sum() == 0


# ---------------------------------------------------------------- network
def test_network_angle_part_is_predict_covariance():
    stations = sc.table_i_stations()
    P = np.array(sc.TABLE_V_RECEIVERS)
    p = predict_network(stations, P, noise=AngleNoise(per_revolution=5e-5, revolutions=25))
    np.testing.assert_allclose(p.covariance, predict_covariance(stations, P, 1e-5), rtol=1e-12)


@pytest.mark.slow
def test_network_prediction_matches_monte_carlo_with_station_errors():
    stations = sc.table_i_stations()
    P = np.array(sc.TABLE_V_RECEIVERS)
    C = np.zeros((2, 6, 6))
    C[0] = np.diag([2e-5**2] * 3 + [0.1**2] * 3)
    C[1] = np.diag([1e-5**2] * 3 + [0.2**2] * 3)
    C[1, 2, 3] = C[1, 3, 2] = 0.5 * 1e-5 * 0.2  # a correlated heading and x
    kwargs = {"noise": AngleNoise.of_reading(7e-6), "station_covariances": C}
    prediction = predict_network(stations, P, **kwargs)
    samples = simulate_network(stations, P, trials=4000, rng=3, **kwargs)
    for m in range(len(P)):
        assert_covariance_matches(samples[:, m], prediction.covariance[m], rtol=0.05)
    # The station errors are the larger part here, and they are shared by the points.
    assert np.all(prediction.share("station calibration") > 0.5)
    joint = np.zeros((12, 12))
    joint[:6, :6], joint[6:, 6:] = C
    same = predict_network(stations, P, noise=kwargs["noise"], station_covariances=joint)
    np.testing.assert_allclose(same.covariance, prediction.covariance, rtol=1e-12)


def test_a_heading_error_moves_a_point_by_its_lever_arm():
    # Independent reference: T2's heading error δ turns its bearings by δ; at a point
    # straight along T2's x axis... use a finite turn of the station instead.
    stations = sc.table_i_stations()
    P = np.array([[5000.0, 10000.0, 400.0]])
    C = np.zeros((2, 6, 6))
    C[1, 2, 2] = 1e-5**2
    p = predict_network(stations, P, noise=AngleNoise.of_reading(1e-9), station_covariances=C)
    h = 1e-6
    turned = Station(
        stations[1].transmitter,
        Rotation.from_rotvec([0, 0, h]).as_matrix() @ stations[1].rotation,
        stations[1].translation,
    )
    angles = np.stack([s.predict_angles(P) for s in (stations[0], turned)])
    from core.network import intersect

    moved = (intersect(stations, angles, sigma=1e-6).points[0] - P[0]) / h
    expected = np.outer(moved, moved) * 1e-5**2
    np.testing.assert_allclose(
        p.components["station calibration"][0], expected, rtol=1e-3, atol=1e-12
    )


def test_angle_noise_averages_to_its_floor():
    n = AngleNoise(per_revolution=4e-5, revolutions=16, floor=3e-6)
    assert n.sigma == pytest.approx(np.hypot(1e-5, 3e-6))
    assert AngleNoise().sigma == pytest.approx(1e-5)
    assert "100 revolution(s) averaged" in AngleNoise().describe()
    with pytest.raises(InputError, match="per revolution"):
        AngleNoise(per_revolution=0.0)
    with pytest.raises(InputError, match="revolutions"):
        AngleNoise(revolutions=0)
    with pytest.raises(InputError, match="floor"):
        AngleNoise(floor=-1.0)


def test_bad_input_is_refused(scene):
    tx, array = scene
    with pytest.raises(InputError, match="ReceiverArray"):
        predict_resection(tx, [[0, 0, 0]], NEST)
    with pytest.raises(InputError, match=r"\(M, 3\)"):
        predict_resection(tx, array, [[1.0, 2.0]])
    with pytest.raises(InputError, match="proper rotation"):
        predict_resection(tx, array, NEST, postures=2 * np.eye(3))
    with pytest.raises(InputError, match="postures must be"):
        predict_resection(tx, array, NEST, postures=np.zeros((2, 2)))
    with pytest.raises(InputError, match=r"\(18, 18\)"):
        predict_resection(tx, array, NEST, array_covariance=np.eye(3))
    with pytest.raises(InputError, match="combination"):
        predict_resection(tx, array, NEST, combination="median")
    with pytest.raises(InputError, match="tip"):
        predict_resection(tx, array, NEST, tip_covariance=np.eye(2))
    with pytest.raises(InputError, match="weight_draws"):
        predict_resection(tx, array, NEST, weight_draws=-1)
    with pytest.raises(InputError, match="Transmitter or a Station"):
        predict_resection("tx", array, NEST)
    with pytest.raises(InputError, match="Station covariances"):
        predict_network(sc.table_i_stations(), NEST, station_covariances=np.eye(6))
    with pytest.raises(InputError, match="AngleNoise"):
        predict_network(sc.table_i_stations(), NEST, noise="2 arcsec")
