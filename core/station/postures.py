"""Measured points: postures of the array with the probe on one spot, combined and checked.

A point is measured by resting the probe tip on it and capturing one or more postures of the
array; each posture's resection gives the tip in the tx frame with a covariance. This module

* combines them into one estimate, weighted by the inverse covariances, with a chi-square
  test of their spread and a local test per posture that names one that disagrees
  (:func:`combine_postures`);
* lays them out as the self-verification table of 000 Table 4: X, Y, Z per posture, ΔX, ΔY,
  ΔZ from the combined estimate or a given true value, ΔL, and the average row
  (:meth:`PostureSet.verification_table`);
* predicts, before capturing, how much another posture would help and which orientation
  change helps most (:func:`advise_postures`) — for a measured point, and for the probe
  calibration of :mod:`core.station.probe`.

The estimator behind both the combination and the probe calibration is
:func:`block_least_squares`: linear equations in blocks of three with a full 3 × 3
covariance per block.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy import linalg, stats

from core.errors import GeometryError, InputError, TooFewObservationsError
from core.geometry.rotations import matrix_from_rotvec, skew
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import Transmitter
from core.station.resection import DEFAULT_SIGMA, ResectionResult

#: Significance level of the posture tests. Postures are few and cheap to repeat, so a
#: disagreeing one is better flagged at 1 % than missed.
DEFAULT_ALPHA = 0.01


# ---------------------------------------------------------------------------- the estimator
@dataclass(frozen=True, eq=False)
class BlockFit:
    """Weighted least squares over blocks of three equations, ``A_i x ≈ b_i``, ``Cov(b_i) = C_i``.

    Attributes:
        estimate: (p,) x̂. covariance: (p, p) ``(Σ A_iᵀ C_i⁻¹ A_i)⁻¹``.
        residuals: (M, 3) ``A_i x̂ − b_i``.
        chi2, dof: ``Σ v_iᵀ C_i⁻¹ v_i`` and its degrees of freedom 3M − p.
        test_statistics: (M,) local test per block, ``v_iᵀ Q_i⁺ v_i`` with ``Q_i`` the
            residual's covariance (block i of ``C − A Cov(x̂) Aᵀ``); χ²(``test_dof``) under H0.
        test_dof: (M,) rank of each ``Q_i`` (0 when a block has no redundancy).
        condition_number: of the normal matrix, after scaling its diagonal to one.
    """

    estimate: np.ndarray
    covariance: np.ndarray
    residuals: np.ndarray
    chi2: float
    dof: int
    test_statistics: np.ndarray
    test_dof: np.ndarray
    condition_number: float


def _inverse_covariance(C: np.ndarray, what: str) -> np.ndarray:
    try:
        L = np.linalg.cholesky(C)
    except np.linalg.LinAlgError:
        L = None
    if L is None or not np.all(np.isfinite(L)):
        raise InputError(
            f"The covariance of {what} is not positive definite, so it cannot weight it.",
            "Solve it again with noise-bearing data, or combine without weights.",
        )
    return np.linalg.inv(C)


def joint_covariance(C) -> np.ndarray:
    """(3M, 3M) covariance from per-block (M, 3, 3) covariances, or the joint one as given."""
    C = np.asarray(C, dtype=float)
    if C.ndim == 3:
        return linalg.block_diag(*C)
    return C


def block_least_squares(A, b, C, *, what: str = "a posture") -> BlockFit:
    """Solve ``A_i x ≈ b_i`` (A: (M, 3, p), b: (M, 3)) by generalized least squares.

    ``C`` is the covariance of the b's: per block (M, 3, 3), or joint (3M, 3M) when the
    blocks share an error (the same array calibration in every posture).
    """
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    M, _, p = A.shape
    C = joint_covariance(C)
    if C.shape != (3 * M, 3 * M):
        raise InputError(f"A covariance for {M} blocks must be (M, 3, 3) or (3M, 3M).")
    W = _inverse_covariance(C, what)
    A2 = A.reshape(3 * M, p)
    AtW = A2.T @ W
    normal = AtW @ A2
    scale = 1.0 / np.sqrt(np.diag(normal))
    eig = np.linalg.eigvalsh(normal * np.outer(scale, scale))
    condition = float(eig[-1] / eig[0]) if eig[0] > 0 else float("inf")
    if not np.isfinite(condition) or condition > 1e12:
        raise GeometryError(
            f"The {M} block(s) do not determine the {p} unknowns (normal matrix condition "
            f"{condition:.3g}).",
            "Add observations that differ in geometry.",
        )
    covariance = np.linalg.inv(normal)
    estimate = covariance @ (AtW @ b.reshape(-1))
    residuals = (A2 @ estimate - b.reshape(-1)).reshape(M, 3)
    v = residuals.reshape(-1)
    chi2 = float(v @ W @ v)
    Q = C - A2 @ covariance @ A2.T
    statistics = np.zeros(M)
    ranks = np.zeros(M, dtype=int)
    for i in range(M):
        block = slice(3 * i, 3 * i + 3)
        Qi = 0.5 * (Q[block, block] + Q[block, block].T)
        values, vectors = np.linalg.eigh(Qi)
        keep = values > 1e-9 * max(values[-1], np.trace(C[block, block]) / 3.0, 1e-300)
        ranks[i] = int(keep.sum())
        projected = vectors[:, keep].T @ residuals[i]
        statistics[i] = float(np.sum(projected**2 / values[keep]))
    return BlockFit(estimate, covariance, residuals, chi2, 3 * M - p, statistics, ranks, condition)


def flag_suspect(statistics: np.ndarray, dof: np.ndarray, alpha: float):
    """Critical values per block and the one block that fails worst (data snooping: a bad
    block raises the others' statistics too, so only the worst is named)."""
    critical = np.where(dof > 0, stats.chi2.ppf(1.0 - alpha, np.maximum(dof, 1)), np.inf)
    ratio = np.where(dof > 0, statistics / critical, 0.0)
    worst = int(np.argmax(ratio)) if len(ratio) else 0
    return critical, (worst if len(ratio) and ratio[worst] > 1.0 else None)


# ---------------------------------------------------------------------------- posture sets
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

    Args:
        postures: resection results (their probe points and covariances are used), or an
            (M, 3) array of probe points in mm with ``covariances``: (M, 3, 3) per posture, or
            (3M, 3M) jointly, in mm².
        tx, array: with resection results, the transmitter and the array they were solved
            with. Then the array's calibration error (``position_sigma`` mm per coordinate,
            default ``array.position_sigma``) is propagated into every posture through the
            same Jacobians ``resect`` uses — and since it is one error shared by all postures,
            into their correlation too. Without them only the postures' own (timing)
            covariances count.
        tip_covariance: (3, 3) mm², with resection results: the uncertainty of the probe tip
            in the array frame (:attr:`core.station.probe.ProbeCalibration.offset_covariance`) when
            the array was re-expressed about a calibrated tip. Its error is one offset δ
            shared by every posture, seen as R_i δ, so it spreads postures turned against
            each other and is correlated between them.
        labels: posture names (default "1", "2", ...).
        true_point: a known true value (3,), for deviations in the verification table.
        alpha: significance level of the spread test and of the local posture tests.
        apriori: with resection results, take their a-priori covariances (default: from the
            capture's standard errors; fixed, so the χ² test is exact when the model is right)
            or, when False, the a-posteriori ones (each scaled by a variance factor with only
            2N − 6 degrees of freedom, which makes the test reject too often).

    When the spread test fails, the posture with the worst local test is named as the
    suspect only if the others agree without it; if they do not, the spread is systematic
    (every posture scatters more than its covariance explains — typically an array
    calibration error that was not modelled, 000 §4.2.1) and ``systematic`` is set instead.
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
    sigma_x = 0.0
    if all(isinstance(p, ResectionResult) for p in postures):
        if covariances is not None:
            raise InputError("Resection results carry their own covariances; give none.")
        points = np.array([p.probe for p in postures])
        block = "covariance_apriori" if apriori else "covariance"
        C = linalg.block_diag(*(getattr(p, block)[3:, 3:] for p in postures))
        if (tx is None) != (array is None):
            raise InputError("Give both the transmitter and the array, or neither.")
        if array is not None:
            sigma_x = array.position_sigma if position_sigma is None else float(position_sigma)
            if not (np.isfinite(sigma_x) and sigma_x >= 0):
                raise InputError("position_sigma must be a finite, non-negative length in mm.")
            if sigma_x > 0:
                gains = np.vstack([posture_array_gain(tx, array, p)[3:] for p in postures])
                C = C + sigma_x**2 * gains @ gains.T
        if tip_covariance is not None:
            tip = np.asarray(tip_covariance, dtype=float)
            if tip.shape != (3, 3) or not np.all(np.isfinite(tip)):
                raise InputError("tip_covariance must be a finite (3, 3) covariance in mm².")
            turns = np.vstack([p.rotation for p in postures])  # (3M, 3): R_i stacked
            C = C + turns @ tip @ turns.T
    else:
        if tx is not None or array is not None or tip_covariance is not None:
            raise InputError(
                "The array's and the tip's errors can only be modelled for resection results."
            )
        points = np.asarray(postures, dtype=float)
        if covariances is None:
            raise InputError("Probe points need their covariances, (M, 3, 3) or (3M, 3M).")
        C = np.asarray(covariances, dtype=float)
    M = len(points)
    if points.shape != (M, 3) or C.shape not in ((M, 3, 3), (3 * M, 3 * M)):
        raise InputError(
            f"Postures must be (M, 3) points with (M, 3, 3) or (3M, 3M) covariances; got "
            f"{points.shape} and {C.shape}."
        )
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(C))):
        raise InputError("Posture points or covariances contain NaN or infinity.")
    C = joint_covariance(C)
    labels = tuple(labels) if labels is not None else tuple(str(i + 1) for i in range(M))
    if len(labels) != M:
        raise InputError(f"{len(labels)} labels for {M} postures.")
    truth = None
    if true_point is not None:
        truth = np.asarray(true_point, dtype=float).reshape(3).copy()
        if not np.all(np.isfinite(truth)):
            raise InputError("The true point contains NaN or infinity.")

    identity = np.broadcast_to(np.eye(3), (M, 3, 3))
    fit = block_least_squares(identity, points, C)
    dof = fit.dof
    p_value = float(stats.chi2.sf(fit.chi2, dof)) if dof else 1.0
    consistent = bool(dof == 0 or p_value >= alpha)
    critical, suspect = flag_suspect(fit.test_statistics, fit.test_dof, alpha)
    systematic = False
    if not consistent and M >= 3:
        keep = [i for i in range(M) if i != suspect] if suspect is not None else list(range(M))
        rows = np.concatenate([np.arange(3 * i, 3 * i + 3) for i in keep])
        rest = block_least_squares(identity[keep], points[keep], C[np.ix_(rows, rows)])
        if stats.chi2.sf(rest.chi2, rest.dof) < alpha:
            suspect, systematic = None, True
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


