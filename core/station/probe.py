"""Probe calibration: where the probe tip sits in the array frame.

The crew rests the probe tip in a fixed nest and tilts and turns the array through at least
four postures (000 §4.1: "keeping the probe in contact with a fixed target point and changing
the posture of the receiver array multiple times"). Each posture's resection gives
``tx_from_array = (R_i, T_i)``; the tip ``p`` (array frame) and the nest ``q`` (tx frame)
satisfy ``R_i p + T_i = q`` for every posture — linear in (p, q):

    [R_i  −I] [p; q] = −T_i.

:func:`calibrate_probe` solves it by ordinary least squares, then — by default — by weighted
least squares with each posture's equation weighted by the covariance of ``R_i p + T_i``
propagated from the resection covariance (rotation block via ∂(R p)/∂ε = −[R p]×), iterated
because that covariance depends on p. It reports the residual per posture, the RMS, a
chi-square test of the fit and a local test that names a posture that disagrees (the tip
slipped), and refuses postures too similar to locate the tip — rotations about a single axis
leave the tip free along that axis.

:meth:`ProbeCalibration.calibrated_array` then re-expresses the receivers in the 000 Table 2
frame: origin at the tip, z from P0 through the tip, x through P1.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import linalg, stats

from core.errors import GeometryError, InputError, TooFewObservationsError
from core.geometry.rotations import skew
from core.instruments.array import ReceiverArray, table2_frame
from core.instruments.transmitter import Transmitter
from core.station.block_fit import (
    DEFAULT_ALPHA,
    block_least_squares,
    flag_suspect,
    posture_test_notes,
    suspect_or_systematic,
)
from core.station.resection import ResectionResult
from core.station.sensitivity import modelled_array_sigma, posture_array_gain
from core.stats.diagnostics import SolveDiagnostics, chi2_tail

#: Largest plausible distance of a posture's probe from the transmitter, mm (10 km). A
#: rotary-laser transmitter reaches tens of metres; a translation beyond this is a unit or
#: file error, and the solve would fail later with a misleading geometry message.
MAX_TRANSLATION_MM = 1e7

#: Largest accepted condition number of the unweighted design [R_i  −I]. It grows as
#: ≈ 2 / (rotation spread in rad): 50 is about 2.3° of spread about the weakest axis.
DEFAULT_MAX_CONDITION = 50.0


@dataclass(frozen=True, eq=False)
class ProbeCalibration:
    """The probe tip in the array frame and the nest in the tx frame, with diagnostics.

    Attributes:
        offset: (3,) tip in the array frame, mm. pivot: (3,) nest point in the tx frame, mm.
        covariance: (6, 6) of (offset, pivot), mm², propagated from the postures'
            covariances (weighted) or from the residual scatter (unweighted).
        residuals: (M, 3) ``R_i p + T_i − q`` per posture in the tx frame, mm;
            residual_norms (M,); rms_mm: their root mean square.
        chi2, dof, p_value, variance_factor, consistent: the test of the fit (χ²(3M − 6)).
        test_statistics, critical_values, suspect: the local test per posture (χ²); the
            suspect is named only when the other postures agree without it.
        systematic: the fit test fails and no single posture explains it (an array error
            that was not modelled, or a nest that moved).
        condition_number: of the unweighted design; rotation_spread_deg: RMS rotation of the
            postures about their weakest axis; weakest_axis: that axis in the array frame.
        weighted: whether the postures' covariances weighted the solution; iterations.
    """

    offset: np.ndarray
    pivot: np.ndarray
    covariance: np.ndarray
    residuals: np.ndarray
    residual_norms: np.ndarray
    rms_mm: float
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
    condition_number: float
    rotation_spread_deg: float
    weakest_axis: np.ndarray
    weighted: bool
    iterations: int
    #: False when the reweighting stopped at ``max_iterations`` still moving (files written
    #: before this field was kept hold only converged calibrations).
    converged: bool = True

    @property
    def diagnostics(self) -> SolveDiagnostics:
        suspect = None if self.suspect is None else str(self.suspect + 1)
        notes = posture_test_notes(suspect, self.systematic)
        return SolveDiagnostics(
            self.converged,
            self.iterations,
            self.variance_factor,
            self.dof,
            chi2_tail(self.chi2, self.dof),
            self.alpha,
            notes,
        )

    def summary(self) -> str:
        """One line for logs: the tip ± σ and how the solve went."""
        std = np.sqrt(np.diag(self.offset_covariance))
        return (
            f"probe tip ({self.offset[0]:.3f}, {self.offset[1]:.3f}, {self.offset[2]:.3f}) mm "
            f"± ({std[0]:.3f}, {std[1]:.3f}, {std[2]:.3f}) mm from {self.posture_count} "
            f"postures; {self.diagnostics.summary()}"
        )

    @property
    def posture_count(self) -> int:
        return len(self.residuals)

    @property
    def offset_covariance(self) -> np.ndarray:
        return self.covariance[:3, :3]

    @property
    def pivot_covariance(self) -> np.ndarray:
        return self.covariance[3:, 3:]

    @property
    def offset_std(self) -> np.ndarray:
        return np.sqrt(np.diag(self.offset_covariance))

    @property
    def pivot_std(self) -> np.ndarray:
        return np.sqrt(np.diag(self.pivot_covariance))

    def table2_from_measured(
        self, array: ReceiverArray, *, z_from: int = 0, x_through: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(R, t)`` taking the array frame the postures were solved in to the 000 Table 2
        frame of the calibrated array: ``x_table2 = R @ x + t``."""
        return table2_frame(array.positions, self.offset, z_from, x_through)

    def calibrated_array(
        self,
        array: ReceiverArray,
        *,
        z_from: int = 0,
        x_through: int = 1,
        position_sigma: float | None = None,
    ) -> ReceiverArray:
        """The array re-expressed in the 000 Table 2 frame with the probe at the origin.

        ``array`` is the one the postures were solved with. The tip's own uncertainty
        (``offset_covariance``) moves every receiver alike in the new frame; it is reported
        here, not folded into ``position_sigma`` (default: the array's).
        """
        return ReceiverArray.from_measured(
            array.positions,
            self.offset,
            array.names,
            z_from=z_from,
            x_through=x_through,
            position_sigma=array.position_sigma if position_sigma is None else position_sigma,
        )


