"""Measured points: postures of the array with the probe on one spot, combined and checked.

A point is measured by resting the probe tip on it and capturing one or more postures of the
array; each posture's resection gives the tip in the tx frame with a covariance. This module

* combines them into one estimate, weighted by the inverse covariances, with a chi-square
  test of their spread and a local test per posture that names one that disagrees
  (:func:`combine_postures`);
* lays them out as the self-verification table of 000 Table 4: X, Y, Z per posture, ΔX, ΔY,
  ΔZ from the combined estimate or a given true value, ΔL, and the average row
  (:meth:`PostureSet.verification_table`);
* the advisor (:mod:`core.station.advisor`) predicts before capturing how much another
  posture would help.

The estimator behind both the combination and the probe calibration is
:func:`core.station.block_fit.block_least_squares`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy import linalg, stats

from core.errors import InputError, TooFewObservationsError
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import Transmitter
from core.station.block_fit import (
    DEFAULT_ALPHA,
    block_least_squares,
    flag_suspect,
    joint_covariance,
    posture_test_notes,
    suspect_or_systematic,
)
from core.station.resection import ResectionResult
from core.station.sensitivity import modelled_array_sigma, posture_array_gain
from core.stats.diagnostics import SolveDiagnostics, chi2_tail


@dataclass(frozen=True)
class VerificationRow:
    """One row of the self-verification table (mm): coordinates, deviations, ΔL, and the
    standard deviations σX, σY, σZ the solver reported for them."""

    label: str
    x: float
    y: float
    z: float
    dx: float
    dy: float
    dz: float
    dl: float
    sx: float
    sy: float
    sz: float
    flagged: bool = False


@dataclass(frozen=True)
class SelfVerificationTable:
    """000 Table 4: per posture X, Y, Z, ΔX, ΔY, ΔZ, ΔL; the average row; and the combined
    (weighted) estimate with its standard deviations.

    As in 000, deviations are posture − reference and the average row holds the mean
    coordinates and the mean *absolute* deviations (its ΔL is the mean of the ΔL column).
    """

    rows: tuple[VerificationRow, ...]
    average: VerificationRow
    combined: VerificationRow
    reference: np.ndarray
    reference_label: str
    consistency: str

    def as_records(self) -> list[dict]:
        """Rows as dictionaries (for CSV and the report), the average and combined last."""
        return [vars(r).copy() for r in (*self.rows, self.average, self.combined)]

    def as_text(self, decimals: int = 1) -> str:
        """The table as fixed-width text (mm), in the layout of 000 Table 4."""
        w = 9 + decimals
        d = decimals
        head = (
            f"{'Posture':<10}{'X':>{w}}{'Y':>{w}}{'Z':>{w}}{'ΔX':>{w - 2}}{'ΔY':>{w - 2}}"
            f"{'ΔZ':>{w - 2}}{'ΔL':>{w - 2}}  {'σX':>{w - 3}}{'σY':>{w - 3}}{'σZ':>{w - 3}}"
        )

        def line(r: VerificationRow, sigmas: bool = True) -> str:
            text = (
                f"{r.label:<10}{r.x:{w}.{d}f}{r.y:{w}.{d}f}{r.z:{w}.{d}f}{r.dx:{w - 2}.{d}f}"
                f"{r.dy:{w - 2}.{d}f}{r.dz:{w - 2}.{d}f}{r.dl:{w - 2}.{d}f}"
            )
            if sigmas:
                text += f"  {r.sx:{w - 3}.{d}f}{r.sy:{w - 3}.{d}f}{r.sz:{w - 3}.{d}f}"
            return text + ("  ◀ disagrees" if r.flagged else "")

        rule = "-" * len(head)
        ref = self.reference
        lines = [
            f"Self-verification (mm) — deviations from the {self.reference_label} "
            f"({ref[0]:.{d}f}, {ref[1]:.{d}f}, {ref[2]:.{d}f}); cf. 000 Table 4",
            head,
            rule,
            *(line(r) for r in self.rows),
            rule,
            line(self.average, sigmas=False),
            line(self.combined),
            "",
            "Average: mean coordinates and mean absolute deviations, as in 000 Table 4. "
            "Combined: covariance-weighted.",
            self.consistency,
        ]
        return "\n".join(lines)


@dataclass(frozen=True, eq=False)
class PostureSet:
    """One point measured from several postures, combined and tested.

    Attributes:
        point: (3,) covariance-weighted estimate in the tx frame, mm.
        covariance: (3, 3) its covariance propagated from the postures' (mm²).
        postures: (M, 3) each posture's probe point; posture_covariances: (M, 3, 3) each
            one's covariance (timing noise, plus the array's calibration error when the set
            was combined with its array).
        joint_covariance: (3M, 3M) of all postures together: the shared array error
            correlates them (block diagonal when it was not modelled).
        position_sigma: the array calibration error modelled, mm (0: timing noise only).
        residuals: (M, 3) posture − combined point.
        chi2, dof, p_value: the test of the spread, χ²(3M − 3) if the covariances are right.
        variance_factor: chi2 / dof (1 when the spread matches the covariances).
        consistent: the spread test passes at ``alpha`` (always True for one posture).
        test_statistics, critical_values: (M,) local test per posture (χ²(3) under H0).
        suspect: index of the posture that disagrees, when the others agree without it.
        systematic: the spread test fails and no single posture explains it.
        labels: posture names for tables; true_point: a known true value, if given.
    """

    point: np.ndarray
    covariance: np.ndarray
    postures: np.ndarray
    posture_covariances: np.ndarray
    joint_covariance: np.ndarray
    position_sigma: float
    residuals: np.ndarray
    chi2: float
    dof: int
    p_value: float
    variance_factor: float
    consistent: bool
    test_statistics: np.ndarray
    critical_values: np.ndarray
    suspect: int | None
    systematic: bool
    alpha: float
    labels: tuple[str, ...]
    true_point: np.ndarray | None = None

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.diag(self.covariance))

    @property
    def diagnostics(self) -> SolveDiagnostics:
        """A closed-form combination: converged in 0 iterations; the spread test is the
        global test."""
        suspect = None if self.suspect is None else self.labels[self.suspect]
        notes = posture_test_notes(suspect, self.systematic)
        return SolveDiagnostics(
            True,
            0,
            self.variance_factor,
            self.dof,
            chi2_tail(self.chi2, self.dof),
            self.alpha,
            notes,
        )

    def summary(self) -> str:
        """One line for logs: the point ± σ and the spread test."""
        p, s = self.point, self.std
        return (
            f"point ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) mm ± ({s[0]:.3f}, {s[1]:.3f}, "
            f"{s[2]:.3f}) mm from {len(self)} postures; {self.diagnostics.summary()}"
        )

    @property
    def covariance_scaled(self) -> np.ndarray:
        """The covariance inflated by the variance factor when the spread is larger than the
        postures' covariances say (never deflated): the conservative figure to quote."""
        return self.covariance * max(1.0, self.variance_factor if self.dof else 1.0)

    def __len__(self) -> int:
        return len(self.postures)

    def without(self, index: int) -> PostureSet:
        """The same set recombined without posture ``index`` (e.g. the suspect)."""
        if len(self) < 2:
            raise TooFewObservationsError("A posture set needs at least one posture.")
        keep = [i for i in range(len(self)) if i != index]
        rows = np.concatenate([np.arange(3 * i, 3 * i + 3) for i in keep])
        return combine_postures(
            self.postures[keep],
            covariances=self.joint_covariance[np.ix_(rows, rows)],
            labels=[self.labels[i] for i in keep],
            true_point=self.true_point,
            alpha=self.alpha,
        )

    def verification_table(
        self, reference: Literal["auto", "true", "combined"] = "auto"
    ) -> SelfVerificationTable:
        """000 Table 4 for this set; deviations from the true point when one was given
        (``"auto"``), or from the combined estimate."""
        use_true = reference == "true" or (reference == "auto" and self.true_point is not None)
        if use_true and self.true_point is None:
            raise InputError("No true point was given for this posture set.")
        ref = self.true_point if use_true else self.point
        label = "true value" if use_true else "combined estimate"
        dev = self.postures - ref
        dl = np.linalg.norm(dev, axis=1)
        sig = np.sqrt(np.einsum("mii->mi", self.posture_covariances))
        rows = tuple(
            VerificationRow(
                self.labels[i],
                *self.postures[i],
                *dev[i],
                dl[i],
                *sig[i],
                flagged=self.suspect == i,
            )
            for i in range(len(self))
        )
        mean = self.postures.mean(axis=0)
        absdev = np.abs(dev).mean(axis=0)
        average = VerificationRow("Average", *mean, *absdev, dl.mean(), np.nan, np.nan, np.nan)
        cdev = self.point - ref
        combined = VerificationRow(
            "Combined", *self.point, *cdev, float(np.linalg.norm(cdev)), *self.std
        )
        if self.dof == 0:
            consistency = "One posture: nothing to check it against. Capture at least two."
        elif self.consistent:
            consistency = (
                f"Spread consistent with the postures' uncertainties: χ² = {self.chi2:.1f} on "
                f"{self.dof} degrees of freedom (p = {self.p_value:.2f})."
            )
        else:
            consistency = (
                f"Spread larger than the postures' uncertainties: χ² = {self.chi2:.1f} on "
                f"{self.dof} degrees of freedom (p = {self.p_value:.2g} < {self.alpha:g})."
            )
        if self.systematic:
            consistency += (
                " No single posture explains it: every posture scatters more than its timing "
                "noise allows, which points to a systematic error — most often the array's "
                "calibration (000 §4.2.1). Check the array definition."
            )
        if self.suspect is not None:
            consistency += (
                f" Posture {self.labels[self.suspect]} disagrees with the others "
                f"(local test {self.test_statistics[self.suspect]:.1f} > "
                f"{self.critical_values[self.suspect]:.1f}); check that the probe sat in the "
                "nest and measure it again."
            )
        return SelfVerificationTable(rows, average, combined, ref.copy(), label, consistency)


