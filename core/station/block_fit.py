"""The weighted block least squares behind measured points and the probe calibration.

Both are linear equations in blocks of three with a full 3 × 3 covariance per block: a
point from its postures (:func:`core.station.postures.combine_postures`), the probe tip and
the nest from the calibration postures (:func:`core.station.probe.calibrate_probe`). This
module solves them (:func:`block_least_squares`) and names the block that disagrees
(:func:`flag_suspect`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg, stats

from core.errors import GeometryError, InputError
from core.stats.conditioning import MAX_CONDITION

#: Significance level of the posture tests. Postures are few and cheap to repeat, so a
#: disagreeing one is better flagged at 1 % than missed.
DEFAULT_ALPHA = 0.01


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
    if not np.isfinite(condition) or condition > MAX_CONDITION:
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


def suspect_or_systematic(A, b, C, suspect: int | None, alpha: float):
    """(suspect, systematic) of a block fit that failed its global test: the worst block is
    named only if the others agree without it; when they do not, no single block explains
    the misfit and it is systematic (for postures typically an unmodelled array error, 000
    §4.2.1). ``C`` is the blocks' covariance, (M, 3, 3) or (3M, 3M)."""
    M = len(A)
    keep = [i for i in range(M) if i != suspect] if suspect is not None else list(range(M))
    rows = np.concatenate([np.arange(3 * i, 3 * i + 3) for i in keep])
    rest = block_least_squares(A[keep], b[keep], joint_covariance(C)[np.ix_(rows, rows)])
    if stats.chi2.sf(rest.chi2, rest.dof) < alpha:
        return None, True
    return suspect, False


def posture_test_notes(suspect_label: str | None, systematic: bool) -> tuple[str, ...]:
    """What the local tests of a block fit say, in words, for a result's diagnostics."""
    notes = []
    if suspect_label is not None:
        notes.append(f"Posture {suspect_label} disagrees with the others.")
    if systematic:
        notes.append("The postures disagree and no single posture explains it.")
    return tuple(notes)
