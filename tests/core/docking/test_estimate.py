"""Helmert estimation: exactness, independent references, statistics, variants, errors."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import optimize

from core.docking.estimate import Helmert, estimate, rotation_from_angles
from core.errors import (
    GeometryError,
    InputError,
    TooFewObservationsError,
)
from core.geometry.rotations import fit_similarity, rodrigues
from core.scenes.seed000 import SEED000_TABLE6_RTS, seed000_site_from_tx

# 000 Table 5 (angles in rad, translations in mm, K the scale factor).
TABLE5 = seed000_site_from_tx()


def site_points(rng, n, spread=12000.0):
    """Transmitter-frame points around a transmitter, as a docking survey would have."""
    x = rng.uniform(-spread, spread, (n, 3))
    x[:, 2] = rng.uniform(-1500.0, 2500.0, n)
    return x


def rotation_difference(Ra, Rb):
    D = Ra @ Rb.T
    return np.linalg.norm([D[2, 1] - D[1, 2], D[0, 2] - D[2, 0], D[1, 0] - D[0, 1]]) / 2


# ---------------------------------------------------------------- exactness
@pytest.mark.parametrize("n", [3, 4, 14])
def test_noise_free_table5_transform_is_recovered_from_three_or_more_points(n):
    rng = np.random.default_rng(n)
    x = site_points(rng, n)
    result = estimate(x, TABLE5.apply(x), scale=True)
    assert isinstance(result, Helmert)
    assert rotation_difference(result.rotation, TABLE5.rotation) < 1e-13
    assert np.abs(result.translation - TABLE5.translation).max() < 1e-8
    assert abs(result.scale - TABLE5.scale) < 1e-14
    assert np.allclose(result.angles(), [-0.0240148, -0.028201, 0.889006], atol=1e-13, rtol=0)
    assert np.abs(result.inverse().apply(TABLE5.apply(x)) - x).max() < 1e-8
    assert result.redundancy == 3 * n - 7


def test_large_rotations_of_any_size_are_recovered():
    rng = np.random.default_rng(2)
    for _ in range(30):
        angles = rng.uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi])
        h = Helmert.from_parameters(
            rng.normal(scale=1e5, size=3),
            angles,
            rng.normal(scale=50),
            convention="position_vector",
        )
        x = site_points(rng, 5)
        result = estimate(x, h.apply(x))
        assert rotation_difference(result.rotation, h.rotation) < 1e-12


def test_geocentric_magnitudes_stay_exact():
    """Points 6400 km from the origin (EPSG-style datum shifts) lose no precision."""
    rng = np.random.default_rng(4)
    h = Helmert.from_parameters(
        [-81070.3, -89360.3, -115752.6],
        np.array([-0.48488, -0.02436, -0.41321]) * np.pi / 648000,
        -0.540645,
        convention="coordinate_frame",
    )
    x = rng.normal(scale=1e6, size=(20, 3)) + np.array([3.49e9, 1.06e9, 5.21e9])
    result = estimate(x, h.apply(x))
    assert np.abs(result.apply(x) - h.apply(x)).max() < 1e-5
    assert np.allclose(
        result.parameters("coordinate_frame").values,
        h.parameters("coordinate_frame").values,
        rtol=0,
        atol=[1e-3] * 3 + [1e-13] * 3 + [1e-6],
    )


def test_unweighted_solution_is_the_closed_form_umeyama_fit():
    """With equal isotropic weights and exact source points, the least-squares similarity IS
    Umeyama's closed form: an independent reference for the iterative solution."""
    rng = np.random.default_rng(5)
    x = site_points(rng, 12)
    y = TABLE5.apply(x) + rng.normal(scale=3.0, size=x.shape)
    for with_scale in (True, False):
        R, t, s = fit_similarity(x, y, with_scale=with_scale)
        result = estimate(x, y, scale=with_scale, leave_one_out=False)
        assert rotation_difference(result.rotation, R) < 1e-12
        assert np.abs(result.translation - t).max() < 1e-7
        assert abs(result.scale - s) < 1e-13


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_estimation_is_equivariant_and_swapping_sides_inverts(seed):
    rng = np.random.default_rng(seed)
    x = site_points(rng, 6)
    y = TABLE5.apply(x) + rng.normal(scale=1.0, size=x.shape)
    forward = estimate(x, y, leave_one_out=False)
    backward = estimate(y, x, leave_one_out=False)
    # Swapping sides is not exactly the inverse for a least-squares fit with errors on one
    # side; with isotropic errors and a scale near 1, it is to far below the noise.
    assert np.abs(backward.apply(y) - forward.inverse().apply(y)).max() < 0.05
    # Moving the source frame by a known transform moves the solution by the same.
    g = Helmert.from_parameters(
        rng.normal(scale=1e4, size=3), rng.uniform(-3, 3, 3), 0.0, convention="position_vector"
    )
    moved = estimate(g.apply(x), y, leave_one_out=False)
    assert np.abs(moved.apply(g.apply(x)) - forward.apply(x)).max() < 1e-6


