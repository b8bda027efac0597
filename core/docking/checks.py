"""Check points judged against their tolerances: PASS or FAIL per point, and for the docking.

A check point is measured by both systems but kept out of the estimate, so its discrepancy
ΔL (000 Table 6) is an independent test of the transform. Its tolerance is a project
setting, one of:

* ``predicted``: the discrepancy must lie inside the confidence ellipsoid of its predicted
  covariance (from both point sets' covariances and the transform's,
  :attr:`core.docking.estimate.CheckTable.expected_covariance`) whose coverage is that of
  ``k`` σ in one dimension: ``k = 3`` is the 99.73 % ellipsoid, Mahalanobis distance ≤ 3.76.
  The tolerance in mm is that ellipsoid's radius in the discrepancy's own direction, so a
  2.7 mm error along a 0.15 mm axis fails although it is small beside the 1.5 mm axis: a
  length rule (k · √(σ_DX² + σ_DY² + σ_DZ²)) would let it pass, and did until issue 17.
* ``fixed``: one length in mm, as a specification or a client states it.

Every check point must pass for the docking's checks to pass. A docking without check
points has no independent check: its verdict says so rather than passing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy import stats

from core.errors import InputError

CheckVerdict = Literal["PASS", "FAIL", "NO CHECK POINTS"]

#: The predicted tolerance's default multiple of the discrepancy's spread.
DEFAULT_CHECK_K = 3.0


@dataclass(frozen=True)
class CheckTolerance:
    """How check points are judged: ``kind`` "predicted" (``k`` × the predicted spread) or
    "fixed" (``fixed_mm`` for every check point)."""

    kind: Literal["predicted", "fixed"] = "predicted"
    k: float = DEFAULT_CHECK_K
    fixed_mm: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("predicted", "fixed"):
            raise InputError(
                f"Unknown check tolerance {self.kind!r}.",
                "Use 'predicted' (a multiple of the predicted discrepancy) or 'fixed' (mm).",
            )
        if self.kind == "predicted" and not (math.isfinite(self.k) and self.k > 0):
            raise InputError(
                f"The check tolerance's multiple must be a positive number; got {self.k}.",
                "3 (three times the predicted discrepancy) is the usual choice.",
            )
        if self.kind == "fixed" and not (
            self.fixed_mm is not None and math.isfinite(self.fixed_mm) and self.fixed_mm > 0
        ):
            raise InputError(
                f"A fixed check tolerance must be a positive length in mm; got {self.fixed_mm}.",
                "Enter the tolerance your specification gives, e.g. 5 mm.",
            )

    @property
    def coverage(self) -> float:
        """The predicted rule's probability that a correct check point passes: that of
        ``k`` σ in one dimension (0.9973 for k = 3)."""
        return float(1.0 - 2.0 * stats.norm.sf(self.k))

    @property
    def mahalanobis_limit(self) -> float:
        """The largest Mahalanobis distance of a passing discrepancy (3.76 for k = 3)."""
        return float(np.sqrt(stats.chi2.isf(2.0 * stats.norm.sf(self.k), 3)))

    def describe(self) -> str:
        """The rule in words, for pages and reports."""
        if self.kind == "fixed":
            return f"ΔL ≤ {self.fixed_mm:g} mm"
        return f"the {100 * self.coverage:.4g} % ellipsoid of the predicted spread"


@dataclass(frozen=True, eq=False)
class CheckJudgement:
    """The verdict of every check point of a docking, in the order of ``ids``.

    Attributes:
        ids: check-point names.
        discrepancy_mm: ΔL per point (mm).
        tolerance_mm: the tolerance each point was judged against (mm): for the predicted
            rule the ellipsoid's radius in the discrepancy's direction; NaN when the
            predicted spread is unknown (the point then fails: it cannot be judged).
        passed: per point, ΔL within its tolerance.
        rule: the tolerance that was applied.
    """

    ids: tuple[str, ...]
    discrepancy_mm: np.ndarray
    tolerance_mm: np.ndarray
    passed: np.ndarray
    rule: CheckTolerance

    @property
    def verdict(self) -> CheckVerdict:
        if not self.ids:
            return "NO CHECK POINTS"
        return "PASS" if bool(np.all(self.passed)) else "FAIL"

    @property
    def failed_ids(self) -> tuple[str, ...]:
        return tuple(i for i, ok in zip(self.ids, self.passed, strict=True) if not ok)

    def point_verdicts(self) -> tuple[str, ...]:
        """ "PASS" or "FAIL" per check point."""
        return tuple("PASS" if ok else "FAIL" for ok in self.passed)

    def summary(self) -> str:
        """One line for logs and headlines."""
        if not self.ids:
            return "No check points: the transform has no independent check."
        n, bad = len(self.ids), self.failed_ids
        if not bad:
            return f"Check points PASS: {n} of {n} within {self.rule.describe()}."
        worst = int(np.nanargmax(np.where(self.passed, -np.inf, self.discrepancy_mm)))
        return (
            f"Check points FAIL: {len(bad)} of {n} outside {self.rule.describe()} "
            f"(worst {self.ids[worst]}: ΔL {self.discrepancy_mm[worst]:.1f} mm, "
            f"tolerance {self.tolerance_mm[worst]:.1f} mm)."
        )


def judge_checks(check, tolerance: CheckTolerance | None = None) -> CheckJudgement:
    """Judge the check points of a :class:`~core.docking.estimate.CheckTable`.

    Parameters
    ----------
    check : CheckTable
        The check-point comparison of a docking (``HelmertEstimate.check``).
    tolerance : CheckTolerance, optional
        The rule; the default is three times the predicted spread of each discrepancy.

    Returns
    -------
    CheckJudgement
        PASS/FAIL per point and for the docking.

    Examples
    --------
    >>> import numpy as np
    >>> from core.docking.estimate import check_table
    >>> table = check_table(["C1", "C2"], [[0, 0, 0], [10, 0, 0]], [[0.5, 0, 0], [10, 6, 0]],
    ...                     expected_covariance=np.tile(np.eye(3), (2, 1, 1)))
    >>> judgement = judge_checks(table)
    >>> judgement.point_verdicts(), judgement.verdict
    (('PASS', 'FAIL'), 'FAIL')
    >>> judge_checks(table, CheckTolerance("fixed", fixed_mm=7.0)).verdict
    'PASS'
    """
    rule = tolerance if tolerance is not None else CheckTolerance()
    lengths = np.asarray(check.lengths, dtype=float).reshape(-1)
    n = len(lengths)
    if rule.kind == "fixed":
        limit = np.full(n, float(rule.fixed_mm))
    else:
        covariance = _expected_covariance(check, n)
        if covariance is None:
            limit = np.full(n, np.nan)
        else:
            differences = np.asarray(check.differences, dtype=float).reshape(-1, 3)
            limit = rule.mahalanobis_limit * _radius_along(covariance, differences)
    with np.errstate(invalid="ignore"):
        passed = np.isfinite(lengths) & np.isfinite(limit) & (lengths <= limit)
    return CheckJudgement(tuple(check.ids), lengths, limit, passed, rule)


def _expected_covariance(check, n: int) -> np.ndarray | None:
    """(n, 3, 3) predicted covariances of the discrepancies; from their σ alone for a file
    that kept only those."""
    covariance = check.expected_covariance
    if covariance is not None:
        return np.asarray(covariance, dtype=float).reshape(n, 3, 3)
    if check.expected_std is None:
        return None
    std = np.asarray(check.expected_std, dtype=float).reshape(n, 3)
    return std[:, :, None] * np.eye(3) * std[:, None, :]


def _radius_along(covariance: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(n,) radius of each unit-Mahalanobis ellipsoid xᵀC⁻¹x = 1 along its direction (the
    discrepancy's; along the ellipsoid's shortest axis for a zero discrepancy, which passes
    whatever it is). A direction the covariance does not reach has radius 0."""
    values, vectors = np.linalg.eigh(covariance)
    floor = 1e-12 * np.maximum(values[:, -1:], 1e-300)
    lengths = np.linalg.norm(directions, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = directions / lengths[:, None]
        components = np.einsum("nij,ni->nj", vectors, unit)  # in the eigenbasis
        inverse_length2 = np.sum(components**2 / np.maximum(values, floor), axis=1)
        radius = 1.0 / np.sqrt(inverse_length2)
    shortest = np.sqrt(np.clip(values[:, 0], 0.0, None))
    radius = np.where(lengths > 0, radius, shortest)
    return np.where(np.isfinite(covariance).all(axis=(1, 2)), radius, np.nan)


@dataclass(frozen=True, eq=False)
class DockingVerdict:
    """The verdict on a whole docking: its own tests and its check points.

    Attributes:
        status: "PASS" when the global test passes, no docking point is suspected and every
            check point passes; "FAIL" otherwise.
        reasons: what failed, one sentence each with what to do; and, for a PASS without
            check points, that nothing independent checked it.
        checks: the check points' judgement.
    """

    status: Literal["PASS", "FAIL"]
    reasons: tuple[str, ...]
    checks: CheckJudgement

    @property
    def passed(self) -> bool:
        return self.status == "PASS"

    def headline(self) -> str:
        """One line for a page's headline or a report."""
        if self.passed:
            return "PASS — " + (self.reasons[0] if self.reasons else self.checks.summary())
        return "FAIL — " + " ".join(self.reasons)


def judge_docking(estimate, tolerance: CheckTolerance | None = None) -> DockingVerdict:
    """The verdict on a :class:`~core.docking.estimate.HelmertEstimate` with its check points
    judged by ``tolerance`` (default: three times the predicted spread)."""
    checks = judge_checks(estimate.check, tolerance)
    reasons: list[str] = []
    p, alpha = float(estimate.global_test_p), float(estimate.alpha)
    if estimate.redundancy <= 0:
        reasons.append(
            "The docking points determine the transform exactly: nothing tests them. Add "
            "docking points."
        )
    elif not p >= alpha:
        reasons.append(
            f"The docking points fail the global test (σ̂0² = {estimate.variance_factor:.2f}, "
            f"p = {p:.2g} < α = {alpha:g}): a blunder, or sigmas too optimistic."
        )
    suspects = tuple(getattr(estimate, "suspects", ()) or ())
    if not suspects and estimate.suspect is not None:
        suspects = (estimate.suspect,)
    if len(suspects) == 1:
        reasons.append(
            f"Point {suspects[0]} fails the w-test: check its ID and mark, or set it to check."
        )
    elif suspects:
        reasons.append(
            f"Points {', '.join(suspects)} fail the w-test alike: the data cannot tell which "
            "is wrong; check their IDs and marks."
        )
    if checks.verdict == "FAIL":
        reasons.append(checks.summary())
    if reasons:
        return DockingVerdict("FAIL", tuple(reasons), checks)
    return DockingVerdict("PASS", (checks.summary(),), checks)
