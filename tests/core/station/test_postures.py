"""Posture sets: 000 Table 4, the weighted combination, its tests, and the posture advisor."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from core.capture import PostureCapture
from core.errors import InputError, TooFewObservationsError
from core.instruments.array import ReceiverArray
from core.scenes.seed000 import (
    SEED000_TABLE4,
    SEED000_TABLE4_AVERAGE,
    Pose,
    random_rotation,
    seed000_array,
    seed000_nest_postures,
    seed000_transmitter,
    simulate_angles,
    simulate_sweep_events,
)
from core.station.advisor import advise_postures
from core.station.block_fit import block_least_squares
from core.station.postures import combine_postures
from core.station.resection import resect

SIGMA = 1e-5
# 000 Table 4's deviation columns (ΔX, ΔY, ΔZ, ΔL) and its average row.
TABLE4_DEVIATIONS = np.array(
    [[-2.5, -0.4, 0.3, 2.6], [1.7, 0.3, -0.5, 1.8], [-0.1, -0.3, 0.2, 0.4], [0.9, 0.5, -0.1, 1.0]]
)
TABLE4_AVERAGE_DEVIATIONS = (1.3, 0.4, 0.3, 1.5)


def random_spd(rng, scale=1.0):
    A = rng.normal(size=(3, 3))
    return scale * (A @ A.T + 0.3 * np.eye(3))


# ---------------------------------------------------------------- 000 Table 4
def test_table4_of_000_is_reproduced():
    measured = np.array(SEED000_TABLE4)
    # The paper does not print its true value; each row implies one, X − ΔX, and they agree
    # to the table's rounding (X between 9558.5 and 9558.8): use their mean.
    truth = np.mean(measured - TABLE4_DEVIATIONS[:, :3], axis=0)
    posture_set = combine_postures(
        measured, covariances=np.broadcast_to(np.eye(3), (4, 3, 3)), true_point=truth
    )
    table = posture_set.verification_table()
    assert table.reference_label == "true value"
    got = np.array([[r.dx, r.dy, r.dz, r.dl] for r in table.rows])
    # The rows' implied true X spans 9558.5–9558.8, so a row can differ by up to 0.18 mm.
    np.testing.assert_allclose(got, TABLE4_DEVIATIONS, atol=0.2)
    average = table.average
    np.testing.assert_allclose([average.x, average.y, average.z], SEED000_TABLE4_AVERAGE, atol=0.05)
    np.testing.assert_allclose(
        [average.dx, average.dy, average.dz, average.dl], TABLE4_AVERAGE_DEVIATIONS, atol=0.08
    )
    # ΔL is the length of the deviation, row by row, as the paper defines it.
    for row in table.rows:
        assert row.dl == pytest.approx(np.hypot(np.hypot(row.dx, row.dy), row.dz))
    text = table.as_text()
    assert "Average" in text
    assert "9556.1" in text
    assert len(table.as_records()) == 6


def test_deviations_from_the_combined_estimate_without_a_true_value():
    measured = np.array(SEED000_TABLE4)
    posture_set = combine_postures(measured, covariances=np.broadcast_to(np.eye(3), (4, 3, 3)))
    table = posture_set.verification_table()
    assert table.reference_label == "combined estimate"
    # Equal covariances: the combined point is the arithmetic mean, deviations sum to zero.
    np.testing.assert_allclose(posture_set.point, measured.mean(axis=0))
    np.testing.assert_allclose(
        np.sum([[r.dx, r.dy, r.dz] for r in table.rows], axis=0), 0, atol=1e-9
    )
    with pytest.raises(InputError, match="No true point"):
        posture_set.verification_table("true")


# ---------------------------------------------------------------- the combination
def test_weighted_combination_matches_the_closed_form():
    rng = np.random.default_rng(1)
    points = rng.normal(size=(5, 3))
    variances = rng.uniform(0.1, 3.0, size=(5, 3))
    covariances = np.array([np.diag(v) for v in variances])
    posture_set = combine_postures(points, covariances=covariances)
    weights = 1 / variances
    np.testing.assert_allclose(posture_set.point, (weights * points).sum(0) / weights.sum(0))
    np.testing.assert_allclose(np.diag(posture_set.covariance), 1 / weights.sum(0))
    chi2 = np.sum((points - posture_set.point) ** 2 / variances)
    assert posture_set.chi2 == pytest.approx(chi2)
    assert posture_set.dof == 12


@pytest.mark.slow
def test_spread_and_local_tests_follow_their_distributions():
    rng = np.random.default_rng(2)
    truth = np.array([9558.6, 1474.0, -1126.5])
    chi2, nees, local = [], [], []
    for _ in range(2000):
        C = np.array([random_spd(rng) for _ in range(4)])
        points = truth + np.array([rng.multivariate_normal(np.zeros(3), c) for c in C])
        posture_set = combine_postures(points, covariances=C)
        chi2.append(posture_set.chi2)
        e = posture_set.point - truth
        nees.append(e @ np.linalg.solve(posture_set.covariance, e))
        local.extend(posture_set.test_statistics)
    assert stats.kstest(chi2, stats.chi2(9).cdf).pvalue > 0.001
    assert stats.kstest(nees, stats.chi2(3).cdf).pvalue > 0.001
    assert stats.kstest(local, stats.chi2(3).cdf).pvalue > 0.001


def test_a_disagreeing_posture_is_flagged_and_can_be_dropped():
    rng = np.random.default_rng(3)
    C = np.array([random_spd(rng, 0.01) for _ in range(5)])
    points = np.array([rng.multivariate_normal(np.zeros(3), c) for c in C])
    points[3] += 8 * np.sqrt(np.diag(C[3]))  # the probe was not in the nest
    posture_set = combine_postures(points, covariances=C, labels="ABCDE")
    assert not posture_set.consistent
    assert posture_set.suspect == 3
    assert not posture_set.systematic
    table = posture_set.verification_table()
    assert table.rows[3].flagged
    assert "Posture D disagrees" in table.consistency
    cleaned = posture_set.without(3)
    assert cleaned.consistent
    assert cleaned.labels == ("A", "B", "C", "E")


def test_a_spread_no_single_posture_explains_is_called_systematic():
    rng = np.random.default_rng(4)
    C = np.array([random_spd(rng, 0.01) for _ in range(5)])
    points = np.array([rng.multivariate_normal(np.zeros(3), 25 * c) for c in C])
    posture_set = combine_postures(points, covariances=C)
    assert not posture_set.consistent
    assert posture_set.systematic
    assert posture_set.suspect is None
    assert "array's calibration" in posture_set.verification_table().consistency
    assert np.trace(posture_set.covariance_scaled) > np.trace(posture_set.covariance)


def test_one_posture_is_a_point_with_nothing_to_check():
    posture_set = combine_postures(np.array([[1.0, 2.0, 3.0]]), covariances=[np.eye(3)])
    assert posture_set.dof == 0
    assert posture_set.consistent
    assert posture_set.suspect is None
    assert "One posture" in posture_set.verification_table().consistency


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31), st.integers(1, 8))
def test_combination_is_invariant_to_order_and_a_common_shift(seed, count):
    rng = np.random.default_rng(seed)
    C = np.array([random_spd(rng) for _ in range(count)])
    points = rng.normal(size=(count, 3)) * 10
    shift = rng.normal(size=3) * 1000
    a = combine_postures(points, covariances=C)
    order = rng.permutation(count)
    b = combine_postures(points[order] + shift, covariances=C[order])
    np.testing.assert_allclose(b.point, a.point + shift, atol=1e-8)
    np.testing.assert_allclose(b.covariance, a.covariance, rtol=1e-9, atol=1e-12)
    assert b.chi2 == pytest.approx(a.chi2, rel=1e-7, abs=1e-9)


def test_bad_input_raises_clear_errors():
    with pytest.raises(TooFewObservationsError):
        combine_postures([])
    with pytest.raises(InputError, match="covariances"):
        combine_postures(np.zeros((2, 3)))
    with pytest.raises(InputError, match="NaN"):
        combine_postures(np.full((2, 3), np.nan), covariances=np.broadcast_to(np.eye(3), (2, 3, 3)))
    with pytest.raises(InputError, match="positive definite"):
        combine_postures(np.zeros((2, 3)), covariances=np.zeros((2, 3, 3)))
    with pytest.raises(InputError, match="labels"):
        combine_postures(
            np.zeros((2, 3)), covariances=np.broadcast_to(np.eye(3), (2, 3, 3)), labels=["a"]
        )
    A = np.broadcast_to(np.hstack([np.eye(3), np.eye(3)]), (1, 3, 6))
    with pytest.raises(Exception, match="do not determine"):
        block_least_squares(A, np.zeros((1, 3)), np.eye(3)[None])


# ---------------------------------------------------------------- the seed-000 scenario
def capture_posture(tx, array_true, pose, rng, revolutions=100, jitter=10e-9):
    """Events with timing jitter for one posture → PostureCapture → averaged angles."""
    events = simulate_sweep_events(
        tx, pose.apply(array_true.positions), rng, revolutions=revolutions, timing_jitter_s=jitter
    )
    capture = PostureCapture(list(range(len(array_true))), 100e6)
    for chunk in np.array_split(events, 10):
        capture.add(chunk)
    return capture


@pytest.mark.slow
@pytest.mark.parametrize("array_error_mm", [0.0, 0.1])
def test_seed000_end_to_end_spread_is_consistent_with_the_uncertainties(array_error_mm):
    """000 Table 1 transmitter, Table 2 array, four postures on one point at ≈ 9.7 m, events
    with 10 ns timing jitter → capture → resection → posture set, 150 times over; with a
    perfect array, and with one whose calibration is off by 0.1 mm (modelled, as the demo
    does)."""
    tx = seed000_transmitter()
    array = seed000_array(position_sigma=array_error_mm)
    nest, poses = seed000_nest_postures()
    assert np.linalg.norm(nest) == pytest.approx(9735, abs=20)
    rng = np.random.default_rng(5)
    chi2, nees = [], []
    for _ in range(150):
        true_array = ReceiverArray(
            array.positions + rng.normal(scale=array_error_mm, size=array.positions.shape)
        )
        results = []
        for pose in poses:
            capture = capture_posture(tx, true_array, pose, rng)
            assert capture.is_complete
            assert all(g.passed for g in capture.gates())
            averaged = capture.result()
            results.append(resect(tx, array, averaged.angles, sigma=averaged.standard_errors))
        posture_set = combine_postures(results, tx=tx, array=array, true_point=nest)
        chi2.append(posture_set.chi2)
        e = posture_set.point - nest
        nees.append(e @ np.linalg.solve(posture_set.covariance, e))
    # χ²(9) of the spread and χ²(3) of the combined point's error: mean 9 ± 0.35, 3 ± 0.2.
    assert np.mean(chi2) == pytest.approx(9.0, abs=1.2)
    assert np.mean(nees) == pytest.approx(3.0, abs=0.7)
    assert stats.kstest(chi2, stats.chi2(9).cdf).pvalue > 0.001
    table = posture_set.verification_table()
    assert table.reference_label == "true value"
    assert max(r.dl for r in table.rows) < 10.0


# ---------------------------------------------------------------- the advisor
def monte_carlo_point_error(tx, array, poses, rng, position_sigma, trials, joint=True):
    """Combined-point errors with one array calibration error shared by all postures,
    combined with that error modelled (``joint``) or by timing alone."""
    nest = poses[0].translation
    errors = []
    for _ in range(trials):
        true_array = ReceiverArray(
            array.positions + rng.normal(scale=position_sigma, size=array.positions.shape)
        )
        results = [
            resect(tx, array, simulate_angles(tx, true_array, p, rng, sigma=SIGMA), sigma=SIGMA)
            for p in poses
        ]
        model = {"tx": tx, "array": array} if joint else {}
        errors.append(combine_postures(results, **model).point - nest)
    return np.array(errors)


@pytest.mark.slow
@pytest.mark.parametrize("weighting", ["joint", "timing"])
def test_advisor_predicts_the_combined_point_scatter_with_a_miscalibrated_array(weighting):
    tx, array = seed000_transmitter(), seed000_array(position_sigma=0.3)
    _, poses = seed000_nest_postures()
    advice = advise_postures(tx, array, poses, angle_sigma=SIGMA, weighting=weighting)
    assert np.trace(advice.array_part) > 0.1 * np.trace(advice.timing_part)
    errors = monte_carlo_point_error(
        tx, array, poses, np.random.default_rng(6), 0.3, 400, joint=weighting == "joint"
    )
    empirical = np.cov(errors.T)
    assert np.trace(empirical) == pytest.approx(np.trace(advice.current_covariance), rel=0.15)


@pytest.mark.slow
def test_advisor_ranks_orientation_changes_correctly():
    tx, array = seed000_transmitter(), seed000_array(position_sigma=0.2)
    _, poses = seed000_nest_postures()
    start = poses[:2]
    advice = advise_postures(tx, array, start, angle_sigma=SIGMA)
    best, worst = advice.suggestions[0], advice.suggestions[-1]
    # With the shared error modelled another posture never hurts; the ranking is what matters.
    assert best.predicted_std_mm < 0.8 * worst.predicted_std_mm
    assert worst.predicted_std_mm <= advice.current_std_mm * (1 + 1e-9)
    rng = np.random.default_rng(7)
    rms = {}
    for name, s in (("best", best), ("worst", worst)):
        poses_next = [*start, Pose(s.rotation, s.translation)]
        errors = monte_carlo_point_error(tx, array, poses_next, rng, 0.2, 300)
        rms[name] = np.sqrt(np.mean(np.sum(errors**2, axis=1)))
        assert rms[name] == pytest.approx(s.predicted_std_mm, rel=0.15)
    assert rms["best"] < rms["worst"]


def test_advisor_plan_and_target():
    tx, array = seed000_transmitter(), seed000_array(position_sigma=0.1)
    _, poses = seed000_nest_postures()
    advice = advise_postures(tx, array, poses[:1], angle_sigma=SIGMA, target_mm=1.0)
    plan = np.array(advice.plan_std_mm)
    assert len(plan) == 8
    assert np.all(np.diff(plan) <= 1e-12)
    assert plan[0] < advice.current_std_mm
    assert advice.postures_needed == int(np.argmax(plan <= 1.0)) + 1
    assert "more posture" in advice.summary()
    already = advise_postures(tx, array, poses, angle_sigma=SIGMA, target_mm=100.0)
    assert already.postures_needed == 0
    unreachable = advise_postures(tx, array, poses[:1], angle_sigma=SIGMA, target_mm=1e-3)
    assert unreachable.postures_needed is None
    assert "would not reach" in unreachable.summary()


def test_advisor_descriptions_match_the_motion():
    tx, array = seed000_transmitter(), seed000_array()
    nest, poses = seed000_nest_postures()
    advice = advise_postures(tx, array, poses[:1], angle_sigma=SIGMA, angles_deg=(20.0,))
    top = array.positions.mean(axis=0) / np.linalg.norm(array.positions.mean(axis=0))
    toward = -np.array([nest[0], nest[1], 0.0]) / np.hypot(nest[0], nest[1])
    kinds = set()
    for s in advice.suggestions:
        np.testing.assert_allclose(s.translation, nest)  # the tip stays in the nest
        moved = s.rotation @ top - poses[0].rotation @ top
        if "toward the transmitter" in s.description:
            assert moved @ toward > 0
        elif "away from the transmitter" in s.description:
            assert moved @ toward < 0
        kinds.add(s.description.split(" ")[0])
    assert kinds >= {"lean", "turn", "roll"}


def test_advisor_bad_input():
    tx, array = seed000_transmitter(), seed000_array()
    _, poses = seed000_nest_postures()
    with pytest.raises(TooFewObservationsError):
        advise_postures(tx, array, [])
    with pytest.raises(InputError, match="target"):
        advise_postures(tx, array, poses, target="nest")
    with pytest.raises(InputError, match="weighting"):
        advise_postures(tx, array, poses, weighting="equal")
    with pytest.raises(InputError, match="angle_sigma"):
        advise_postures(tx, array, poses, angle_sigma=0.0)
    far = Pose(random_rotation(np.random.default_rng(8)), np.array([100.0, 0.0, 9000.0]))
    with pytest.raises(Exception, match="fewer than 3 receivers"):
        advise_postures(tx, array, [far])


@pytest.mark.slow
def test_modelling_the_array_error_makes_spread_and_uncertainty_honest():
    """000 §4.2.1: the array's calibration error dominates. One error, shared by the four
    postures, per trial: modelled, the spread test and the point's covariance are right;
    ignored, every set looks inconsistent and the point looks far better than it is."""
    tx, array = seed000_transmitter(), seed000_array(position_sigma=0.1)
    nest, poses = seed000_nest_postures()
    rng = np.random.default_rng(9)
    chi2, nees, nees_plain, err, err_plain = [], [], [], [], []
    rejected, rejected_plain = 0, 0
    for _ in range(300):
        true_array = ReceiverArray(
            array.positions + rng.normal(scale=0.1, size=array.positions.shape)
        )
        results = [
            resect(tx, array, simulate_angles(tx, true_array, p, rng, sigma=SIGMA), sigma=SIGMA)
            for p in poses
        ]
        modelled = combine_postures(results, tx=tx, array=array, true_point=nest)
        plain = combine_postures(results, true_point=nest)
        assert modelled.position_sigma == 0.1
        chi2.append(modelled.chi2)
        e, f = modelled.point - nest, plain.point - nest
        nees.append(e @ np.linalg.solve(modelled.covariance, e))
        nees_plain.append(f @ np.linalg.solve(plain.covariance, f))
        err.append(e)
        err_plain.append(f)
        rejected += not modelled.consistent
        rejected_plain += not plain.consistent
    assert stats.kstest(chi2, stats.chi2(9).cdf).pvalue > 0.001
    assert np.mean(nees) == pytest.approx(3.0, abs=0.45)
    assert np.mean(nees_plain) > 30
    # The spread test at α = 1 %: ≈ 3 of 300 sets rejected when modelled, far more if not.
    assert rejected < 12
    assert rejected_plain > 100
    # Generalized least squares with the shared error is also the better estimate.
    assert np.mean(np.sum(np.square(err), 1)) < np.mean(np.sum(np.square(err_plain), 1))


def test_modelling_the_probe_tip_error_makes_the_spread_test_honest():
    """After a probe calibration the array is re-expressed about the solved tip; its error δ
    (one per calibration) puts posture i's point off by R_i δ. Modelled, the spread test
    rejects at its level and the covariance covers the error; ignored, the turned postures
    look as if they disagreed."""
    tx, array = seed000_transmitter(), seed000_array()
    nest, poses = seed000_nest_postures()
    rng = np.random.default_rng(12)
    tip = np.diag([0.05, 0.05, 0.08]) ** 2  # mm², a typical calibrated tip
    chi2, nees, rejected, rejected_plain = [], [], 0, 0
    for _ in range(300):
        delta = rng.multivariate_normal(np.zeros(3), tip)
        # The array used to solve has its origin δ away from the true tip.
        shifted = ReceiverArray(array.positions + delta)
        results = [
            resect(tx, array, simulate_angles(tx, shifted, p, rng, sigma=SIGMA), sigma=SIGMA)
            for p in poses
        ]
        modelled = combine_postures(results, tip_covariance=tip)
        plain = combine_postures(results)
        chi2.append(modelled.chi2)
        e = modelled.point - nest
        nees.append(e @ np.linalg.solve(modelled.covariance, e))
        rejected += not modelled.consistent
        rejected_plain += not plain.consistent
    assert stats.kstest(chi2, stats.chi2(9).cdf).pvalue > 0.001
    assert np.mean(nees) == pytest.approx(3.0, abs=0.45)
    assert rejected < 12  # α = 1 %: about 3 of 300
    assert rejected_plain > 15  # five times too often
    with pytest.raises(InputError, match="tip_covariance"):
        combine_postures(results, tip_covariance=np.eye(2))
    with pytest.raises(InputError, match="resection results"):
        combine_postures(
            np.zeros((2, 3)), covariances=np.broadcast_to(np.eye(3), (2, 3, 3)), tip_covariance=tip
        )


def test_array_model_needs_both_parts_and_resection_results():
    tx, array = seed000_transmitter(), seed000_array(position_sigma=0.1)
    _, poses = seed000_nest_postures()
    rng = np.random.default_rng(10)
    results = [
        resect(tx, array, simulate_angles(tx, array, p, rng, sigma=SIGMA), sigma=SIGMA)
        for p in poses
    ]
    with pytest.raises(InputError, match="both"):
        combine_postures(results, tx=tx)
    with pytest.raises(InputError, match="resection results"):
        combine_postures(
            np.zeros((2, 3)), covariances=np.broadcast_to(np.eye(3), (2, 3, 3)), tx=tx, array=array
        )
    modelled = combine_postures(results, tx=tx, array=array)
    assert modelled.joint_covariance.shape == (12, 12)
    # The shared error correlates the postures: off-diagonal blocks are not zero.
    assert np.abs(modelled.joint_covariance[:3, 3:6]).max() > 0
    dropped = modelled.without(1)
    assert dropped.joint_covariance.shape == (9, 9)
    np.testing.assert_allclose(
        dropped.joint_covariance[3:6, 3:6], modelled.joint_covariance[6:9, 6:9]
    )


def test_advisor_agrees_with_the_posture_set_it_predicts():
    """For solved postures the advisor's 'now' is exactly what combine_postures reports."""
    tx, array = seed000_transmitter(), seed000_array(position_sigma=0.1)
    _, poses = seed000_nest_postures()
    rng = np.random.default_rng(11)
    sigma = rng.uniform(0.5, 2.0, size=(len(array), 2)) * SIGMA
    results = []
    for pose in poses:
        angles = simulate_angles(tx, array, pose, rng, sigma=SIGMA)
        angles[rng.integers(len(array)), rng.integers(2)] = np.nan  # a fan not seen
        results.append(resect(tx, array, angles, sigma=sigma))
    advice = advise_postures(tx, array, results)
    posture_set = combine_postures(results, tx=tx, array=array)
    np.testing.assert_allclose(advice.current_covariance, posture_set.covariance, rtol=1e-6)
    timing_only = advise_postures(tx, array, results, weighting="timing", position_sigma=0.0)
    np.testing.assert_allclose(
        timing_only.current_covariance, combine_postures(results).covariance, rtol=1e-6
    )
