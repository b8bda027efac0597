"""Check points judged against their tolerances: each point and the docking's verdict."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from core.docking.checks import CheckTolerance, judge_checks
from core.docking.estimate import check_table
from core.errors import InputError

# The demo's check point 10 (issue 17): a well-determined Z (σ 0.15 mm) beside a loose
# plan position (σ 1.5 mm).
ANISOTROPIC = np.diag([1.5, 1.5, 0.15]) ** 2


def _table(offsets, sigma=1.0):
    reference = np.zeros((len(offsets), 3))
    transformed = np.asarray(offsets, dtype=float)
    cov = np.tile(np.eye(3) * sigma**2, (len(offsets), 1, 1))
    return check_table([f"C{i}" for i in range(len(offsets))], reference, transformed, cov)


def test_a_discrepancy_beyond_three_predicted_spreads_fails_and_is_named():
    judgement = judge_checks(_table([[1, 1, 1], [0, 6, 0]]))
    # 1 mm per axis: the 99.73 % ellipsoid (that of 3 σ) is a sphere of 3.76 mm; ΔL 1.73
    # passes, 6.0 fails.
    np.testing.assert_allclose(judgement.tolerance_mm, np.sqrt(stats.chi2.isf(0.0027, 3)), 1e-3)
    assert judgement.point_verdicts() == ("PASS", "FAIL")
    assert judgement.verdict == "FAIL"
    assert judgement.failed_ids == ("C1",)
    assert "C1" in judgement.summary()
    assert "6.0 mm" in judgement.summary()


def _one(offset, covariance):
    return check_table(["C"], [[0, 0, 0]], [offset], covariance[None])


def test_an_error_along_a_well_determined_axis_fails_though_it_is_short():
    along_z = judge_checks(_one([0, 0, 2.73], ANISOTROPIC))
    assert along_z.verdict == "FAIL"  # |w| 18 along Z; a length rule (5.1 mm) passed it
    np.testing.assert_allclose(along_z.tolerance_mm, 0.15 * 3.7625, rtol=1e-3)
    in_plan = judge_checks(_one([2.73, 0, 0], ANISOTROPIC))
    assert in_plan.verdict == "PASS"
    np.testing.assert_allclose(in_plan.tolerance_mm, 1.5 * 3.7625, rtol=1e-3)
    assert "ΔL 2.7 mm, tolerance 0.6 mm" in along_z.summary()


def test_a_file_that_kept_only_the_sigmas_is_judged_by_them():
    table = _one([0, 0, 2.73], ANISOTROPIC)
    old = dataclasses.replace(table, expected_covariance=None)
    np.testing.assert_allclose(
        judge_checks(old).tolerance_mm, judge_checks(table).tolerance_mm, rtol=1e-12
    )


def test_a_correct_check_point_passes_with_the_rules_coverage():
    rng = np.random.default_rng(17)
    rotation = stats.special_ortho_group.rvs(3, random_state=4)
    covariance = rotation @ ANISOTROPIC @ rotation.T
    n = 40_000
    offsets = rng.multivariate_normal(np.zeros(3), covariance, size=n)
    table = check_table(
        [f"C{i}" for i in range(n)], np.zeros((n, 3)), offsets, np.tile(covariance, (n, 1, 1))
    )
    passed = judge_checks(table).passed.mean()
    assert abs(passed - 0.9973) < 0.0015  # binomial σ of the rate: 0.00026


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    scale=st.floats(1e-3, 1e3),
    k=st.sampled_from([2.0, 3.0, 4.0]),
)
def test_the_predicted_rule_is_the_mahalanobis_test(seed, scale, k):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(3, 3))
    covariance = scale**2 * (a @ a.T + 0.05 * np.eye(3))
    offset = rng.normal(size=3) * scale * rng.uniform(0.2, 6.0)
    rule = CheckTolerance(k=k)
    judgement = judge_checks(_one(offset, covariance), rule)
    distance = np.sqrt(offset @ np.linalg.solve(covariance, offset))
    limit = np.sqrt(stats.chi2.isf(2 * stats.norm.sf(k), 3))
    if abs(distance - limit) > 1e-6 * limit:
        assert bool(judgement.passed[0]) == (distance <= limit)
    # The tolerance is the ellipsoid's radius along the discrepancy.
    np.testing.assert_allclose(
        judgement.tolerance_mm[0], limit * np.linalg.norm(offset) / distance, rtol=1e-7
    )


def test_a_fixed_tolerance_applies_to_every_point():
    judgement = judge_checks(_table([[0, 6, 0]]), CheckTolerance("fixed", fixed_mm=6.5))
    assert judgement.verdict == "PASS"
    assert judge_checks(_table([[0, 6, 0]]), CheckTolerance("fixed", fixed_mm=5.9)).verdict == (
        "FAIL"
    )


def test_without_check_points_the_verdict_says_so_and_does_not_pass():
    judgement = judge_checks(_table(np.zeros((0, 3))))
    assert judgement.verdict == "NO CHECK POINTS"
    assert "no independent check" in judgement.summary()


def test_an_unknown_predicted_spread_cannot_pass():
    table = check_table(["C1"], [[0, 0, 0]], [[0.1, 0, 0]])
    judgement = judge_checks(table)
    assert judgement.verdict == "FAIL"
    assert np.isnan(judgement.tolerance_mm[0])


@pytest.mark.parametrize(
    ("kind", "k", "fixed"),
    [
        ("predicted", 0.0, None),
        ("predicted", np.nan, None),
        ("fixed", 3.0, None),
        ("fixed", 3.0, -1.0),
        ("percent", 3.0, None),
    ],
)
def test_bad_tolerances_are_refused_with_what_to_do(kind, k, fixed):
    with pytest.raises(InputError):
        CheckTolerance(kind, k, fixed)