def _design(rotations: np.ndarray) -> np.ndarray:
    M = len(rotations)
    A = np.empty((M, 3, 6))
    A[:, :, :3] = rotations
    A[:, :, 3:] = -np.eye(3)
    return A


def _spread(rotations: np.ndarray) -> tuple[float, np.ndarray]:
    """RMS rotation (rad) of the postures about their weakest axis, and that axis (array
    frame): the smallest eigenpair of Σ (R_i − R̄)ᵀ(R_i − R̄) / M, whose value is that
    spread squared for small rotations."""
    centred = rotations - rotations.mean(axis=0)
    S = np.einsum("mki,mkj->ij", centred, centred) / len(rotations)
    values, vectors = np.linalg.eigh(S)
    return float(np.sqrt(max(values[0], 0.0))), vectors[:, 0]


def _check_arguments(min_postures, max_condition, alpha, max_iterations) -> None:
    """Refuse settings the solve cannot honour, naming the argument (not a NumPy error
    later, nor a test that silently never rejects)."""
    if not _is_integer(min_postures) or min_postures < 3:
        raise InputError(
            f"min_postures must be an integer of at least 3; got {min_postures!r}.",
            "Three postures fix the tip; use 4 or more to check it.",
        )
    if not _is_integer(max_iterations) or max_iterations < 1:
        raise InputError(
            f"max_iterations must be a positive integer; got {max_iterations!r}.",
            "The weighted solve needs at least one iteration; 20 is the default.",
        )
    if not (isinstance(max_condition, int | float) and max_condition >= 1):
        raise InputError(
            f"max_condition must be a number of at least 1; got {max_condition!r}.",
            f"The default is {DEFAULT_MAX_CONDITION:g}.",
        )
    if not (isinstance(alpha, int | float) and 0.0 < alpha < 0.5):
        raise InputError(
            f"alpha, the significance level of the tests, must lie in (0, 0.5); got {alpha!r}.",
            f"The default is {DEFAULT_ALPHA:g}; a NaN or out-of-range alpha would switch the "
            "tests off.",
        )