def posture_array_gain(tx: Transmitter, array: ReceiverArray, result: ResectionResult):
    """(6, 3N): how a solved posture's pose moves per millimetre of receiver-position error,
    with the observations and sigmas that solve actually used."""
    observed = np.isfinite(result.residuals)
    sensitivity = _pose_sensitivity(
        tx, array, result.rotation, result.translation, result.sigma, observed
    )
    if sensitivity is None:
        raise GeometryError("A posture has fewer than 3 receivers; its array error is undefined.")
    return sensitivity.array_gain


# ---------------------------------------------------------------------------- the advisor
@dataclass(frozen=True, eq=False)
class PostureSuggestion:
    """One orientation change the crew could make next, and what it would give.

    ``rotation`` and ``translation`` are the suggested pose ``tx_from_array`` (the probe
    stays on the spot); ``predicted_covariance`` is that of the point (or the probe offset)
    once this posture is added, ``predicted_std_mm`` its root trace.
    """

    description: str
    axis_tx: np.ndarray
    angle_deg: float
    rotation: np.ndarray
    translation: np.ndarray
    predicted_covariance: np.ndarray
    predicted_std_mm: float
    improvement: float


@dataclass(frozen=True, eq=False)
class PostureAdvice:
    """The advisor's answer to "how many postures are enough, and which one next?".

    Attributes:
        target: "point" (the measured point, tx frame) or "probe" (the probe offset of a
            probe calibration, array frame).
        current_covariance: (3, 3) predicted covariance with the postures so far (mm²),
            with ``timing_part`` and ``array_part`` (from the array's calibration error,
            which is the same in every posture and so averages out only by turning the array).
        current_std_mm: root trace of the current covariance (inf: not yet determined).
        suggestions: candidate next postures, best first.
        plan_std_mm: predicted root trace after adding 1, 2, … postures, each time the best
            suggestion around the previous one (greedy).
        postures_needed: how many more postures reach ``target_mm`` (0 if already there),
            or None when the plan does not reach it (or no target was given).
    """

    target: str
    current_covariance: np.ndarray
    timing_part: np.ndarray
    array_part: np.ndarray
    current_std_mm: float
    suggestions: tuple[PostureSuggestion, ...]
    plan_std_mm: tuple[float, ...]
    postures_needed: int | None
    target_mm: float | None

    @property
    def best(self) -> PostureSuggestion | None:
        return self.suggestions[0] if self.suggestions else None

    def summary(self) -> str:
        """Two or three sentences for the crew."""
        what = "point" if self.target == "point" else "probe offset"
        if np.isfinite(self.current_std_mm):
            text = f"Predicted {what} uncertainty now: {self.current_std_mm:.2f} mm (3D, 1σ)."
        else:
            text = f"The {what} is not determined by these postures yet."
        if self.best is not None:
            text += f" Next: {self.best.description} (→ {self.best.predicted_std_mm:.2f} mm)."
        if self.target_mm is not None:
            if self.postures_needed == 0:
                text += f" The target of {self.target_mm:g} mm is reached."
            elif self.postures_needed is not None:
                text += (
                    f" About {self.postures_needed} more posture(s) reach {self.target_mm:g} mm."
                )
            else:
                text += (
                    f" {len(self.plan_std_mm)} more postures would not reach "
                    f"{self.target_mm:g} mm; the array calibration limits it."
                )
        return text


