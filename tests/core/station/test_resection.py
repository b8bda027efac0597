"""Single-station resection: exactness, efficiency (Cramér–Rao), formulations, errors."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.errors import ConvergenceError, GeometryError, InputError, TooFewObservationsError
from core.geometry.rotations import rodrigues, rotvec_from_matrix
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import Transmitter
from core.scenes.seed000 import (
    Pose,
    perturb_rotation,
    random_rotation,
    seed000_array,
    seed000_postures,
    seed000_transmitter,
    simulate_angles,
)
from core.station.resection import (
    _AngleModel,
    _fit_planes_on_so3,
    _linear_initial,
    _MeasuredPlanes,
    _normal_matrix_svd,
    _refine_so3,
    linearize_poses,
    resect,
    resect_batch,
)

DEG = np.pi / 180
SIGMA = 1e-5  # rad, ≈ 2″ per averaged scan angle


@pytest.fixture(scope="module")
def scene():
    return seed000_transmitter(), seed000_array(), seed000_postures()


def random_pose_in_front(rng, distance=9700.0):
    """An array pose facing the transmitter at a random azimuth, near the horizon."""
    az = rng.uniform(-np.pi, np.pi)
    el = rng.uniform(-8, 8) * DEG
    T = distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    # Array z (towards the probe from P0) roughly pointing down, with random tilt and turn.
    base = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    flip = np.diag([1.0, -1.0, -1.0])
    return Pose(perturb_rotation(base @ flip, rng.uniform(0, 0.5), rng), T)


def rotation_vector(R):
    return rotvec_from_matrix(R)


def rotation_angle(R):
    """Angle of a rotation, from its skew part (arccos of the trace loses half the digits)."""
    return np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2


# ---------------------------------------------------------------- exactness
@pytest.mark.parametrize("initial", ["auto", "linear", "p3p"])
def test_noise_free_data_is_recovered_exactly(scene, initial):
    tx, array, poses = scene
    rng = np.random.default_rng(11)
    for pose in [*poses, *(random_pose_in_front(rng) for _ in range(20))]:
        angles = simulate_angles(tx, array, pose, rng)
        result = resect(tx, array, angles, sigma=SIGMA, initial=initial)
        assert np.abs(result.probe - pose.translation).max() < 1e-9
        assert rotation_angle(result.rotation @ pose.rotation.T) < 1e-12
        assert result.initial_method == ("p3p" if initial == "p3p" else "linear")


def test_three_receivers_and_coplanar_arrays_use_the_ray_based_estimate(scene):
    tx, _, _ = scene
    rng = np.random.default_rng(12)
    coplanar = ReceiverArray(
        np.array([[0, 0, -900.0], [350, 0, -900], [-200, -280, -900], [190, 300, -900]])
    )
    triangle = ReceiverArray(np.array([[0, 0, -900.0], [350, 0, -700], [-200, -280, -500]]))
    for array in (coplanar, triangle):
        for _ in range(10):
            pose = random_pose_in_front(rng)
            result = resect(tx, array, simulate_angles(tx, array, pose, rng), sigma=SIGMA)
            assert result.initial_method == "p3p"
            if len(array) > 3:
                assert np.abs(result.probe - pose.translation).max() < 1e-7
            else:
                # Exactly determined: one of the P3P solutions; the residuals vanish.
                assert result.redundancy == 0
                assert np.nanmax(np.abs(result.residuals)) < 1e-12
                assert any("exactly determined" in n for n in result.notes) or np.allclose(
                    result.probe, pose.translation, atol=1e-7
                )


def test_receivers_missing_one_fan_still_contribute(scene):
    tx, array, poses = scene
    rng = np.random.default_rng(13)
    angles = simulate_angles(tx, array, poses[1], rng)
    angles[0, 1] = np.nan  # P0 saw fan 1 only
    angles[4] = np.nan  # P4 saw nothing
    result = resect(tx, array, angles, sigma=SIGMA)
    assert np.abs(result.probe - poses[1].translation).max() < 1e-9
    assert result.redundancy == 9 - 6
    assert result.used.tolist() == [True, True, True, True, False, True]
    assert np.isnan(result.residuals[0, 1])
    assert np.isnan(result.residuals[4]).all()


# ---------------------------------------------------------------- statistics
def cramer_rao_probe(tx, array, pose, sigma):
    """Probe block of the CRB from the Jacobian of the angles at the true pose."""
    angles = tx.predict_angles(pose.apply(array.positions))
    _, J, _ = linearize_poses(
        tx,
        array.positions,
        angles,
        np.full(angles.shape, 1 / sigma),
        pose.rotation,
        pose.translation,
    )
    J = J.reshape(-1, 6)
    return np.linalg.inv(J.T @ J)[3:, 3:]


@pytest.mark.slow
@pytest.mark.parametrize("posture", [0, 3])
def test_probe_error_reaches_the_cramer_rao_bound(scene, posture):
    tx, array, poses = scene
    pose = poses[posture]
    crb = cramer_rao_probe(tx, array, pose, SIGMA)
    rng = np.random.default_rng(100 + posture)
    trials = 2000
    errors = np.empty((trials, 3))
    nees = np.empty(trials)
    reported = np.zeros((3, 3))
    paper_errors = np.empty((trials, 3))
    for i in range(trials):
        angles = simulate_angles(tx, array, pose, rng, sigma=SIGMA)
        result = resect(tx, array, angles, sigma=SIGMA)
        errors[i] = result.probe - pose.translation
        reported += result.probe_covariance / trials
        apriori = result.covariance_apriori[3:, 3:]
        nees[i] = errors[i] @ np.linalg.solve(apriori, errors[i])
        paper = resect(tx, array, angles, sigma=SIGMA, method="paper")
        paper_errors[i] = paper.probe - pose.translation
    rms = np.sqrt(np.mean(np.sum(errors**2, axis=1)))
    bound = np.sqrt(np.trace(crb))
    assert rms == pytest.approx(bound, rel=0.10)
    # The reported covariance (a-posteriori, averaged) matches the empirical scatter...
    empirical = np.cov(errors.T)
    assert np.trace(reported) == pytest.approx(np.trace(empirical), rel=0.10)
    np.testing.assert_allclose(np.sqrt(np.diag(reported)), np.sqrt(np.diag(empirical)), rtol=0.1)
    # ... and the a-priori one is consistent trial by trial: NEES ~ χ²(3), mean 3.
    assert np.mean(nees) == pytest.approx(3.0, rel=0.1)
    # 000's unweighted point-to-plane formulation is less efficient on the same data.
    paper_rms = np.sqrt(np.mean(np.sum(paper_errors**2, axis=1)))
    assert paper_rms > rms


def test_paper_formulation_is_close_but_not_orthonormal(scene):
    tx, array, poses = scene
    rng = np.random.default_rng(14)
    angles = simulate_angles(tx, array, poses[2], rng, sigma=SIGMA)
    so3 = resect(tx, array, angles, sigma=SIGMA)
    paper = resect(tx, array, angles, sigma=SIGMA, method="paper", penalty=1e4)
    assert so3.orthonormality_error < 1e-12
    assert paper.orthonormality_error > 1e-9
    assert np.linalg.norm(paper.probe - so3.probe) < 5 * np.sqrt(np.trace(so3.probe_covariance))
    assert paper.method == "paper"
    assert so3.method == "so3"
    # Noise-free data: both formulations land on the truth.
    exact = simulate_angles(tx, array, poses[2], rng)
    paper_exact = resect(tx, array, exact, sigma=SIGMA, method="paper")
    assert np.abs(paper_exact.probe - poses[2].translation).max() < 1e-6


def test_gross_error_is_flagged_and_can_be_rejected(scene):
    tx, array, poses = scene
    rng = np.random.default_rng(15)
    extended = ReceiverArray(
        np.vstack([array.positions, [[150, 200, -600], [-250, 120, -300]]]),
        (*array.names, "P6", "P7"),
    )
    angles = simulate_angles(tx, extended, poses[0], rng, sigma=SIGMA)
    angles[6, 0] += 40 * SIGMA  # a reflection on P6's first fan
    flagged = resect(tx, extended, angles, sigma=SIGMA)
    assert flagged.gross_errors.tolist() == [False] * 6 + [True, False]
    # One 40σ error raises the w of receivers that share the pose with it, too.
    assert (np.abs(flagged.normalized_residuals) > flagged.critical_value).sum() > 1
    cleaned = resect(tx, extended, angles, sigma=SIGMA, reject_gross_errors=True)
    assert not cleaned.gross_errors.any()
    assert any("P6" in note for note in cleaned.notes)
    assert np.linalg.norm(cleaned.probe - poses[0].translation) < np.linalg.norm(
        flagged.probe - poses[0].translation
    )


def test_diagnostics_are_reported(scene):
    tx, array, poses = scene
    rng = np.random.default_rng(16)
    result = resect(tx, array, simulate_angles(tx, array, poses[0], rng, sigma=SIGMA), sigma=SIGMA)
    assert result.residuals.shape == result.residuals_mm.shape == (6, 2)
    assert result.redundancy == 6
    assert 0 < result.variance_factor < 5
    assert result.iterations >= 1
    assert np.isfinite(result.condition_number)
    assert result.condition_number > 1
    assert result.critical_value == pytest.approx(3.2905, abs=1e-3)
    assert result.covariance.shape == (6, 6)
    np.testing.assert_allclose(result.covariance, result.covariance.T)
    assert np.all(np.linalg.eigvalsh(result.covariance) > 0)
    # Millimetre residuals are the angle residuals times the lever arm g = 1/|∂θ/∂P|.
    _, dtheta = tx.angle_jacobian(result.receivers_tx(array))
    lever = 1 / np.linalg.norm(dtheta, axis=2)
    np.testing.assert_allclose(
        np.abs(result.residuals_mm), np.abs(result.residuals) * lever, rtol=1e-4, atol=1e-9
    )


# ---------------------------------------------------------------- the solver's parts
def test_linearized_poses_match_finite_differences_and_mark_unusable_angles(scene):
    tx, array, poses = scene
    rng = np.random.default_rng(21)
    x = array.positions
    angles = simulate_angles(tx, array, poses[1], rng, sigma=SIGMA)
    angles[2, 1] = np.nan
    inv_sigma = np.full(angles.shape, 1 / SIGMA)
    R, T = poses[1].rotation, poses[1].translation
    r, J, unusable = linearize_poses(tx, x, angles, inv_sigma, R, T)
    assert unusable.tolist() == [[False, False]] * 2 + [[False, True]] + [[False, False]] * 3
    assert r[2, 1] == 0.0
    assert np.all(J[2, 1] == 0.0)
    # Left perturbations of R and shifts of T, by central differences.
    h = 1e-7
    for k in range(6):
        step = np.zeros(6)
        step[k] = h
        plus = linearize_poses(tx, x, angles, inv_sigma, rodrigues(step[:3]) @ R, T + step[3:])[0]
        minus = linearize_poses(tx, x, angles, inv_sigma, rodrigues(-step[:3]) @ R, T - step[3:])
        numeric = (plus - minus[0]) / (2 * h)
        np.testing.assert_allclose(J[..., k], numeric, rtol=1e-5, atol=1e-3)
    # Many poses at once give the same as one at a time.
    Rs = np.stack([p.rotation for p in poses])
    Ts = np.stack([p.translation for p in poses])
    batch = linearize_poses(tx, x, np.stack([angles] * 4), inv_sigma, Rs, Ts)
    for e, pose in enumerate(poses):
        single = linearize_poses(tx, x, angles, inv_sigma, pose.rotation, pose.translation)
        for got, want in zip(batch, single, strict=True):
            np.testing.assert_array_equal(got[e], want)


def test_covariance_condition_and_leverages_from_the_svd_agree_with_the_normal_matrix():
    rng = np.random.default_rng(22)
    J = rng.normal(size=(12, 6)) * [1e4, 2e4, 5e3, 1.0, 3.0, 0.5]  # rad and mm columns
    inverse, condition, leverages = _normal_matrix_svd(J)
    np.testing.assert_allclose(inverse, np.linalg.inv(J.T @ J), rtol=1e-10)
    scale = 1 / np.linalg.norm(J, axis=0)
    eig = np.linalg.eigvalsh((J.T @ J) * np.outer(scale, scale))
    assert condition == pytest.approx(np.sqrt(eig[-1] / eig[0]), rel=1e-8)
    # diag(J (JᵀJ)⁻¹ Jᵀ): the hat matrix's diagonal, which sums to the number of unknowns.
    np.testing.assert_allclose(leverages, np.diag(J @ np.linalg.inv(J.T @ J) @ J.T), rtol=1e-9)
    assert leverages.sum() == pytest.approx(6.0, rel=1e-12)
    J[:, 4] = 2 * J[:, 1]  # a translation the data cannot tell from a rotation
    assert _normal_matrix_svd(J) == (None, float("inf"), None)
    J[:, 4] = 0.0
    assert _normal_matrix_svd(J) == (None, float("inf"), None)


def test_start_fitted_to_the_measured_planes_is_close_to_maximum_likelihood(scene):
    tx, array, poses = scene
    rng = np.random.default_rng(23)
    x = array.positions
    sig = np.full((len(array), 2), SIGMA)
    for pose in poses:
        angles = simulate_angles(tx, array, pose, rng, sigma=SIGMA)
        observed = np.isfinite(angles)
        planes = _MeasuredPlanes(tx, x, angles, observed)
        R0, T0 = _linear_initial(planes, np.ones(len(planes.rows), dtype=bool))
        R1, T1 = _fit_planes_on_so3(planes, sig.ravel(), R0, T0)
        result = resect(tx, array, angles, sigma=SIGMA)
        std = np.sqrt(np.diag(result.covariance_apriori))
        before = np.concatenate([rotation_vector(R0 @ result.rotation.T), T0 - result.probe])
        after = np.concatenate([rotation_vector(R1 @ result.rotation.T), T1 - result.probe])
        # 000's estimate is off by about σ; on the planes it comes to a few hundredths of σ,
        # and Levenberg–Marquardt only confirms it with one step.
        assert np.abs(before / std).max() > 0.3
        assert np.abs(after / std).max() < 0.05
        assert result.iterations == 1
    # A start that fits the planes worse is never returned.
    R_bad, T_bad = R1, T1 + np.array([0.0, 0.0, 5000.0])
    R2, T2 = _fit_planes_on_so3(planes, sig.ravel(), R_bad, T_bad)
    assert np.sum(planes.distances(R2, T2) ** 2) <= np.sum(planes.distances(R_bad, T_bad) ** 2)


def test_refinement_takes_the_steps_of_least_squares(scene):
    """resect's refinement calls MINPACK's lmder through leastsq; least_squares(method="lm")
    runs the same lmder with the same functions, tolerances and scaling, so both must take the
    same steps to the same floating-point solution, and fail alike."""
    tx, array, poses = scene
    rng = np.random.default_rng(29)
    x = array.positions
    for pose in [*poses, *(random_pose_in_front(rng) for _ in range(6))]:
        for noise in (1e-6, SIGMA, 3e-4):
            angles = simulate_angles(tx, array, pose, rng, sigma=noise)
            sig = np.full(angles.shape, noise)
            planes = _MeasuredPlanes(tx, x, angles, np.isfinite(angles))
            linear = _linear_initial(planes)
            fitted = _fit_planes_on_so3(planes, sig.ravel(), *linear)
            # A receiver that lost one fan, from a start near the pose.
            partial = angles.copy()
            partial[rng.integers(len(array)), rng.integers(2)] = np.nan
            near = (perturb_rotation(pose.rotation, 0.01, rng), pose.translation + 20.0)
            for theta, (R0, T0) in ((angles, linear), (angles, fitted), (partial, near)):
                rows = _MeasuredPlanes(tx, x, theta, np.isfinite(theta))
                R_a, T_a, iterations_a, solution_a = _refine_so3(tx, rows, theta, sig, R0, T0)
                R_b, T_b, iterations_b, solution_b = _refine_so3(
                    tx, rows, theta, sig, R0, T0, solver="least_squares"
                )
                np.testing.assert_array_equal(R_a, R_b)
                np.testing.assert_array_equal(T_a, T_b)
                np.testing.assert_array_equal(solution_a.jacobian, solution_b.jacobian)
                assert iterations_a == iterations_b >= 1
    # Out of evaluations: both report it, in the project's own error.
    for solver in ("minpack", "least_squares"):
        with pytest.raises(ConvergenceError, match="did not converge"):
            _refine_so3(tx, planes, angles, sig, *linear, solver=solver, max_evaluations=1)


def test_residuals_for_finite_differences_are_the_model_residuals(scene):
    tx, array, poses = scene
    rng = np.random.default_rng(24)
    angles = simulate_angles(tx, array, poses[0], rng, sigma=SIGMA)
    angles[3, 0] = np.nan
    observed = np.isfinite(angles)
    planes = _MeasuredPlanes(tx, array.positions, angles, observed)
    model = _AngleModel(tx, planes, angles, np.full(angles.shape, SIGMA), poses[0].rotation)
    for p in [np.concatenate([1e-3 * rng.normal(size=3), poses[0].translation]) for _ in range(5)]:
        np.testing.assert_array_equal(model.residuals_alone(p), model.evaluate(p).residuals)
    # A pose that puts receivers beyond the fans gets the same penalty in both.
    far_up = np.concatenate([np.zeros(3), poses[0].translation + np.array([0.0, 0.0, 2e4])])
    assert model.evaluate(far_up).unreachable.any()
    np.testing.assert_array_equal(model.residuals_alone(far_up), model.evaluate(far_up).residuals)


def test_the_models_chi2_of_a_pose_is_the_angle_chi2_every_start_is_ranked_by(scene):
    """The planar start is judged by the refinement's model (residuals_at), every other
    start by _angle_chi2: the same χ² over all observed angles, a single-fan receiver and an
    angle beyond its fan (the penalty) included."""
    from core.station.resection import _angle_chi2

    tx, array, poses = scene
    rng = np.random.default_rng(31)
    angles = simulate_angles(tx, array, poses[0], rng, sigma=SIGMA)
    angles[3, 0] = np.nan
    observed = np.isfinite(angles)
    sig = np.full(angles.shape, SIGMA)
    planes = _MeasuredPlanes(tx, array.positions, angles, observed)
    model = _AngleModel(tx, planes, angles, sig, poses[0].rotation)
    lifted = poses[0].translation + np.array([0.0, 0.0, 2e4])  # beyond the fans
    trials = [(poses[0].rotation, poses[0].translation), (poses[0].rotation, lifted)]
    trials += [(poses[1].rotation, poses[0].translation + rng.normal(0, 30, 3))]
    for R, T in trials:
        r = model.residuals_at(R, T)
        chi2 = _angle_chi2(tx, array.positions, angles, sig, observed, R, T)
        assert float(r @ r) == pytest.approx(chi2, rel=1e-9)
    assert (np.abs(model.residuals_at(*trials[1])) == 1e6).any()


# ---------------------------------------------------------------- batch
def test_batch_matches_single_solves_and_reports_scatter(scene):
    tx, array, poses = scene
    rng = np.random.default_rng(17)
    angles = simulate_angles(tx, array, poses[0], rng, sigma=SIGMA, epochs=400, dropout=0.02)
    batch = resect_batch(tx, array, angles, sigma=SIGMA)
    assert batch.converged.all()
    for e in (0, 57, 399):
        single = resect(tx, array, angles[e], sigma=SIGMA)
        np.testing.assert_allclose(batch.translations[e], single.probe, atol=1e-6)
        np.testing.assert_allclose(batch.rotations[e], single.rotation, atol=1e-10)
    empirical = np.std(batch.translations, axis=0)
    predicted = np.sqrt(np.mean(batch.covariances[:, 3:, 3:], axis=0).diagonal())
    np.testing.assert_allclose(empirical, predicted, rtol=0.15)


def test_batch_recovers_epochs_where_the_array_moved(scene):
    tx, array, poses = scene
    rng = np.random.default_rng(18)
    still = simulate_angles(tx, array, poses[0], rng, epochs=10)
    moved = simulate_angles(tx, array, poses[3], rng, epochs=2)
    batch = resect_batch(tx, array, np.concatenate([still, moved]), sigma=SIGMA)
    assert batch.converged.all()
    np.testing.assert_allclose(batch.translations[-1], poses[3].translation, atol=1e-6)


# ---------------------------------------------------------------- errors
def test_too_few_receivers(scene):
    tx, array, poses = scene
    angles = simulate_angles(tx, array, poses[0], np.random.default_rng(0))
    angles[:4, 0] = np.nan
    with pytest.raises(TooFewObservationsError, match="Only 2 receiver"):
        resect(tx, array, angles)


def test_collinear_visible_receivers(scene):
    tx, _, _ = scene
    array = ReceiverArray(np.array([[0, 0, -900.0], [0, 0, -600], [0, 0, -300], [300, 100, -500]]))
    rng = np.random.default_rng(1)
    angles = simulate_angles(tx, array, random_pose_in_front(rng), rng)
    angles[3] = np.nan
    with pytest.raises(GeometryError, match="one line"):
        resect(tx, array, angles)


def test_bad_angle_input(scene):
    tx, array, poses = scene
    angles = simulate_angles(tx, array, poses[0], np.random.default_rng(0))
    with pytest.raises(InputError, match=r"shape \(6, 2\)"):
        resect(tx, array, angles[:5])
    bad = angles.copy()
    bad[2, 1] = np.inf
    with pytest.raises(InputError, match="infinity"):
        resect(tx, array, bad)
    with pytest.raises(InputError, match="sigmas must be positive"):
        resect(tx, array, angles, sigma=0.0)
    with pytest.raises(InputError, match="Unknown resection method"):
        resect(tx, array, angles, method="dlt")
    with pytest.raises(InputError, match="Transmitter"):
        resect(array, tx, angles)


def test_heavy_noise_does_not_mirror_the_linear_estimate(scene):
    """000's equations are homogeneous: (R, T) and (−R, −T) fit them alike. The sign must
    put the receivers in front of the fans; judged by det R, it picked the mirror for about
    a quarter of the poses at 1 mrad and Levenberg–Marquardt then ran away from it."""
    tx, array, _ = scene
    rng = np.random.default_rng(31)
    mirrored = solved = 0
    for _ in range(200):
        pose = random_pose_in_front(rng)
        angles = simulate_angles(tx, array, pose, rng, sigma=1e-3)
        planes = _MeasuredPlanes(tx, array.positions, angles, np.isfinite(angles))
        start = _linear_initial(planes)
        if start is None:  # eq 18 too ill-conditioned at this noise: resect uses P3P
            continue
        solved += 1
        mirrored += start[1] @ pose.translation < 0
    assert solved >= 100
    assert mirrored <= 0.03 * solved


def test_noisy_captures_converge_with_a_covariance_that_fits(scene):
    """At 0.3 mrad per angle (30 times a good average) every pose still converges, and the
    reported covariance describes the error: E[dᵀ C⁻¹ d] = 3 for the probe."""
    tx, array, _ = scene
    rng = np.random.default_rng(32)
    sigma = 3e-4
    normalized = []
    for _ in range(150):
        pose = random_pose_in_front(rng)
        result = resect(tx, array, simulate_angles(tx, array, pose, rng, sigma=sigma), sigma=sigma)
        d = result.probe - pose.translation
        normalized.append(d @ np.linalg.solve(result.covariance_apriori[3:, 3:], d))
    assert 2.4 < np.mean(normalized) < 3.6


def test_non_convergence_raises(scene):
    tx, array, poses = scene
    rng = np.random.default_rng(2)
    # Noise of 1 mrad per angle leaves the initial estimate far enough from the optimum that
    # Levenberg–Marquardt needs several steps, so two evaluations cannot be enough.
    angles = simulate_angles(tx, array, poses[0], rng, sigma=1e-3)
    assert resect(tx, array, angles, sigma=1e-3).iterations > 2
    with pytest.raises(ConvergenceError, match="did not converge"):
        resect(tx, array, angles, sigma=1e-3, max_evaluations=2)


def test_inconsistent_angles_never_give_a_silent_answer():
    """Random angles: either a clear error or a result whose residual test fails."""
    tx = seed000_transmitter()
    array = seed000_array()
    rng = np.random.default_rng(3)
    answers, refusals = [], 0
    for _ in range(20):
        angles = rng.uniform(0, 2 * np.pi, size=(6, 2))
        try:
            answers.append(resect(tx, array, angles, sigma=SIGMA))
        except (GeometryError, ConvergenceError):
            refusals += 1
    # Some answers must come back: a test that passes because every trial raised checks
    # nothing (issue 16). Each answer must say that it fails its own test.
    assert answers
    assert refusals + len(answers) == 20
    for result in answers:
        assert not result.global_test_passed
        assert result.variance_factor > 100 or result.gross_errors.any()


def test_rotations_are_orthonormal_for_arbitrary_poses():
    tx = Transmitter.from_inclinations(45 * DEG, -45 * DEG, -90 * DEG, 0.1)
    array = seed000_array()
    rng = np.random.default_rng(4)
    for _ in range(30):
        R = random_rotation(rng)
        pose = Pose(R, random_pose_in_front(rng, distance=rng.uniform(3000, 15000)).translation)
        angles = simulate_angles(tx, array, pose, rng, sigma=SIGMA, unreachable="nan")
        if np.isfinite(angles).all(axis=1).sum() < 3:
            continue
        result = resect(tx, array, angles, sigma=SIGMA)
        np.testing.assert_allclose(result.rotation.T @ result.rotation, np.eye(3), atol=1e-12)
        assert np.linalg.det(result.rotation) == pytest.approx(1.0, abs=1e-12)


# ---------------------------------------------------------------- global test, hard cases
def _hard_pose(rng, distance, elevation_deg):
    azimuth = rng.uniform(-np.pi, np.pi)
    elevation = np.radians(rng.uniform(*elevation_deg))
    c = np.cos(elevation)
    direction = np.array([c * np.cos(azimuth), c * np.sin(azimuth), np.sin(elevation)])
    return Pose(random_rotation(rng), distance * direction)


def _assert_right(result, pose):
    probe_sigma = np.sqrt(np.trace(result.covariance_apriori[3:, 3:]))
    assert np.linalg.norm(result.probe - pose.translation) < 10 * probe_sigma


def test_every_result_carries_a_global_test_and_true_notes(scene):
    tx, array, poses = scene
    rng = np.random.default_rng(40)
    angles = simulate_angles(tx, array, poses[0], rng, sigma=SIGMA)
    result = resect(tx, array, angles, sigma=SIGMA)
    assert 0.0 < result.global_test_p <= 1.0
    assert result.global_test_passed
    assert np.isclose(result.alpha, 0.001)
    assert np.isclose(result.chi2, result.variance_factor * result.redundancy)
    assert not any("exactly determined" in n for n in result.notes)
    # Ten times the noise the sigma admits: the test fails and the notes say what to do.
    loud = resect(tx, array, angles, sigma=SIGMA / 10)
    assert loud.global_test_p < loud.alpha
    assert not loud.global_test_passed
    assert any("fails its global test" in n and "Capture" in n for n in loud.notes)
    # Exactly determined: nothing tests it, and it does not pass.
    triangle = ReceiverArray(np.array([[0, 0, -900.0], [350, 0, -700], [-200, -280, -500]]))
    pose = random_pose_in_front(rng)
    exact = resect(tx, triangle, simulate_angles(tx, triangle, pose, rng), sigma=SIGMA)
    assert exact.redundancy == 0
    assert np.isnan(exact.global_test_p)
    assert not exact.global_test_passed
    assert any("exactly determined" in n for n in exact.notes)


def test_single_fan_receivers_are_not_called_exactly_determined(scene):
    """Three receivers with both fans and three with one: three redundant angles."""
    tx, array, poses = scene
    rng = np.random.default_rng(41)
    angles = simulate_angles(tx, array, poses[0], rng, sigma=SIGMA)
    angles[3:, 0] = np.nan
    result = resect(tx, array, angles, sigma=SIGMA)
    assert result.redundancy == 3
    assert not any("exactly determined" in n for n in result.notes)
    _assert_right(result, poses[0])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1))
def test_beyond_fan_1s_limit_the_pose_is_right_or_refused(seed):
    """Top receivers above fan 1's elevation limit see fan 2 only. Ranked on the receivers
    with both fans, a wrong P3P root won 5 % of the time on main; over all angles it
    cannot."""
    tx, array = seed000_transmitter(), seed000_array()
    rng = np.random.default_rng(seed)
    while True:
        pose = _hard_pose(rng, rng.uniform(1.5e3, 4e3), (15.0, 35.0))
        true = tx.predict_angles(pose.apply(array.positions), unreachable="nan")
        full = np.isfinite(true).all(axis=1)
        if full.sum() >= 3 and (np.isfinite(true).any(axis=1) & ~full).any():
            break
    angles = true + rng.normal(scale=SIGMA, size=true.shape)
    result = resect(tx, array, np.mod(angles, 2 * np.pi), sigma=SIGMA)
    if result.global_test_passed:
        _assert_right(result, pose)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1))
def test_far_arrays_are_right_or_refused(seed):
    tx, array = seed000_transmitter(), seed000_array()
    rng = np.random.default_rng(seed)
    while True:
        pose = _hard_pose(rng, rng.uniform(28e3, 32e3), (-10.0, 10.0))
        true = tx.predict_angles(pose.apply(array.positions), unreachable="nan")
        if np.isfinite(true).all():
            break
    angles = np.mod(true + rng.normal(scale=SIGMA, size=true.shape), 2 * np.pi)
    try:
        result = resect(tx, array, angles, sigma=SIGMA)
    except ConvergenceError:
        return  # a refusal is allowed; a wrong pose that passes is not
    if result.global_test_passed:
        _assert_right(result, pose)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), size=st.sampled_from([1e-3, 2e-3, 0.05]))
def test_one_gross_angle_is_flagged_and_its_receiver_alone_rejected(seed, size):
    tx, array = seed000_transmitter(), seed000_array()
    rng = np.random.default_rng(seed)
    pose = _hard_pose(rng, rng.uniform(8e3, 12e3), (-15.0, 15.0))
    while not np.isfinite(tx.predict_angles(pose.apply(array.positions), unreachable="nan")).all():
        pose = _hard_pose(rng, rng.uniform(8e3, 12e3), (-15.0, 15.0))
    angles = simulate_angles(tx, array, pose, rng, sigma=SIGMA)
    k, j = int(rng.integers(6)), int(rng.integers(2))
    angles[k, j] = np.mod(angles[k, j] + size, 2 * np.pi)
    flagged = resect(tx, array, angles, sigma=SIGMA)
    assert not flagged.global_test_passed
    cleaned = resect(tx, array, angles, sigma=SIGMA, reject_gross_errors=True)
    assert cleaned.rejected_receivers in ((k,), ())
    if cleaned.rejected_receivers:
        assert cleaned.global_test_passed
        _assert_right(cleaned, pose)
        assert any(array.names[k] in n and "rejected" in n for n in cleaned.notes)


def test_a_false_minimum_of_the_first_start_is_left_for_the_lowest_chi2(scene, monkeypatch):
    """If the first start leads astray, the other starts are refined and the lowest χ² wins."""
    from core.station import resection as rs

    tx, array, poses = scene
    rng = np.random.default_rng(42)
    angles = simulate_angles(tx, array, poses[0], rng, sigma=SIGMA)
    wrong = rs._Start(rodrigues(np.array([0.0, 0.0, 0.4])), poses[0].translation * 1.4, "linear")
    monkeypatch.setattr(rs, "_first_start", lambda *args: wrong)
    result = resect(tx, array, angles, sigma=SIGMA)
    assert result.starts_tried > 1
    assert result.global_test_passed
    _assert_right(result, poses[0])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"alpha": float("nan")}, "alpha"),
        ({"alpha": 0.7}, "alpha"),
        ({"method": "paper", "penalty": float("nan")}, "penalty"),
        ({"method": "paper", "penalty": -1.0}, "penalty"),
        ({"initial": "guess"}, "initial"),
        ({"max_evaluations": 0}, "max_evaluations"),
    ],
)
def test_bad_options_are_named(scene, kwargs, match):
    tx, array, poses = scene
    angles = simulate_angles(tx, array, poses[0], np.random.default_rng(1), sigma=SIGMA)
    with pytest.raises(InputError, match=match):
        resect(tx, array, angles, sigma=SIGMA, **kwargs)


def test_identical_or_boolean_angles_get_a_clear_error(scene):
    tx, array, _ = scene
    with pytest.raises(InputError, match="angles"):
        resect(tx, array, np.ones((6, 2), dtype=bool))
    with pytest.raises((GeometryError, ConvergenceError)) as info:
        resect(tx, array, np.full((6, 2), 1.0))
    assert "different signs" not in str(info.value)