def _is_integer(value) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def calibrate_probe(
    postures: Sequence[ResectionResult],
    *,
    tx: Transmitter | None = None,
    array: ReceiverArray | None = None,
    position_sigma: float | None = None,
    weighted: bool = True,
    apriori: bool = True,
    min_postures: int = 4,
    max_condition: float = DEFAULT_MAX_CONDITION,
    alpha: float = DEFAULT_ALPHA,
    max_iterations: int = 20,
) -> ProbeCalibration:
    """Solve the probe offset (array frame) and the nest point (tx frame) from postures.

    With the tip in one nest, every posture ``(R_i, T_i)`` satisfies ``R_i p + T_i = q``:
    linear in the tip ``p`` (array frame) and the nest ``q`` (transmitter frame), solved by
    weighted block least squares with a χ² test of the fit and a local test per posture.

    Parameters
    ----------
    postures : sequence of ResectionResult
        Resection results (as :func:`core.station.resection.resect` returns them) of the
        array with its tip in one nest.
    tx, array : Transmitter, ReceiverArray, optional
        The transmitter and the (uncalibrated) array the postures were solved with. Then the
        array's calibration error (``position_sigma`` mm per coordinate, default
        ``array.position_sigma``), one error shared by every posture, enters the weights and
        the covariance — correlations between postures included.
    position_sigma : float, optional
        The array's calibration error to model instead of the array's own, mm.
    weighted : bool
        Weight each posture by the propagated covariance of ``R_i p + T_i`` (default);
        False gives the plain least-squares solution.
    apriori : bool
        Weight by the resections' a-priori covariances (default: from the capture's
        standard errors, fixed, so the χ² test means what it says) or, when False, by their
        a-posteriori ones (each scaled by a variance factor of only 2N − 6 degrees of
        freedom: noisy weights, and a test that rejects too often).
    min_postures : int
        Fewest postures accepted (3 determine the tip; 4, the default, leave redundancy to
        check it).
    max_condition : float
        Refuse postures whose design is worse conditioned than this.
    alpha : float
        Significance level of the fit test and the local posture tests.
    max_iterations : int
        Bound on the reweighting (the weights depend on the tip being solved for).

    Returns
    -------
    ProbeCalibration
        Tip and nest with their covariance, residuals per posture, the tests and the
        solve's ``diagnostics``.

    Raises
    ------
    TooFewObservationsError, GeometryError, InputError
        Too few postures, postures turned too little to determine the tip, bad options.

    Examples
    --------
    The four 000 Table 3 postures on the nest, the array already calibrated (tip at 0):

    >>> import numpy as np
    >>> from core.scenes.seed000 import (
    ...     seed000_array, seed000_nest_postures, seed000_transmitter, simulate_angles)
    >>> from core.station.resection import resect
    >>> tx, array = seed000_transmitter(), seed000_array()
    >>> _, poses = seed000_nest_postures()
    >>> rng = np.random.default_rng(0)
    >>> solved = [resect(tx, array, simulate_angles(tx, array, p, rng, sigma=2e-6), sigma=2e-6)
    ...           for p in poses]
    >>> calibration = calibrate_probe(solved, tx=tx, array=array)
    >>> bool(np.all(np.abs(calibration.offset) < 0.2)), calibration.consistent, calibration.dof
    (True, True, 6)
    """
    _check_arguments(min_postures, max_condition, alpha, max_iterations)
    R, T, Sigma = _pose_arrays(postures, min_postures, apriori)
    M = len(R)
    sigma_x, gains = _shared_array_error(postures, tx, array, position_sigma)
    A = _design(R)
    b = -T
    condition, spread, axis = _checked_spread(A, R, max_condition)

    x = np.linalg.lstsq(A.reshape(-1, 6), b.reshape(-1), rcond=None)[0]
    iterations, converged = 0, True
    if weighted:
        fit, C, iterations, converged = _reweighted_fit(
            A, b, R, x, Sigma, gains, sigma_x, max_iterations
        )
    else:
        residuals = (A @ x - b).reshape(-1)
        dof = 3 * M - 6
        scatter = float(residuals @ residuals / dof) if dof > 0 else 1.0
        C = np.broadcast_to(np.eye(3) * max(scatter, 1e-300), (M, 3, 3))
        fit = block_least_squares(A, b, C, what="a posture's tip equation")

    p_value = float(stats.chi2.sf(fit.chi2, fit.dof)) if fit.dof > 0 else 1.0
    consistent = bool(fit.dof == 0 or p_value >= alpha)
    critical, suspect = flag_suspect(fit.test_statistics, fit.test_dof, alpha)
    systematic = False
    if not consistent and M >= 4 and weighted:
        suspect, systematic = suspect_or_systematic(A, b, C, suspect, alpha)
    norms = np.linalg.norm(fit.residuals, axis=1)
    return ProbeCalibration(
        offset=fit.estimate[:3].copy(),
        pivot=fit.estimate[3:].copy(),
        covariance=fit.covariance,
        residuals=fit.residuals,
        residual_norms=norms,
        rms_mm=float(np.sqrt(np.mean(norms**2))),
        chi2=fit.chi2,
        dof=fit.dof,
        p_value=p_value,
        variance_factor=fit.chi2 / fit.dof if fit.dof > 0 else float("nan"),
        consistent=consistent,
        test_statistics=fit.test_statistics,
        critical_values=critical,
        suspect=suspect,
        systematic=systematic,
        alpha=alpha,
        condition_number=condition,
        rotation_spread_deg=float(np.degrees(spread)),
        weakest_axis=axis,
        weighted=weighted,
        iterations=iterations,
        converged=converged,
    )