@dataclass(frozen=True)
class _Sensitivity:
    cov_timing: np.ndarray  # (6, 6) pose covariance from angle noise
    array_gain: np.ndarray  # (6, 3N) pose error per receiver-position error


def _pose_sensitivity(tx, array, R, T, angle_sigma, observed=None) -> _Sensitivity | None:
    """How a posture's pose estimate responds to angle noise and to receiver-position errors
    (the same linearization and weights ``resect`` uses). ``angle_sigma`` is a scalar or
    (N, 2); ``observed`` (N, 2) says which angles were used (default: all the fans reach).
    None when fewer than 3 receivers are swept by both fans."""
    P = array.in_frame(R, T)
    theta, dtheta = tx.angle_jacobian(P)
    used = np.isfinite(theta) if observed is None else observed & np.isfinite(theta)
    if used.all(axis=1).sum() < 3:
        return None
    sigma = np.broadcast_to(np.asarray(angle_sigma, dtype=float), theta.shape)
    Rx = array.positions @ R.T
    J = np.concatenate([dtheta @ skew(-Rx), dtheta], axis=2)  # (N, 2, 6)
    J = (J / np.where(used, sigma, 1.0)[..., None])[used]
    normal = J.T @ J
    try:
        cov = np.linalg.inv(normal)
    except np.linalg.LinAlgError:
        return None
    # An error δx_k in receiver k's calibrated position moves its angles by (∂θ/∂P) R δx_k.
    N = len(array)
    G = np.zeros((N, 2, N, 3))
    G[np.arange(N), :, np.arange(N), :] = dtheta @ R
    G = (G / np.where(used, sigma, 1.0)[..., None, None])[used].reshape(-1, 3 * N)
    return _Sensitivity(cov, cov @ J.T @ G)