# ---------------------------------------------------------------- covariance references
def test_parameter_covariance_is_the_inverse_fisher_information_of_the_seven_parameters():
    """Independent of the code's analytic Jacobians: differentiate Helmert.from_parameters
    numerically in (tX, tY, tZ, rX, rY, rZ, dS) and invert JᵀPJ."""
    rng = np.random.default_rng(6)
    x = site_points(rng, 8)
    sigma_t = rng.uniform(0.5, 2.0, (8, 3))
    y = TABLE5.apply(x) + rng.normal(size=x.shape) * sigma_t
    result = estimate(x, y, target_covariance=sigma_t, scale_by_variance_factor=False)
    for convention in ("position_vector", "coordinate_frame"):
        p = result.parameters(convention)
        steps = np.array([1e-3] * 3 + [1e-9] * 3 + [1e-4])
        J = np.empty((24, 7))
        for k in range(7):
            hi, lo = p.values.copy(), p.values.copy()
            hi[k] += steps[k]
            lo[k] -= steps[k]
            f = [
                Helmert.from_parameters(v[:3], v[3:6], v[6], convention=convention).apply(x)
                for v in (hi, lo)
            ]
            J[:, k] = ((f[0] - f[1]) / (2 * steps[k])).ravel()
        P = np.diag(1.0 / sigma_t.ravel() ** 2)
        fisher_inverse = np.linalg.inv(J.T @ P @ J)
        s = np.sqrt(np.diag(fisher_inverse))
        assert np.abs((p.covariance - fisher_inverse) / np.outer(s, s)).max() < 1e-5
        assert np.allclose(p.std, s, rtol=1e-5)


