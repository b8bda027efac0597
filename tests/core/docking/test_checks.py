"""Check points judged against their tolerances: each point and the docking's verdict."""

import numpy as np
import pytest

from core.docking.checks import CheckTolerance, judge_checks
from core.docking.estimate import check_table
from core.errors import InputError


def _table(offsets, sigma=1.0):
    reference = np.zeros((len(offsets), 3))
    transformed = np.asarray(offsets, dtype=float)
    cov = np.tile(np.eye(3) * sigma**2, (len(offsets), 1, 1))
    return check_table([f"C{i}" for i in range(len(offsets))], reference, transformed, cov)


def test_a_discrepancy_beyond_three_predicted_spreads_fails_and_is_named():
    judgement = judge_checks(_table([[1, 1, 1], [0, 6, 0]]))
    # √3 · 1 mm spread, three of them: 5.196 mm; ΔL 1.73 passes, 6.0 fails.
    np.testing.assert_allclose(judgement.tolerance_mm, 3 * np.sqrt(3))
    assert judgement.point_verdicts() == ("PASS", "FAIL")
    assert judgement.verdict == "FAIL"
    assert judgement.failed_ids == ("C1",)
    assert "C1" in judgement.summary()
    assert "6.0 mm" in judgement.summary()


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