def _predict(target, sens, rotations, position_sigma, probe_offset, weighting):
    """Predicted (total, timing, array) covariance of the point or the probe offset."""
    if target == "point":
        maps = [np.hstack([np.zeros((3, 3)), np.eye(3)]) for _ in sens]  # the probe = T
        A = [np.eye(3) for _ in sens]
    else:
        maps = [np.hstack([-skew(R @ probe_offset), np.eye(3)]) for R in rotations]
        A = [np.hstack([R, -np.eye(3)]) for R in rotations]
    timing = linalg.block_diag(*(L @ s.cov_timing @ L.T for L, s in zip(maps, sens, strict=True)))
    gain = np.vstack([L @ s.array_gain for L, s in zip(maps, sens, strict=True)])
    A = np.vstack(A)
    if weighting == "joint":  # as combine_postures / calibrate_probe given tx and array
        W = np.linalg.inv(timing + position_sigma**2 * gain @ gain.T)
    else:  # as they weight without the array: by timing alone
        W = np.linalg.inv(timing)
    normal = A.T @ W @ A
    if np.linalg.cond(normal) > 1e12:
        inf = np.full((3, 3), np.inf)
        return inf, inf, inf
    B = np.linalg.solve(normal, A.T @ W)
    timing_cov = B @ timing @ B.T
    array_gain = B @ gain
    array_cov = position_sigma**2 * array_gain @ array_gain.T
    # The unknowns are q (point) or (p, q) (probe): either way the first three are wanted.
    timing_cov, array_cov = timing_cov[:3, :3], array_cov[:3, :3]
    return timing_cov + array_cov, timing_cov, array_cov