def test_covariances_of_both_sides_match_a_rigorous_gauss_helmert_adjustment():
    """Reference: least squares over the parameters AND the adjusted source points (the
    Gauss–Helmert model written out), solved by scipy directly."""
    rng = np.random.default_rng(7)
    n = 7
    x_true = site_points(rng, n)
    # Elongated source covariances, as resection gives (worse along the line of sight).
    cov_s = np.empty((n, 3, 3))
    for i in range(n):
        u = x_true[i] / np.linalg.norm(x_true[i])
        cov_s[i] = 0.2**2 * np.eye(3) + (3.0**2 - 0.2**2) * np.outer(u, u)
    cov_t = np.broadcast_to(np.diag([1.0, 1.0, 2.0]) ** 2, (n, 3, 3)).copy()
    x = x_true + np.array([rng.multivariate_normal(np.zeros(3), c) for c in cov_s])
    y = TABLE5.apply(x_true) + np.array([rng.multivariate_normal(np.zeros(3), c) for c in cov_t])
    result = estimate(
        x, y, source_covariance=cov_s, target_covariance=cov_t, scale_by_variance_factor=False
    )

    Ls = np.linalg.inv(np.linalg.cholesky(cov_s))
    Lt = np.linalg.inv(np.linalg.cholesky(cov_t))
    R0 = result.rotation

    def residuals(p):
        R = rodrigues(p[:3]) @ R0
        xh = p[7:].reshape(n, 3)
        r_s = np.einsum("nij,nj->ni", Ls, x - xh)
        r_t = np.einsum("nij,nj->ni", Lt, y - p[3:6] - p[6] * xh @ R.T)
        return np.concatenate([r_s.ravel(), r_t.ravel()])

    p0 = np.concatenate([np.zeros(3), result.translation, [result.scale], x.ravel()])
    sol = optimize.least_squares(residuals, p0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    R_ref = rodrigues(sol.x[:3]) @ R0
    reference = Helmert(R_ref, sol.x[3:6], sol.x[6])
    sigma_points = np.sqrt(np.trace(result.apply_with_covariance(x)[1], axis1=1, axis2=2))
    moved = np.linalg.norm(reference.apply(x) - result.apply(x), axis=1)
    assert np.all(moved < 1e-3 * sigma_points)  # a thousandth of its own uncertainty
    assert np.isclose(2 * sol.cost, result.chi2, rtol=1e-6)
    J = sol.jac
    cov_ref = np.linalg.inv(J.T @ J)[:7, :7]
    s = np.sqrt(np.diag(result.covariance))
    assert np.abs((cov_ref - result.covariance) / np.outer(s, s)).max() < 0.01


@pytest.mark.slow
def test_covariance_and_variance_factor_match_monte_carlo():
    rng = np.random.default_rng(8)
    x = site_points(rng, 6)
    sigma = np.array([1.0, 1.0, 2.0])
    trials = 1500
    values = np.empty((trials, 7))
    factors = np.empty(trials)
    w = []
    for k in range(trials):
        y = TABLE5.apply(x) + rng.normal(size=x.shape) * sigma
        r = estimate(x, y, target_covariance=np.broadcast_to(sigma, (6, 3)), leave_one_out=False)
        values[k] = r.parameters().values
        factors[k] = r.variance_factor
        w.append(r.points.w.ravel())
    predicted = r.parameters().covariance / r.variance_factor  # a-priori
    predicted = (
        estimate(
            x,
            TABLE5.apply(x),
            target_covariance=np.broadcast_to(sigma, (6, 3)),
            scale_by_variance_factor=False,
        )
        .parameters()
        .covariance
    )
    empirical = np.cov(values.T)
    s = np.sqrt(np.diag(predicted))
    assert np.abs(empirical / np.outer(s, s) - predicted / np.outer(s, s)).max() < 0.08
    assert abs(factors.mean() - 1.0) < 0.05  # E[σ̂0²] = 1
    w = np.concatenate(w)
    assert abs(w.mean()) < 0.03
    assert abs(w.std() - 1.0) < 0.03  # Baarda's w is standard normal without gross errors


@pytest.mark.slow
def test_check_point_discrepancies_are_standardized_by_their_predicted_uncertainty():
    rng = np.random.default_rng(9)
    x = site_points(rng, 10)
    use = ["docking"] * 4 + ["check"] * 6
    z, w = [], []
    for _ in range(800):
        y = TABLE5.apply(x) + rng.normal(size=x.shape)
        r = estimate(
            x,
            y,
            use=use,
            target_covariance=1.0,
            scale_by_variance_factor=False,
            leave_one_out=False,
        )
        z.append((r.check.differences / r.check.expected_std).ravel())
        w.append(r.points.w[4:].ravel())
    w = np.concatenate(w)
    assert abs(w.std() - 1.0) < 0.04  # the check points' w-tests are standard normal too
    z = np.concatenate(z)
    assert abs(z.std() - 1.0) < 0.04


# ---------------------------------------------------------------- outliers
def test_w_test_matches_the_textbook_formula_and_names_the_suspect():
    rng = np.random.default_rng(10)
    n = 8
    x = site_points(rng, n)
    sigma = rng.uniform(0.5, 2.0, (n, 3))
    y = TABLE5.apply(x) + rng.normal(size=x.shape) * sigma
    y[3, 1] += 25.0
    result = estimate(x, y, target_covariance=sigma)
    assert result.suspect == "4"
    # Textbook: A the design matrix in (ε, t, s), P = C⁻¹, Qvv = C − A N⁻¹ Aᵀ,
    # w = (Pv)_k / √(P Qvv P)_kk.
    R, s = result.rotation, result.scale
    Rx = x @ R.T
    A = np.zeros((3 * n, 7))
    for i in range(n):
        A[3 * i : 3 * i + 3, 0:3] = -s * np.array(
            [[0, -Rx[i, 2], Rx[i, 1]], [Rx[i, 2], 0, -Rx[i, 0]], [-Rx[i, 1], Rx[i, 0], 0]]
        )
        A[3 * i : 3 * i + 3, 3:6] = np.eye(3)
        A[3 * i : 3 * i + 3, 6] = Rx[i]
    C = np.diag(sigma.ravel() ** 2)
    P = np.linalg.inv(C)
    Qvv = C - A @ np.linalg.inv(A.T @ P @ A) @ A.T
    v = (y - result.apply(x)).ravel()
    w = (P @ v) / np.sqrt(np.diag(P @ Qvv @ P))
    assert np.allclose(result.points.w.ravel(), w, rtol=1e-9, atol=1e-9)
    assert np.allclose(result.points.redundancy, np.diag(Qvv @ P).reshape(n, 3).sum(axis=1))
    assert np.allclose(result.points.mdb.ravel(), 4.1317 / np.sqrt(np.diag(P @ Qvv @ P)), rtol=1e-3)
    assert np.allclose(result.covariance_apriori, np.linalg.inv(A.T @ P @ A), rtol=1e-9, atol=1e-18)
    assert result.points.w_max[3] > result.critical_value > 3.29
    assert any("Point 4 fails the w-test" in note for note in result.notes)


def test_robust_igg_estimation_ignores_a_gross_error():
    rng = np.random.default_rng(11)
    x = site_points(rng, 10)
    y = TABLE5.apply(x) + rng.normal(size=x.shape)
    y[6] += [40.0, -30.0, 10.0]
    robust = estimate(x, y, robust=True)
    assert robust.points.weights[6] == 0.0
    assert np.all(robust.points.weights[np.arange(10) != 6] > 0.5)
    without = estimate(x, y, use=["off" if k == 6 else "docking" for k in range(10)])
    assert np.abs(robust.apply(x) - without.apply(x)).max() < 0.2
    plain = estimate(x, y)
    assert np.abs(plain.apply(x) - without.apply(x)).max() > 2.0
    assert any("rejected: 7" in note for note in robust.notes)
    # The rejected point is still shown with its standardized discrepancy.
    assert robust.points.w_max[6] > 10


def test_robust_estimation_rejects_two_gross_errors_among_twelve():
    rng = np.random.default_rng(25)
    x = site_points(rng, 12)
    y = TABLE5.apply(x) + rng.normal(size=x.shape)
    y[2] += [0.0, 0.0, 25.0]
    y[9] += [-18.0, 12.0, 0.0]
    robust = estimate(x, y, robust=True)
    assert set(np.flatnonzero(robust.points.weights == 0)) == {2, 9}
    clean = estimate(x, y, use={"3": "off", "10": "off"})
    assert np.abs(robust.apply(x) - clean.apply(x)).max() < 0.3


def test_igg_down_weights_moderate_residuals_without_rejecting_them():
    rng = np.random.default_rng(12)
    x = site_points(rng, 12)
    y = TABLE5.apply(x) + rng.normal(size=x.shape) * 0.1
    y[2, 0] += 0.25  # ≈ 2.5 σ: between IGG's c = 1.5 and b = 3
    result = estimate(x, y, robust="igg", target_covariance=0.1)
    assert 0.0 < result.points.weights[2] < 1.0


def test_leave_one_out_equals_re_solving_without_the_point():
    rng = np.random.default_rng(13)
    x = site_points(rng, 6)
    y = TABLE5.apply(x) + rng.normal(size=x.shape)
    result = estimate(x, y)
    loo = result.leave_one_out
    assert loo.ids == tuple("123456")
    for k in range(6):
        reduced = estimate(x, y, use=["off" if i == k else "docking" for i in range(6)])
        assert np.allclose(
            loo.delta_translation[k], reduced.translation - result.translation, atol=1e-7
        )
        assert np.isclose(loo.delta_scale_ppm[k], (reduced.scale - result.scale) * 1e6, atol=1e-6)
        shift = np.linalg.norm(reduced.apply(x) - result.apply(x), axis=1).max()
        assert np.isclose(loo.max_shift[k], shift, atol=1e-7)
        assert np.allclose(loo.prediction[k], y[k] - reduced.apply(x[k]), atol=1e-7)
    assert loo.most_influential == result.leave_one_out.ids[int(np.argmax(loo.max_shift))]
    three = estimate(x[:3], y[:3])
    assert three.leave_one_out.undetermined == ("1", "2", "3")


# ---------------------------------------------------------------- variants
def test_rigid_and_fixed_scale_variants():
    rng = np.random.default_rng(14)
    x = site_points(rng, 5)
    rigid_truth = Helmert(TABLE5.rotation, TABLE5.translation, 1.0)
    rigid = estimate(x, rigid_truth.apply(x), scale=False)
    assert rigid.scale == 1.0
    assert rigid.estimated == ("rotation", "tx", "ty", "tz")
    assert ("scale", 1.0) in rigid.locked
    assert rigid.redundancy == 15 - 6
    assert np.abs(rigid.apply(x) - rigid_truth.apply(x)).max() < 1e-8
    assert rigid.covariance[6, 6] == 0.0
    fixed = estimate(x, TABLE5.apply(x), scale=TABLE5.scale)
    assert fixed.scale == TABLE5.scale
    assert np.abs(fixed.apply(x) - TABLE5.apply(x)).max() < 1e-8


def test_levelled_transmitter_locks_the_tilt_and_works_from_two_points():
    rng = np.random.default_rng(15)
    level = Helmert.from_parameters(
        [113526.6, 97152.5, 8704.9], [0.0, 0.0, 0.889006], 0.0, convention="position_vector"
    )
    x = site_points(rng, 2)
    result = estimate(x, level.apply(x), scale=False, lock={"rx": 0.0, "ry": 0.0})
    assert result.estimated == ("rz", "tx", "ty", "tz")
    assert result.redundancy == 2
    assert np.allclose(
        result.rotation, rotation_from_angles([0, 0, 0.889006], "position_vector"), atol=1e-14
    )
    # Collinear points are fine when only the rotation about Z is unknown.
    line = np.outer(np.linspace(-1, 1, 4), [9000.0, 4000.0, 300.0])
    y = level.apply(line) + rng.normal(scale=0.5, size=line.shape)
    result = estimate(line, y, scale=False, lock={"rx": 0.0, "ry": 0.0})
    p = result.parameters()
    assert np.all(p.std[3:5] == 0.0)  # locked: no uncertainty
    assert 0.0 < p.std[5] < 1e-3
    assert abs(p.values[5] - 0.889006) < 5 * p.std[5]


def test_locked_translation_and_tilt_values_are_held():
    rng = np.random.default_rng(16)
    x = site_points(rng, 6)
    y = TABLE5.apply(x) + rng.normal(size=x.shape)
    result = estimate(x, y, lock={"tz": 8704.9, "rx": -0.0240148})
    assert result.translation[2] == 8704.9
    assert abs(result.angles()[0] - -0.0240148) < 1e-15
    assert result.estimated == ("ry", "rz", "tx", "ty", "scale")
    assert result.parameters().std[2] == 0.0


def test_per_point_weights_and_uses():
    rng = np.random.default_rng(17)
    x = site_points(rng, 8)
    y = TABLE5.apply(x) + rng.normal(size=x.shape)
    use = {"7": "check", "8": "off"}
    result = estimate(x, y, use=use)
    assert result.points.use == ("docking",) * 6 + ("check", "off")
    assert result.check.ids == ("7",)
    assert result.redundancy == 18 - 7
    assert np.all(result.points.weights[6:] == 0.0)
    # Doubling every weight changes nothing but the variance factor.
    doubled = estimate(x, y, use=use, weights=np.full(8, 2.0))
    assert np.allclose(doubled.matrix, result.matrix, atol=1e-9)
    assert np.isclose(doubled.variance_factor, 2 * result.variance_factor)
    assert np.allclose(doubled.covariance, result.covariance)
    heavy = estimate(x, y, use=use, weights=[1e6, 1, 1, 1, 1, 1, 1, 1])
    assert np.linalg.norm(heavy.points.residuals[0]) < 0.01


def test_covariance_scaling_follows_the_variance_factor():
    rng = np.random.default_rng(18)
    x = site_points(rng, 6)
    y = TABLE5.apply(x) + rng.normal(scale=3.0, size=x.shape)
    scaled = estimate(x, y, target_covariance=1.0)
    unscaled = estimate(x, y, target_covariance=1.0, scale_by_variance_factor=False)
    assert scaled.variance_factor > 3.0
    assert np.allclose(scaled.covariance, unscaled.covariance * scaled.variance_factor)
    assert np.allclose(unscaled.covariance, unscaled.covariance_apriori)
    assert scaled.global_test_p < 0.01


# ---------------------------------------------------------------- 000 Table 6
# 000 Table 6: RTS and RASS (transformed) coordinates of the 11 check points (mm) and the
# printed DX, DY, DZ, ΔL. Re-typed from the paper.
TABLE6_RTS = np.array(SEED000_TABLE6_RTS)
TABLE6_RASS = np.array(
    [
        [106367.0, 103595.5, 10063.5],
        [106168.2, 105441.4, 10059.2],
        [106157.0, 106283.6, 10073.1],
        [108043.9, 108592.6, 10090.3],
        [109666.8, 107225.2, 10098.8],
        [108027.4, 105479.0, 10088.4],
        [112323.1, 104220.1, 10081.2],
        [122829.8, 93401.4, 10025.6],
        [126276.8, 96201.4, 10099.4],
        [110702.4, 102477.9, 10059.4],
        [110462.9, 105180.7, 10085.7],
    ]
)
TABLE6_DIFFERENCES = np.array(
    [
        [0.8, 1.5, -1.6, 2.3],
        [-1.5, 1.9, 1.6, 2.9],
        [-0.7, 1.5, -2.1, 2.7],
        [2.0, 2.5, 1.9, 3.7],
        [0.9, -2.8, -0.9, 3.1],
        [-0.6, 1.6, -2.0, 2.6],
        [-1.3, 1.1, -1.8, 2.5],
        [0.0, 0.8, 1.0, 1.3],
        [1.9, 2.4, -2.4, 3.9],
        [1.7, 0.6, 1.8, 2.5],
        [1.2, -1.7, -1.2, 2.5],
    ]
)
TABLE6_AVERAGE = np.array([0.4, 0.8, -0.5, 2.7])


def test_check_table_reproduces_000_table_6():
    from core.docking.estimate import check_table

    table = check_table([str(k) for k in range(1, 12)], TABLE6_RTS, TABLE6_RASS)
    # The paper's differences come from unrounded coordinates: DX, DY, DZ agree to the
    # printed 0.1 mm, ΔL (derived from them) to 0.1 mm (point 11: 2.40 against 2.5).
    assert np.abs(table.differences - TABLE6_DIFFERENCES[:, :3]).max() < 0.051
    assert np.abs(table.lengths - TABLE6_DIFFERENCES[:, 3]).max() < 0.101
    # The average row is the signed mean of the columns (the printed rows give 0.85 for DY,
    # printed as 0.8 from the unrounded values).
    assert np.abs(table.mean - TABLE6_AVERAGE).max() < 0.06
    # "the maximum error obtained was −2.8 mm, while ΔL was not greater than 3.9 mm"
    assert np.isclose(table.max_abs[1], -2.8)
    assert np.isclose(table.max_abs[3], np.linalg.norm([1.9, 2.4, -2.4]))
    assert np.allclose(table.rms, np.sqrt(np.mean(table.table**2, axis=0)))
    assert table.table.shape == (11, 4)


def test_docking_through_table5_reproduces_the_table6_comparison():
    """End to end: RASS points in the transmitter frame (Table 6 through the inverse of
    Table 5), three exact docking points, the 11 Table 6 points as check points."""
    rng = np.random.default_rng(19)
    docking_site = np.array(
        [[104000.0, 101000.0, 10050.0], [124000.0, 95000.0, 10030.0], [112000.0, 109500.0, 10110.0]]
    )
    source = TABLE5.inverse().apply(np.vstack([docking_site, TABLE6_RASS]))
    target = np.vstack([docking_site, TABLE6_RTS])
    ids = ["A", "B", "C", *(str(k) for k in range(1, 12))]
    result = estimate(
        source,
        target,
        ids=ids,
        use={"A": "docking", "B": "docking", "C": "docking", **{i: "check" for i in ids[3:]}},
    )
    assert np.allclose(result.parameters().values[:3], [113526.6, 97152.5, 8704.9], atol=1e-6)
    assert np.allclose(result.angles(), [-0.0240148, -0.028201, 0.889006], atol=1e-12)
    assert np.isclose(result.scale, 0.99880, atol=1e-12)
    assert result.redundancy == 2
    assert np.allclose(result.check.differences, TABLE6_RTS - TABLE6_RASS, atol=1e-6)
    assert result.check.ids == tuple(ids[3:])
    del rng


# ---------------------------------------------------------------- errors
def test_clear_errors_for_bad_docking_input():
    rng = np.random.default_rng(20)
    x = site_points(rng, 5)
    y = TABLE5.apply(x)
    with pytest.raises(TooFewObservationsError, match="at least 3"):
        estimate(x[:2], y[:2])
    with pytest.raises(TooFewObservationsError, match="2 docking"):
        estimate(x, y, use=["docking", "docking", "check", "off", "off"])
    line = np.outer(np.arange(4.0), [1000.0, 2000.0, 300.0])
    with pytest.raises(GeometryError, match="one line"):
        estimate(line, TABLE5.apply(line))
    with pytest.raises(GeometryError, match="coincident"):
        estimate(np.ones((4, 3)), TABLE5.apply(np.ones((4, 3))))
    bad = y.copy()
    bad[2, 1] = np.nan
    with pytest.raises(InputError, match=r"Point.*3.*NaN"):
        estimate(x, bad)
    estimate(x, bad, use={"3": "off"})  # an unmeasured point that is off is fine
    with pytest.raises(InputError, match="mixed units"):
        estimate(x, y / 1000.0)  # site coordinates in metres
    with pytest.raises(InputError, match="feet"):
        estimate(x, (y - y.mean(0)) / 304.8)
    with pytest.raises(InputError, match="used twice"):
        estimate(x, y, ids=["a", "b", "c", "a", "e"])
    with pytest.raises(InputError, match="unknown point"):
        estimate(x, y, use={"Z9": "check"})
    with pytest.raises(InputError, match="Unknown point use"):
        estimate(x, y, use=["docking"] * 4 + ["maybe"])
    with pytest.raises(InputError, match="shape"):
        estimate(x, y[:4])
    with pytest.raises(InputError, match="uncertainty has shape"):
        estimate(x, y, target_covariance=np.ones((2, 2)))
    with pytest.raises(InputError, match="no uncertainty"):
        estimate(x, y, target_covariance=0.0)
    with pytest.raises(InputError, match="Cannot lock"):
        estimate(x, y, lock={"scale": 1.0})
    with pytest.raises(InputError, match="positive"):
        estimate(x, y, weights=[1, 1, 0, 1, 1])
    with pytest.raises(InputError, match="fixed scale"):
        estimate(x, y, scale=-1.0)


def test_swapped_north_and_east_are_reported_as_a_mirror_image():
    rng = np.random.default_rng(21)
    x = site_points(rng, 6)
    y = TABLE5.apply(x)
    swapped = y[:, [1, 0, 2]]
    with pytest.raises(GeometryError, match="mirror") as info:
        estimate(x, swapped)
    assert "North and East" in info.value.hint


def test_robust_estimation_does_not_blame_points_for_optimistic_sigmas():
    """Residuals 10 000 σ large everywhere are a wrong sigma, not gross errors: the robust
    spread keeps the points, and the global test says what is wrong."""
    rng = np.random.default_rng(22)
    x = site_points(rng, 8)
    y = TABLE5.apply(x) + rng.normal(scale=100.0, size=x.shape)
    result = estimate(x, y, robust=True, target_covariance=0.01)
    assert np.all(result.points.weights > 0)
    assert any("larger than the given sigmas allow" in n for n in result.notes)


# ---------------------------------------------------------------- docking named point sets
def test_dock_pairs_a_site_file_with_transmitter_points_by_id():
    import pathlib

    from core.docking.control_points import ControlPointSet, read_control_points
    from core.docking.estimate import dock

    examples = pathlib.Path(__file__).resolve().parents[3] / "resources" / "examples"
    site = read_control_points(examples / "control_points_gsi16.gsi")
    rng = np.random.default_rng(23)
    true_tx = TABLE5.inverse().apply(site.coordinates)
    cov = np.broadcast_to(np.diag([0.3, 0.3, 0.8]) ** 2, (14, 3, 3))
    measured = true_tx + rng.normal(size=true_tx.shape) * [0.3, 0.3, 0.8]
    ids = ["000A", "B", "C", *site.ids[3:-1], "X1"]  # GSI-style padding, one point unmeasured
    tx = ControlPointSet(
        tuple(ids), np.vstack([measured[:-1], [[1.0, 2.0, 3.0]]]), frame="tx", covariance=cov
    )
    result = dock(
        tx,
        site,
        use={i: "check" for i in site.ids[3:-1]},
        target_covariance=1.0,
        scale_by_variance_factor=False,
    )
    assert result.points.ids[0] == "000A"
    assert result.check.ids == tuple(site.ids[3:-1])
    assert result.redundancy == 2
    assert "Matched by normalized ID: 000A = A." in result.notes
    assert any("Not in the site points (not used): X1" in n for n in result.notes)
    assert any("Not in the tx points (not used): 11" in n for n in result.notes)
    assert np.all(np.abs(result.check.differences) < 5 * result.check.expected_std)
    by_site_name = dock(tx, site, use={"A": "check"})  # the site's name of tx point 000A
    assert by_site_name.points.use[0] == "check"
    with pytest.raises(InputError, match=r"Unmatched point IDs: X1 \(only in the tx points\)"):
        dock(tx, site, use={"X1": "check"})
    with pytest.raises(TooFewObservationsError, match="Only 1 point ID"):
        dock(tx.subset(["X1", "B"]), site)


def test_a_site_file_read_with_north_and_east_swapped_is_caught():
    import pathlib

    from core.docking.control_points import ControlPointSet, read_control_points
    from core.docking.estimate import dock

    data = pathlib.Path(__file__).resolve().parents[2] / "data" / "control_points"
    right = read_control_points(data / "penz_semicolon_decimal_comma.txt", order="PENZ")
    wrong = read_control_points(data / "penz_semicolon_decimal_comma.txt")  # PNEZ assumed
    tx = ControlPointSet(right.ids, TABLE5.inverse().apply(right.coordinates), frame="tx")
    assert dock(tx, right).variance_factor < 1e-12
    with pytest.raises(GeometryError, match="mirror images"):
        dock(tx, wrong)


# ---------------------------------------------------------------- the acceptance contract
def test_contract_estimate_returns_a_helmert_that_round_trips_through_proj_and_pyproj():
    from pyproj import Transformer

    import core.docking.estimate as helmert

    rng = np.random.default_rng(24)
    source = site_points(rng, 10)
    target = TABLE5.apply(source) + rng.normal(scale=0.5, size=source.shape)
    result = helmert.estimate(source, target, scale=True)
    assert isinstance(result, helmert.Helmert)
    assert result.rotation.shape == (3, 3)
    assert result.translation.shape == (3,)
    assert isinstance(result.scale, float)
    assert result.apply(source).shape == (10, 3)
    assert np.abs(result.inverse().apply(result.apply(source)) - source).max() < 1e-8
    for convention in ("position_vector", "coordinate_frame"):
        text = result.to_proj(convention)
        back = helmert.Helmert.from_proj(text)
        assert np.abs(back.apply(source) - result.apply(source)).max() < 1e-8
        x, y, z = Transformer.from_pipeline(text).transform(*(source.T / 1e3))
        assert np.abs(np.column_stack([x, y, z]) * 1e3 - result.apply(source)).max() < 1e-6
    plain = result.transform
    assert type(plain) is helmert.Helmert
    assert np.allclose(plain.covariance, result.covariance)


def test_adjustment_constants_and_weight_functions():
    from core.stats.robust import igg_weights
    from core.stats.snooping import (
        critical_value,
        equivalent_normal_deviate,
        noncentrality,
    )

    assert np.isclose(critical_value(0.001), 3.2905, atol=1e-4)
    assert np.isclose(noncentrality(0.001, 0.8), 4.1321, atol=1e-4)
    z = np.array([0.0, 0.5, 2.0, 3.5])
    assert np.allclose(equivalent_normal_deviate(z**2, 1), z)
    # 3 dof: the 99.9 % point of χ²(3) (16.266) maps onto the two-sided 99.9 % normal point.
    assert np.isclose(equivalent_normal_deviate(16.266, 3), 3.2905, atol=1e-3)
    assert np.isfinite(equivalent_normal_deviate(1e6, 3))
    assert np.allclose(igg_weights([0.5, -1.5, 2.0, 3.0, np.inf]), [1, 1, 0.75, 0, 0])
    with pytest.raises(InputError, match="0 < c < b"):
        igg_weights([1.0], 3.0, 1.5)