def combine_postures(
    postures,
    *,
    covariances=None,
    tx: Transmitter | None = None,
    array: ReceiverArray | None = None,
    position_sigma: float | None = None,
    tip_covariance=None,
    labels: Sequence[str] | None = None,
    true_point=None,
    alpha: float = DEFAULT_ALPHA,
    apriori: bool = True,
) -> PostureSet:
    """Combine postures with the probe on one spot into one point (generalized least squares).

    When the spread test fails, the posture with the worst local test is named as the
    suspect only if the others agree without it; if they do not, the spread is systematic
    (every posture scatters more than its covariance explains — typically an array
    calibration error that was not modelled, 000 §4.2.1) and ``systematic`` is set instead.

    Parameters
    ----------
    postures : sequence of ResectionResult, or array_like (M, 3)
        Resection results (their probe points and covariances are used), or probe points in
        mm with ``covariances``.
    covariances : array_like, optional
        With points: (M, 3, 3) per posture, or (3M, 3M) jointly, in mm².
    tx, array : Transmitter, ReceiverArray, optional
        With resection results, the transmitter and the array they were solved with. Then
        the array's calibration error (``position_sigma`` mm per coordinate, default
        ``array.position_sigma``) is propagated into every posture through the same
        Jacobians ``resect`` uses — and since it is one error shared by all postures, into
        their correlation too. Without them only the postures' own (timing) covariances
        count.
    position_sigma : float, optional
        The array's calibration error (mm per coordinate) to model instead of the array's.
    tip_covariance : array_like (3, 3), optional
        mm², with resection results: the uncertainty of the probe tip in the array frame
        (:attr:`core.station.probe.ProbeCalibration.offset_covariance`) when the array was
        re-expressed about a calibrated tip. Its error is one offset δ shared by every
        posture, seen as R_i δ, so it spreads postures turned against each other and is
        correlated between them.
    labels : sequence of str, optional
        Posture names (default "1", "2", ...).
    true_point : array_like (3,), optional
        A known true value, for deviations in the verification table.
    alpha : float
        Significance level of the spread test and of the local posture tests.
    apriori : bool
        With resection results, take their a-priori covariances (default: from the
        capture's standard errors; fixed, so the χ² test is exact when the model is right)
        or, when False, the a-posteriori ones (each scaled by a variance factor with only
        2N − 6 degrees of freedom, which makes the test reject too often).

    Returns
    -------
    PostureSet
        The point ± covariance, the spread test (its ``diagnostics``), the local tests and
        the 000 Table 4 layout (:meth:`PostureSet.verification_table`).

    Raises
    ------
    InputError
        Shapes that do not fit, covariances that are not positive definite, a bad ``alpha``.

    Examples
    --------
    Four postures 0.2 mm apart, each known to ±0.2 mm per axis:

    >>> import numpy as np
    >>> points = [[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.0, -0.2, 0.0], [0.0, 0.0, 0.2]]
    >>> result = combine_postures(points, covariances=np.tile(np.eye(3) * 0.04, (4, 1, 1)))
    >>> np.round(result.point, 3), np.round(result.std, 3)
    (array([ 0.05, -0.05,  0.05]), array([0.1, 0.1, 0.1]))
    >>> result.dof, result.consistent
    (9, True)
    """
    if not (isinstance(alpha, int | float) and 0.0 < alpha < 0.5):
        raise InputError(
            f"alpha, the significance level of the tests, must lie in (0, 0.5); got {alpha!r}.",
            f"The default is {DEFAULT_ALPHA:g}.",
        )
    if len(postures) == 0:
        raise TooFewObservationsError(
            "A posture set needs at least one posture.", "Capture a posture first."
        )
    if all(isinstance(p, ResectionResult) for p in postures):
        if covariances is not None:
            raise InputError("Resection results carry their own covariances; give none.")
        points = np.array([p.probe for p in postures])
        C, sigma_x = _resection_covariance(
            postures, tx, array, position_sigma, tip_covariance, apriori
        )
    else:
        if tx is not None or array is not None or tip_covariance is not None:
            raise InputError(
                "The array's and the tip's errors can only be modelled for resection results."
            )
        points = np.asarray(postures, dtype=float)
        if covariances is None:
            raise InputError("Probe points need their covariances, (M, 3, 3) or (3M, 3M).")
        C, sigma_x = np.asarray(covariances, dtype=float), 0.0
    M = len(points)
    if points.shape != (M, 3) or C.shape not in ((M, 3, 3), (3 * M, 3 * M)):
        raise InputError(
            f"Postures must be (M, 3) points with (M, 3, 3) or (3M, 3M) covariances; got "
            f"{points.shape} and {C.shape}."
        )
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(C))):
        raise InputError("Posture points or covariances contain NaN or infinity.")
    C = joint_covariance(C)
    labels, truth = _labels_and_truth(labels, true_point, M)

    identity = np.broadcast_to(np.eye(3), (M, 3, 3))
    fit = block_least_squares(identity, points, C)
    dof = fit.dof
    p_value = float(stats.chi2.sf(fit.chi2, dof)) if dof else 1.0
    consistent = bool(dof == 0 or p_value >= alpha)
    critical, suspect = flag_suspect(fit.test_statistics, fit.test_dof, alpha)
    systematic = False
    if not consistent and M >= 3:
        suspect, systematic = suspect_or_systematic(identity, points, C, suspect, alpha)
    marginals = np.array([C[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] for i in range(M)])
    return PostureSet(
        point=fit.estimate,
        covariance=fit.covariance,
        postures=points.copy(),
        posture_covariances=marginals,
        joint_covariance=C.copy(),
        position_sigma=sigma_x,
        residuals=points - fit.estimate,
        chi2=fit.chi2,
        dof=dof,
        p_value=p_value,
        variance_factor=fit.chi2 / dof if dof else float("nan"),
        consistent=consistent,
        test_statistics=fit.test_statistics,
        critical_values=critical,
        suspect=suspect,
        systematic=systematic,
        alpha=alpha,
        labels=labels,
        true_point=truth,
    )