def _describe(axis_kind: str, signed_angle: float, R_before, R_after, top, toward_tx, left):
    a = abs(np.degrees(signed_angle))
    if axis_kind == "up":
        sense = "counter-clockwise" if signed_angle > 0 else "clockwise"
        return f"turn the array {a:.0f}° {sense} (seen from above) about the vertical"
    if axis_kind == "handle":
        return f"roll the array {a:.0f}° about its own long axis"
    moved = R_after @ top - R_before @ top
    if axis_kind == "side":
        where = "toward" if moved @ toward_tx > 0 else "away from"
        return f"lean the array {a:.0f}° {where} the transmitter"
    side = "left" if moved @ left > 0 else "right"
    return f"lean the array {a:.0f}° to the {side} (seen from the transmitter)"


def advise_postures(
    tx: Transmitter,
    array: ReceiverArray,
    postures,
    *,
    target: Literal["point", "probe"] = "point",
    angle_sigma: float | None = None,
    position_sigma: float | None = None,
    probe_offset=None,
    angles_deg: Sequence[float] = (15.0, 30.0),
    target_mm: float | None = None,
    max_extra: int = 8,
    weighting: Literal["joint", "timing"] = "joint",
) -> PostureAdvice:
    """Predict the uncertainty the postures so far give, and which orientation change helps
    most (beyond the papers: "how many postures are enough?").

    The prediction is first-order, from the same Jacobians ``resect`` uses: each posture's
    pose error is driven by angle noise — for a solved posture the observations and sigmas it
    was solved with; for a pose and for the candidates ``angle_sigma`` (rad per averaged
    angle; default the median of the solved postures' sigmas), independent between
    postures — and by the array's calibration error
    (``position_sigma`` mm per coordinate, default ``array.position_sigma`` — the *same*
    error in every posture, so it shrinks only as far as different orientations decorrelate
    it). Postures are combined as :func:`combine_postures` and
    :func:`core.station.probe.calibrate_probe` combine them: given the transmitter and the array,
    by generalized least squares with that shared error (``weighting="joint"``), else by
    their timing covariances alone (``"timing"`` — then a posture can even make it worse).

    Candidate next postures pivot the array about the probe tip, starting from the latest
    posture: lean toward / away from the transmitter, lean left / right, turn about the
    vertical, roll about the array's own axis, each by every angle of ``angles_deg``.
    Candidates that put a receiver beyond the fans' reach are skipped.

    Args:
        postures: resection results or poses (anything with ``.rotation`` and
            ``.translation``: ``tx_from_array``).
        target: "point" for a measured point; "probe" for a probe calibration, where the
            array frame is the uncalibrated one and ``probe_offset`` (default: from
            :func:`core.station.probe.calibrate_probe` when it can solve, else the frame origin) is
            the tip in it.
        target_mm: desired root-trace uncertainty; the answer says how many more postures
            reach it, following the greedy plan up to ``max_extra``.
    """
    if target not in ("point", "probe"):
        raise InputError(f"Unknown advisor target {target!r}; use 'point' or 'probe'.")
    if weighting not in ("joint", "timing"):
        raise InputError(f"Unknown weighting {weighting!r}; use 'joint' or 'timing'.")
    if angle_sigma is None:
        sigmas = [
            p.sigma[np.isfinite(p.residuals)] for p in postures if isinstance(p, ResectionResult)
        ]
        angle_sigma = float(np.median(np.concatenate(sigmas))) if sigmas else DEFAULT_SIGMA
    if not (np.isfinite(angle_sigma) and angle_sigma > 0):
        raise InputError("angle_sigma must be a positive angle in rad.")
    sigma_x = array.position_sigma if position_sigma is None else float(position_sigma)
    if not (np.isfinite(sigma_x) and sigma_x >= 0):
        raise InputError("position_sigma must be a finite, non-negative length in mm.")
    if len(postures) == 0:
        raise TooFewObservationsError(
            "The advisor needs at least one captured posture.", "Capture a posture first."
        )
    rotations = [np.asarray(p.rotation, dtype=float) for p in postures]
    translations = [np.asarray(p.translation, dtype=float) for p in postures]
    if target == "probe":
        if probe_offset is None:
            probe_offset = np.zeros(3)
            if len(postures) >= 3 and all(isinstance(p, ResectionResult) for p in postures):
                from core.station.probe import calibrate_probe  # probe builds on this module

                with contextlib.suppress(GeometryError, TooFewObservationsError, InputError):
                    probe_offset = calibrate_probe(postures, min_postures=3).offset
        probe_offset = np.asarray(probe_offset, dtype=float).reshape(3)
    else:
        probe_offset = np.zeros(3)
    tip = np.mean([R @ probe_offset + T for R, T in zip(rotations, translations, strict=True)], 0)

    sens = []
    for posture, R, T in zip(postures, rotations, translations, strict=True):
        if isinstance(posture, ResectionResult):  # the observations and sigmas it was solved with
            s = _pose_sensitivity(tx, array, R, T, posture.sigma, np.isfinite(posture.residuals))
        else:
            s = _pose_sensitivity(tx, array, R, T, angle_sigma)
        if s is None:
            raise GeometryError(
                "A posture has fewer than 3 receivers that the fans reach, so its "
                "uncertainty cannot be predicted.",
                "Check the postures given to the advisor.",
            )
        sens.append(s)

    def root_trace(cov):
        return float(np.sqrt(np.trace(cov))) if np.all(np.isfinite(cov)) else float("inf")

    total, timing, arr = _predict(target, sens, rotations, sigma_x, probe_offset, weighting)
    current = root_trace(total)

    # Axes at the tip, in the tx frame, as the crew sees them from the transmitter.
    horizontal = np.array([tip[0], tip[1], 0.0])
    if np.linalg.norm(horizontal) < 1e-9:
        raise GeometryError("The point lies on the transmitter's axis; no advice possible.")
    toward_tx = -horizontal / np.linalg.norm(horizontal)
    up = np.array([0.0, 0.0, 1.0])
    side = np.cross(up, -toward_tx)  # horizontal, perpendicular to the line of sight
    left = side  # seen from the transmitter looking along −toward_tx, ẑ × that is the left
    centroid = array.positions.mean(axis=0) - probe_offset
    top = centroid / np.linalg.norm(centroid)  # tip → receivers, in the array frame

    def candidates(R_base):
        handle = R_base @ top
        for kind, axis in (("side", side), ("sight", -toward_tx), ("up", up), ("handle", handle)):
            for degrees in angles_deg:
                for sign in (1.0, -1.0):
                    angle = sign * np.radians(degrees)
                    R_new = matrix_from_rotvec(axis * angle) @ R_base
                    T_new = tip - R_new @ probe_offset
                    s = _pose_sensitivity(tx, array, R_new, T_new, angle_sigma)
                    if (
                        s is None
                        or not np.isfinite(
                            tx.predict_angles(array.in_frame(R_new, T_new), unreachable="nan")
                        ).all()
                    ):
                        continue
                    text = _describe(kind, angle, R_base, R_new, top, toward_tx, left)
                    yield text, axis, degrees, R_new, T_new, s

    def ranked(R_base, sens_now, rotations_now, reference):
        out = []
        for text, axis, degrees, R_new, T_new, s in candidates(R_base):
            cov, _, _ = _predict(
                target, [*sens_now, s], [*rotations_now, R_new], sigma_x, probe_offset, weighting
            )
            std = root_trace(cov)
            gain = (1.0 - std / reference) if np.isfinite(reference) else 1.0
            out.append(
                PostureSuggestion(
                    text, axis.copy(), float(degrees), R_new, T_new, cov, std, float(gain)
                )
            )
        out.sort(key=lambda s: s.predicted_std_mm)
        return out

    suggestions = ranked(rotations[-1], sens, rotations, current)

    # Greedy plan: add the best suggestion around the latest posture, again and again.
    plan = []
    plan_sens, plan_rot = list(sens), list(rotations)
    base = rotations[-1]
    reference = current
    for _ in range(max_extra):
        options = ranked(base, plan_sens, plan_rot, reference)
        if not options:
            break
        best = options[0]
        plan_rot.append(best.rotation)
        plan_sens.append(_pose_sensitivity(tx, array, best.rotation, best.translation, angle_sigma))
        base = best.rotation
        reference = best.predicted_std_mm
        plan.append(best.predicted_std_mm)
    needed = None
    if target_mm is not None:
        if current <= target_mm:
            needed = 0
        else:
            reached = [i + 1 for i, std in enumerate(plan) if std <= target_mm]
            needed = reached[0] if reached else None
    return PostureAdvice(
        target=target,
        current_covariance=total,
        timing_part=timing,
        array_part=arr,
        current_std_mm=current,
        suggestions=tuple(suggestions),
        plan_std_mm=tuple(plan),
        postures_needed=needed,
        target_mm=target_mm,
    )
