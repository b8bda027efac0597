"""Probe calibration: exactness, an independent closed form, statistics, bad geometry."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from core.errors import GeometryError, InputError, TooFewObservationsError
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import rot_z
from core.scenes.seed000 import (
    Pose,
    perturb_rotation,
    random_rotation,
    seed000_array,
    seed000_nest_postures,
    seed000_transmitter,
    simulate_angles,
)
from core.station.advisor import advise_postures
from core.station.probe import calibrate_probe
from core.station.resection import resect

SIGMA = 1e-5


def measured_scene(seed=0):
    """The seed-000 array as it is before probe calibration: receivers known in some frame
    of the measuring system, the tip at an unknown offset in it; the four Table 3 postures
    with the tip in the Table 4 nest."""
    rng = np.random.default_rng(seed)
    table2 = seed000_array()
    R_m = random_rotation(rng)
    offset = np.array([120.0, -40.0, 300.0])  # the tip, in the measuring frame
    measured = ReceiverArray(table2.positions @ R_m.T + offset, table2.names)
    nest, poses = seed000_nest_postures()
    # tx_from_measured = tx_from_table2 ∘ table2_from_measured.
    postures = [
        Pose(p.rotation @ R_m.T, p.translation - p.rotation @ R_m.T @ offset) for p in poses
    ]
    return seed000_transmitter(), measured, table2, offset, nest, postures


def solve(tx, array, postures, rng, sigma=SIGMA):
    return [
        resect(tx, array, simulate_angles(tx, array, p, rng, sigma=sigma), sigma=SIGMA)
        for p in postures
    ]


@pytest.fixture(scope="module")
def scene():
    return measured_scene()


# ---------------------------------------------------------------- exactness
@pytest.mark.parametrize("weighted", [True, False])
def test_noise_free_postures_give_the_tip_exactly(scene, weighted):
    tx, measured, _table2, offset, nest, postures = scene
    results = solve(tx, measured, postures, np.random.default_rng(1), sigma=0.0)
    calibration = calibrate_probe(results, weighted=weighted)
    np.testing.assert_allclose(calibration.offset, offset, atol=1e-6)
    np.testing.assert_allclose(calibration.pivot, nest, atol=1e-6)
    assert calibration.rms_mm < 1e-6
    assert calibration.dof == 6
    assert calibration.weighted is weighted


def test_matches_the_centred_closed_form(scene):
    """Independent reference: eliminating q (centring) leaves
    Σ (R_i − R̄)ᵀ(R_i − R̄) p = −Σ (R_i − R̄)ᵀ(T_i − T̄), and q = mean(R_i p + T_i)."""
    tx, measured, _, _, _, postures = scene
    results = solve(tx, measured, postures, np.random.default_rng(2))
    R = np.array([r.rotation for r in results])
    T = np.array([r.translation for r in results])
    Rc, Tc = R - R.mean(0), T - T.mean(0)
    p = np.linalg.solve(np.einsum("mki,mkj->ij", Rc, Rc), -np.einsum("mki,mk->i", Rc, Tc))
    q = np.mean(R @ p + T, axis=0)
    unweighted = calibrate_probe(results, weighted=False)
    np.testing.assert_allclose(unweighted.offset, p, atol=1e-8)
    np.testing.assert_allclose(unweighted.pivot, q, atol=1e-8)
    np.testing.assert_allclose(unweighted.residuals, R @ p + T - q, atol=1e-8)


def test_calibrated_array_is_table2(scene):
    tx, measured, table2, _, _, postures = scene
    results = solve(tx, measured, postures, np.random.default_rng(3), sigma=0.0)
    calibrated = calibrate_probe(results).calibrated_array(measured)
    assert calibrated.names == table2.names
    np.testing.assert_allclose(calibrated.positions, table2.positions, atol=1e-6)
    # 000 Table 2's frame: P0 on the −z axis, P1 in the xz plane with x > 0.
    np.testing.assert_allclose(calibrated.positions[0, :2], 0.0, atol=1e-9)
    assert calibrated.positions[0, 2] < 0
    assert abs(calibrated.positions[1, 1]) < 1e-9
    assert calibrated.positions[1, 0] > 0


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31), st.floats(-500, 500), st.floats(-500, 500), st.floats(0, 800))
def test_any_measuring_frame_round_trips(seed, ox, oy, oz):
    rng = np.random.default_rng(seed)
    table2 = seed000_array()
    R_m = random_rotation(rng)
    offset = np.array([ox, oy, oz])
    measured = ReceiverArray(table2.positions @ R_m.T + offset, table2.names)
    calibration = calibrate_probe(
        [
            resect(
                seed000_transmitter(),
                measured,
                simulate_angles(
                    seed000_transmitter(),
                    measured,
                    Pose(p.rotation @ R_m.T, p.translation - p.rotation @ R_m.T @ offset),
                    rng,
                ),
                sigma=SIGMA,
            )
            for p in seed000_nest_postures()[1]
        ]
    )
    np.testing.assert_allclose(calibration.offset, offset, atol=1e-5)
    np.testing.assert_allclose(
        calibration.calibrated_array(measured).positions, table2.positions, atol=1e-5
    )


# ---------------------------------------------------------------- statistics
@pytest.mark.slow
def test_recovered_offset_is_within_its_reported_uncertainty(scene):
    tx, measured, _, offset, _nest, postures = scene
    rng = np.random.default_rng(4)
    trials = 600
    nees, chi2, weighted_err, plain_err = [], [], [], []
    for _ in range(trials):
        results = solve(tx, measured, postures, rng)
        calibration = calibrate_probe(results)
        e = calibration.offset - offset
        nees.append(e @ np.linalg.solve(calibration.offset_covariance, e))
        chi2.append(calibration.chi2)
        weighted_err.append(e)
        plain_err.append(calibrate_probe(results, weighted=False).offset - offset)
    # Offset error against its covariance: χ²(3) — mean 3 (± 0.1 for 600 trials).
    assert np.mean(nees) == pytest.approx(3.0, abs=0.35)
    assert stats.kstest(nees, stats.chi2(3).cdf).pvalue > 0.001
    # The fit's own test: χ²(3·4 − 6).
    assert np.mean(chi2) == pytest.approx(6.0, abs=0.6)
    assert stats.kstest(chi2, stats.chi2(6).cdf).pvalue > 0.001
    # Weighting by the posture covariances is what makes it efficient.
    rms = np.sqrt(np.mean(np.sum(np.square(weighted_err), axis=1)))
    plain = np.sqrt(np.mean(np.sum(np.square(plain_err), axis=1)))
    assert rms < 0.5 * plain


def test_a_posture_whose_tip_slipped_is_named(scene):
    tx, measured, _, offset, nest, postures = scene
    extra = perturb_rotation(postures[0].rotation, 0.3, np.random.default_rng(5))
    slipped = [*postures, Pose(extra, nest - extra @ offset)]
    # The tip slipped 1.5 mm sideways and down in posture 3 (index 2).
    slipped[2] = Pose(slipped[2].rotation, slipped[2].translation + np.array([0.0, 1.0, -1.0]))
    calibration = calibrate_probe(solve(tx, measured, slipped, np.random.default_rng(6)))
    assert not calibration.consistent
    assert calibration.suspect == 2
    clean = calibrate_probe(
        solve(
            tx, measured, [*postures, Pose(extra, nest - extra @ offset)], np.random.default_rng(6)
        )
    )
    assert clean.consistent
    assert clean.suspect is None


def test_a_nest_that_wanders_is_systematic_not_one_posture(scene):
    tx, measured, _, offset, nest, postures = scene
    rng = np.random.default_rng(13)
    extra = [perturb_rotation(postures[k % 4].rotation, 0.25, rng) for k in range(3)]
    poses = [*postures, *(Pose(R, nest - R @ offset) for R in extra)]
    # Every posture's tip lands 1–2 mm from the others: no single one is to blame.
    wandering = [Pose(p.rotation, p.translation + rng.normal(scale=1.0, size=3)) for p in poses]
    calibration = calibrate_probe(solve(tx, measured, wandering, rng))
    assert not calibration.consistent
    assert calibration.systematic
    assert calibration.suspect is None


# ---------------------------------------------------------------- bad geometry and input
def test_postures_too_similar_are_rejected_with_the_condition(scene):
    tx, measured, _, offset, nest, postures = scene
    rng = np.random.default_rng(7)
    base = postures[0].rotation
    close = []
    for _ in range(5):
        R = perturb_rotation(base, np.radians(0.5), rng)
        close.append(Pose(R, nest - R @ offset))
    with pytest.raises(GeometryError, match=r"too similar.*condition number") as info:
        calibrate_probe(solve(tx, measured, close, rng))
    assert "Tilt the array" in info.value.hint


def test_turning_about_one_axis_only_leaves_the_tip_free_along_it(scene):
    tx, measured, _, offset, nest, postures = scene
    rng = np.random.default_rng(8)
    axis_tx = postures[0].rotation @ np.array([0.0, 0.0, 1.0])  # hmm: measuring frame z
    turns = []
    for angle in np.radians([0, 20, 40, 60, 80]):
        K = np.array(
            [
                [0, -axis_tx[2], axis_tx[1]],
                [axis_tx[2], 0, -axis_tx[0]],
                [-axis_tx[1], axis_tx[0], 0],
            ]
        )
        Rz = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
        R = Rz @ postures[0].rotation
        turns.append(Pose(R, nest - R @ offset))
    with pytest.raises(GeometryError, match="too similar") as info:
        calibrate_probe(solve(tx, measured, turns, rng))
    # The message names the weakest axis: the turning axis, in the array frame.
    assert "(0.00, 0.00, 1.00)" in str(info.value) or "(-0.00, -0.00, -1.00)" in str(info.value)


def test_too_few_postures_and_bad_input(scene):
    tx, measured, _, _, _, postures = scene
    results = solve(tx, measured, postures, np.random.default_rng(9))
    with pytest.raises(TooFewObservationsError, match="at least 4"):
        calibrate_probe(results[:3])
    assert calibrate_probe(results[:3], min_postures=3).dof == 3
    with pytest.raises(InputError, match="at least 3"):
        calibrate_probe(results, min_postures=2)
    with pytest.raises(InputError, match="resection results"):
        calibrate_probe([r.translation for r in results])


@pytest.mark.parametrize(
    ("argument", "value"),
    [
        ("max_iterations", 0),
        ("max_iterations", -3),
        ("max_iterations", 2.5),
        ("max_iterations", True),
        ("min_postures", 3.5),
        ("max_condition", float("nan")),
        ("max_condition", "50"),
        ("alpha", float("nan")),
        ("alpha", 0.0),
        ("alpha", 0.7),
        ("alpha", "0.01"),
    ],
)
def test_bad_settings_are_refused_naming_the_argument(scene, argument, value):
    """Issue 21 finding 7: max_iterations=0 raised UnboundLocalError, alpha=nan silently
    switched the posture tests off."""
    tx, measured, _, _, _, postures = scene
    results = solve(tx, measured, postures, np.random.default_rng(9))
    with pytest.raises(InputError, match=argument):
        calibrate_probe(results, **{argument: value})


def test_absurd_translations_are_refused_as_such_not_as_bad_geometry(scene):
    """Issue 21 finding 7: 1e9 mm translations made the solve report too few receivers."""
    import dataclasses

    tx, measured, _, _, _, postures = scene
    results = solve(tx, measured, postures, np.random.default_rng(9))
    far = [dataclasses.replace(r, translation=r.translation * 1e6) for r in results]
    for kwargs in ({}, {"tx": tx, "array": measured}):
        with pytest.raises(InputError, match=r"postures\[\d\]\.translation .* km"):
            calibrate_probe(far, **kwargs)


@pytest.mark.parametrize("alpha", [float("nan"), -0.1, 0.5, "0.01"])
def test_combine_postures_refuses_an_alpha_that_would_switch_its_test_off(scene, alpha):
    from core.station.postures import combine_postures

    tx, measured, _, _, _, postures = scene
    results = solve(tx, measured, postures, np.random.default_rng(9))
    with pytest.raises(InputError, match="alpha"):
        combine_postures(results, alpha=alpha)


# ---------------------------------------------------------------- the advisor, probe target
@pytest.mark.slow
def test_advisor_predicts_the_probe_offset_scatter(scene):
    tx, measured, _, offset, _, postures = scene
    advice = advise_postures(
        tx,
        measured,
        postures,
        target="probe",
        angle_sigma=SIGMA,
        position_sigma=0.0,
        probe_offset=offset,
    )
    rng = np.random.default_rng(10)
    errors = np.array(
        [calibrate_probe(solve(tx, measured, postures, rng)).offset - offset for _ in range(400)]
    )
    empirical = np.cov(errors.T)
    assert np.trace(empirical) == pytest.approx(np.trace(advice.current_covariance), rel=0.15)
    np.testing.assert_allclose(
        np.sqrt(np.diag(empirical)), np.sqrt(np.diag(advice.current_covariance)), rtol=0.15
    )


def test_advisor_tells_the_crew_how_to_turn_a_poor_probe_set(scene):
    tx, measured, _, offset, nest, postures = scene
    # Three postures turned about one axis: the tip is free along it.
    axis = postures[0].rotation @ np.array([0.0, 0.0, 1.0])
    turned = []
    for angle in np.radians([0.0, 25.0, 50.0]):
        R = rot_z(np.array(0.0))  # start from identity, then turn about ``axis``
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        R = (np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K) @ postures[0].rotation
        turned.append(Pose(R, nest - R @ offset))
    advice = advise_postures(
        tx, measured, turned, target="probe", probe_offset=offset, position_sigma=0.05
    )
    assert not np.isfinite(advice.current_std_mm) or advice.current_std_mm > 10
    best = advice.best
    assert best is not None
    assert np.isfinite(best.predicted_std_mm)
    assert best.predicted_std_mm < 1.0
    # The best change is not another turn about the same axis.
    assert abs(best.axis_tx @ axis) < 0.9


@pytest.mark.slow
def test_modelling_the_array_error_keeps_the_offset_uncertainty_honest():
    tx, measured, _, offset, _, postures = measured_scene(seed=11)
    measured = ReceiverArray(measured.positions, measured.names, position_sigma=0.1)
    rng = np.random.default_rng(12)
    nees, nees_plain = [], []
    for _ in range(300):
        true_array = ReceiverArray(
            measured.positions + rng.normal(scale=0.1, size=measured.positions.shape)
        )
        results = [
            resect(tx, measured, simulate_angles(tx, true_array, p, rng, sigma=SIGMA), sigma=SIGMA)
            for p in postures
        ]
        modelled = calibrate_probe(results, tx=tx, array=measured)
        plain = calibrate_probe(results)
        e, f = modelled.offset - offset, plain.offset - offset
        nees.append(e @ np.linalg.solve(modelled.offset_covariance, e))
        nees_plain.append(f @ np.linalg.solve(plain.offset_covariance, f))
    assert np.mean(nees) == pytest.approx(3.0, abs=0.45)
    assert np.mean(nees_plain) > 10