def _pose_arrays(postures, min_postures: int, apriori: bool):
    """(R, T, Σ) of the postures as arrays, checked: enough of them, finite, plausible."""
    postures = list(postures)
    if not all(isinstance(p, ResectionResult) for p in postures):
        raise InputError("calibrate_probe() takes a list of resection results.")
    M = len(postures)
    if min_postures > M:
        raise TooFewObservationsError(
            f"Probe calibration needs at least {min_postures} postures; {M} given.",
            "Tilt and turn the array with the tip in the nest and capture more postures.",
        )
    R = np.array([p.rotation for p in postures])
    T = np.array([p.translation for p in postures])
    block = "covariance_apriori" if apriori else "covariance"
    Sigma = np.array([getattr(p, block) for p in postures])
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(T)) and np.all(np.isfinite(Sigma))):
        raise InputError("A posture's pose or covariance contains NaN or infinity.")
    distance = np.linalg.norm(T, axis=1)
    if np.any(distance > MAX_TRANSLATION_MM):
        worst = int(np.argmax(distance))
        raise InputError(
            f"postures[{worst}].translation puts the probe {distance[worst] / 1e6:.3g} km from "
            f"the transmitter; at most {MAX_TRANSLATION_MM / 1e6:g} km is plausible.",
            "Translations are in millimetres: check the units of the resection inputs.",
        )
    return R, T, Sigma


def _shared_array_error(postures, tx, array, position_sigma):
    """(σ_x mm, per-posture gains (M, 6, 3N) or None): the array's calibration error, one
    error shared by every posture, and how it moves each posture's pose."""
    sigma_x = modelled_array_sigma(tx, array, position_sigma)
    if sigma_x == 0:
        return sigma_x, None
    return sigma_x, np.array([posture_array_gain(tx, array, p) for p in postures])


def _checked_spread(A: np.ndarray, R: np.ndarray, max_condition: float):
    """(condition number, rotation spread rad, weakest axis) of the postures' design;
    refused when the postures turn too little to locate the tip."""
    singular = np.linalg.svd(A.reshape(-1, 6), compute_uv=False)
    condition = float(singular[0] / singular[-1]) if singular[-1] > 0 else float("inf")
    spread, axis = _spread(R)
    if not condition <= max_condition:
        raise GeometryError(
            f"The {len(R)} postures are too similar to locate the probe tip: they differ by "
            f"only {np.degrees(spread):.1f}° (RMS) in rotation about the array axis "
            f"({axis[0]:.2f}, {axis[1]:.2f}, {axis[2]:.2f}) — condition number "
            f"{condition:.3g}, limit {max_condition:g}.",
            "Tilt the array by 15° or more between postures in different directions (toward "
            "and away from the transmitter, left and right), not only about one axis.",
        )
    return condition, spread, axis


def _reweighted_fit(A, b, R, x, Sigma, gains, sigma_x: float, max_iterations: int):
    """Block least squares weighted by the propagated covariance of each ``R_i p + T_i``,
    which depends on the tip p being solved for: iterated to a fixed point. Returns (fit,
    the equations' covariance, iterations, converged)."""
    M = len(R)
    for iterations in range(1, max_iterations + 1):
        L = np.zeros((M, 3, 6))
        L[:, :, :3] = -skew(R @ x[:3])
        L[:, :, 3:] = np.eye(3)
        C = L @ Sigma @ np.swapaxes(L, 1, 2)
        if gains is not None:  # the shared array error, correlating the postures
            equation_gain = (L @ gains).reshape(3 * M, -1)
            C = linalg.block_diag(*C) + sigma_x**2 * equation_gain @ equation_gain.T
        fit = block_least_squares(A, b, C, what="a posture's tip equation")
        change = np.abs(fit.estimate - x).max()
        x = fit.estimate
        if change <= 1e-9 * (1.0 + np.abs(x).max()):
            return fit, C, iterations, True
    return fit, C, max_iterations, False