def _labels_and_truth(labels, true_point, M: int):
    """The postures' names (default "1", "2", …) and the known true point, checked."""
    labels = tuple(labels) if labels is not None else tuple(str(i + 1) for i in range(M))
    if len(labels) != M:
        raise InputError(f"{len(labels)} labels for {M} postures.")
    truth = None
    if true_point is not None:
        truth = np.asarray(true_point, dtype=float).reshape(3).copy()
        if not np.all(np.isfinite(truth)):
            raise InputError("The true point contains NaN or infinity.")
    return labels, truth


def _resection_covariance(postures, tx, array, position_sigma, tip_covariance, apriori: bool):
    """((3M, 3M) joint covariance of the postures' probe points, σ_x): each resection's own,
    plus the array's calibration error and the tip's, each one error shared by every
    posture (so they correlate the postures)."""
    block = "covariance_apriori" if apriori else "covariance"
    C = linalg.block_diag(*(getattr(p, block)[3:, 3:] for p in postures))
    sigma_x = modelled_array_sigma(tx, array, position_sigma)
    if sigma_x > 0:
        gains = np.vstack([posture_array_gain(tx, array, p)[3:] for p in postures])
        C = C + sigma_x**2 * gains @ gains.T
    if tip_covariance is not None:
        tip = np.asarray(tip_covariance, dtype=float)
        if tip.shape != (3, 3) or not np.all(np.isfinite(tip)):
            raise InputError("tip_covariance must be a finite (3, 3) covariance in mm².")
        turns = np.vstack([p.rotation for p in postures])  # (3M, 3): R_i stacked
        C = C + turns @ tip @ turns.T
    return C, sigma_x
