"""Single-station resection: the pose of a receiver array from one transmitter's scan angles.

Unknown: ``tx_from_array = (R, T)``; receiver k sits at ``P_k = R x_k + T`` in the tx frame
and the probe tip (array origin) at ``T``. Observations: scan angles θ_kj (k receivers,
j = 1, 2 planes), NaN where a receiver saw nothing.

* Initial estimate, never a user guess: the linear 12-unknown solution of 000 eqs 14–20 when
  at least 6 non-coplanar receivers saw both fans, otherwise a ray-based one (P3P on the
  receivers' bearing lines, :func:`_p3p_depths`) that works from 3 receivers and for coplanar
  arrays.
* Refinement (default, ``method="so3"``): maximum likelihood for timing noise — residuals in
  the angle domain, ``(θ_measured − θ_predicted(P)) / σ`` — over a rotation parametrized on
  SO(3) as ``R = exp([δ]×) R0``, by Levenberg–Marquardt with an analytic Jacobian: MINPACK's
  lmder, as ``scipy.optimize.least_squares(method="lm")`` runs it (called through ``leastsq``,
  see :func:`_refine_so3`). R is orthonormal by construction.
* ``method="paper"``: 000's own formulation for comparison — 12 unknowns (r1…r9, t1…t3),
  point-to-plane distances (eq 10) and the orthogonality penalty μ Σ f_m² (eqs 12–13).

Covariances are 6×6 over (rotation, translation) where the rotation part is a left
perturbation in the tx frame (rad) and the translation part in mm.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from dataclasses import dataclass, replace
from typing import Literal, NamedTuple, NoReturn

import numpy as np
from scipy import optimize, special
from scipy.linalg import lapack

from core.errors import (
    ConvergenceError,
    FieldCalError,
    GeometryError,
    InputError,
    TooFewObservationsError,
)
from core.geometry.rotations import (
    project_to_rotation,
    rodrigues,
    rodrigues_with_jacobian,
    rotvec_from_matrix,
    skew,
)
from core.instruments.array import COPLANAR_RATIO, ReceiverArray
from core.instruments.transmitter import TWO_PI, Transmitter, wrap_angle
from core.stats.diagnostics import SolveDiagnostics
from core.stats.snooping import critical_value

#: Default a-priori standard deviation of one scan angle: 1e-5 rad ≈ 2″, what a 2 s average
#: of a good transmitter gives (003 §6).
DEFAULT_SIGMA = 1e-5

# A residual that cannot be evaluated (a trial pose puts a receiver beyond the fans) is given
# this many sigmas so that the optimizer rejects the step instead of failing.
_UNREACHABLE_PENALTY = 1e6

# [e_x]×, [e_y]×, [e_z]×: a left perturbation ε moves R by Σ_k ε_k [e_k]× R.
_SO3_GENERATORS = skew(np.eye(3))
_IDENTITY = np.eye(3)


@dataclass(frozen=True, eq=False)
class ResectionResult:
    """Pose ``tx_from_array`` of the array with its uncertainty and diagnostics.

    Attributes:
        rotation: (3, 3) R of ``tx_from_array``.
        translation: (3,) T in mm — the probe point in the tx frame.
        covariance: (6, 6) of (rotation left-perturbation [rad], translation [mm]); the
            a-priori one scaled by ``variance_factor`` unless the solve was asked not to.
        covariance_apriori: the same from the given sigma alone.
        residuals: (N, 2) angle residuals θ_measured − θ_predicted in rad (NaN: unobserved).
        residuals_mm: (N, 2) point-to-plane distances in mm (000 eq 10) at the solution.
        normalized_residuals: (N, 2) Baarda w-statistics (a-priori sigma).
        gross_errors: (N,) True for the receiver suspected of a gross error: the one with the
            largest |w| when that exceeds ``critical_value`` (data snooping, one at a time —
            ``reject_gross_errors=True`` removes it and tests again).
        used: (N,) True for receivers that contributed at least one observation.
        sigma: (N, 2) a-priori angle standard deviations used (rad).
        variance_factor: a-posteriori variance factor σ̂0² (1 when the sigma is right).
        redundancy: observations minus unknowns.
        iterations: Jacobian evaluations of the refinement.
        condition_number: of the column-equilibrated Jacobian at the solution.
        method: "so3" or "paper"; initial_method: "linear", "linear, all planes",
            "planar linear" or "p3p".
        orthonormality_error: ‖RᵀR − I‖_F (0 to rounding for "so3").
        critical_value: threshold on |w| (two-sided normal at ``alpha``).
        notes: human-readable remarks (exactly determined poses, false minima avoided,
            rejected receivers, a failed global test and what to do).
        starts_tried: how many starts were refined (1 unless the first solution failed its
            global test; see :func:`resect`).
        rejected_receivers: indices of receivers rejected as gross errors, in order.

    The global test (:attr:`global_test_p`, :attr:`global_test_passed`) and ``alpha`` are
    derived from the stored numbers, so results read from older files have them too.
    """

    rotation: np.ndarray
    translation: np.ndarray
    covariance: np.ndarray
    covariance_apriori: np.ndarray
    residuals: np.ndarray
    residuals_mm: np.ndarray
    normalized_residuals: np.ndarray
    gross_errors: np.ndarray
    used: np.ndarray
    sigma: np.ndarray
    variance_factor: float
    redundancy: int
    iterations: int
    condition_number: float
    method: str
    initial_method: str
    orthonormality_error: float
    critical_value: float
    notes: tuple[str, ...] = ()
    starts_tried: int = 1
    rejected_receivers: tuple[int, ...] = ()
    #: χ² against timing noise and the array's stated calibration error (NaN: the array
    #: states none, or the result predates it) — what the global test judges.
    test_chi2: float = float("nan")

    @property
    def chi2(self) -> float:
        """Weighted sum of squared residuals (a-priori sigma); NaN without redundancy."""
        return self.variance_factor * self.redundancy if self.redundancy > 0 else float("nan")

    @property
    def alpha(self) -> float:
        """Significance level of the tests: the two-sided normal tail of ``critical_value``."""
        return math.erfc(self.critical_value / math.sqrt(2.0))

    @property
    def global_test_p(self) -> float:
        """Probability of a χ² this large or larger with ``redundancy`` degrees of freedom if
        the model and sigmas are right — the timing noise and, when the array states one,
        its calibration error (:attr:`test_chi2`); NaN when the pose is exactly determined."""
        if self.redundancy <= 0 or not math.isfinite(self.variance_factor):
            return float("nan")
        chi2 = self.test_chi2 if math.isfinite(self.test_chi2) else self.chi2
        return float(special.chdtrc(self.redundancy, chi2))

    @property
    def global_test_passed(self) -> bool:
        """``global_test_p ≥ alpha``. An exactly determined pose (redundancy 0) cannot be
        tested and does not pass: nothing vouches for it."""
        p = self.global_test_p
        return bool(math.isfinite(p) and p >= self.alpha)

    @property
    def diagnostics(self) -> SolveDiagnostics:
        """How the solve went (a resection that does not converge raises
        :class:`ConvergenceError`, so a result always converged)."""
        return SolveDiagnostics(
            True,
            self.iterations,
            self.variance_factor,
            self.redundancy,
            self.global_test_p,
            self.alpha,
            self.notes,
        )

    def summary(self) -> str:
        """One line for logs: the probe point ± σ and how the solve went."""
        p, s = self.translation, self.probe_std
        return (
            f"probe ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) mm ± ({s[0]:.3f}, {s[1]:.3f}, "
            f"{s[2]:.3f}) mm from {int(np.isfinite(self.residuals).all(axis=1).sum())} "
            f"receivers ({self.initial_method} start); {self.diagnostics.summary()}"
        )

    @property
    def probe(self) -> np.ndarray:
        """The probe tip (array origin) in the tx frame, mm."""
        return self.translation

    @property
    def probe_covariance(self) -> np.ndarray:
        """(3, 3) covariance of the probe point in mm²."""
        return self.covariance[3:, 3:]

    @property
    def probe_std(self) -> np.ndarray:
        return np.sqrt(np.diag(self.probe_covariance))

    @property
    def rms_rad(self) -> float:
        return float(np.sqrt(np.nanmean(self.residuals**2)))

    @property
    def rms_mm(self) -> float:
        return float(np.sqrt(np.nanmean(self.residuals_mm**2)))

    def receivers_tx(self, array: ReceiverArray) -> np.ndarray:
        return array.in_frame(self.rotation, self.translation)


# ---------------------------------------------------------------------------- validation
def _validate(tx: Transmitter, array: ReceiverArray, angles, sigma):
    if not isinstance(tx, Transmitter):
        raise InputError("resect() needs a Transmitter as its first argument.")
    if not isinstance(array, ReceiverArray):
        raise InputError("resect() needs a ReceiverArray as its second argument.")
    raw = np.asarray(angles)
    if raw.dtype == bool or raw.dtype.kind not in "iuf":
        raise InputError(
            f"angles must be scan angles in radians (numbers); got an array of {raw.dtype}.",
            "Pass the (N, 2) scan angles of the capture, NaN where a fan was not seen.",
        )
    theta = np.array(raw, dtype=float)
    if theta.shape != (len(array.positions), 2):
        raise InputError(
            f"Angles must have shape ({len(array)}, 2) — one (θ1, θ2) row per receiver of the "
            f"array; got {theta.shape}."
        )
    if np.count_nonzero(np.isinf(theta)):
        raise InputError("Scan angles contain infinity.", "Check the capture for corrupt events.")
    observed = ~np.isnan(theta)
    if isinstance(sigma, float | int) or np.ndim(sigma) == 0:
        if not 0.0 < float(sigma) < np.inf:
            raise InputError("Angle sigmas must be positive and finite.")
        sig = np.full(theta.shape, float(sigma))
    else:
        sig = np.empty(theta.shape)
        sig[...] = sigma
        # NaN fails both comparisons; the sigma of an angle nobody observed is never used.
        if not ((sig > 0.0) & (sig < np.inf) | ~observed).all():
            raise InputError("Angle sigmas must be positive and finite.")
    full = observed[:, 0] & observed[:, 1]
    n_full = int(np.count_nonzero(full))
    if n_full >= 2 and np.abs(wrap_angle(theta[full] - theta[full][0])).max() < 1e-12:
        raise GeometryError(
            "Every receiver that saw both fans has the same scan angles, so they all lie on "
            "one line from the transmitter: no pose fits a real array.",
            "Check that the capture delivered each receiver's own angles (receiver IDs), "
            "then capture again.",
        )
    if n_full < 3:
        raise TooFewObservationsError(
            f"Only {n_full} receiver(s) saw both fans; resection needs at least 3.",
            "Turn the array so that more receivers face the transmitter, then capture again.",
        )
    return theta, sig, observed, full


# ---------------------------------------------------------------------------- measured planes
class _MeasuredPlanes:
    """The plane of every observed scan angle, as the measurement fixes it (000 eqs 9–10).

    Row m belongs to the (receiver, plane) pair ``rows[m]`` of the flattened (N, 2) angles.
    A receiver's distances from its planes, e = n_j(θ)·(R x + T) + d_j, are linear in the
    twelve numbers p = (r1…r9, t1…t3): e = G p + d with G = [a x, b x, c x, n] (000 eq 14
    before its split into U and V). 000's linear estimate, its refinement on SO(3) and 000's
    penalty formulation all work on G.
    """

    def __init__(self, tx: Transmitter, x: np.ndarray, theta: np.ndarray, observed: np.ndarray):
        self.rows = observed.ravel().nonzero()[0]
        self.receivers, self.plane = np.divmod(self.rows, 2)
        self.normals = tx.normals_at(theta).reshape(-1, 3)[self.rows]
        self.offsets = tx.offsets[self.plane]
        self.positions = x[self.receivers]
        self.design = np.empty((len(self.rows), 12))
        n_x = self.normals[:, :, None] * self.positions[:, None, :]  # n_i x_j ↔ r_ij
        self.design[:, :9] = n_x.reshape(-1, 9)
        self.design[:, 9:] = self.normals

    def distances(self, R: np.ndarray, T: np.ndarray) -> np.ndarray:
        """Point-to-plane distances e (M,) in mm of the receivers at the pose (R, T)."""
        return self.design @ np.concatenate([R.ravel(), T]) + self.offsets


# ---------------------------------------------------------------------------- initial estimates
# G's columns reordered as 000's U (r1..r6, t1..t3) followed by V (r7..r9), eq 14.
_LINEAR_ORDER = np.r_[0:6, 9:12, 6:9]
_LINEAR_BLOCKS = np.ix_(_LINEAR_ORDER, _LINEAR_ORDER)


def _solve_positive_definite(N: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """x of N x = b for a symmetric positive-definite N (normal equations), by Cholesky;
    None when N is not positive definite (the system does not determine x). LAPACK is called
    directly: at 6 × 6, numpy's wrapper costs five times the factorization."""
    _, solution, info = lapack.dposv(N, b)
    return solution if info == 0 else None


def _linear_initial(planes: _MeasuredPlanes, full_rows: np.ndarray | None = None):
    """000 eqs 14–20 on the planes of receivers with both angles (``full_rows`` of G; None
    when every observed receiver saw both fans).

    Returns ``(R, T)``, or None when the eigenvalue problem of eq 18 does not single out a
    solution (the smallest eigenvalue of Q is not well separated from the next).
    """
    G = planes.design if full_rows is None else planes.design[full_rows]
    # UᵀU, UᵀV and VᵀV are blocks of one normal matrix. 000 sets D = 0 for the initial
    # value (d1 = 0 and d2 is an assembly error of ~0.1 mm).
    N = (G.T @ G)[_LINEAR_BLOCKS]
    proj = _solve_positive_definite(N[:9, :9], N[:9, 9:])
    if proj is None:
        return None
    Q = N[9:, 9:] - N[9:, :9] @ proj  # eq 19: VᵀV − VᵀU (UᵀU)⁻¹ UᵀV
    evals, evecs, info = lapack.dsyev(Q)
    if info != 0:
        return None
    smallest, next_smallest = float(evals[0]), float(evals[1])
    if not (math.isfinite(smallest) and next_smallest > 0 and smallest <= 0.1 * next_smallest):
        return None
    J3 = evecs[:, 0]  # eq 18: eigenvector of the smallest eigenvalue
    J9 = -proj @ J3  # eq 20: r1..r6 and t1..t3
    R_raw = np.concatenate([J9[:6], J3]).reshape(3, 3)
    T = J9[6:]
    # The equations are homogeneous, so (R, T) and (−R, −T) fit them alike, and the mirrored
    # pose puts the receivers behind the fans. The receivers' side of their planes, the sign
    # of the lever (ẑ × n)·P (see _fit_planes_on_so3), rests on T, which the data fix far
    # better than R: with 1 mrad of noise det R < 0 picks the wrong sign for a quarter of the
    # poses and this test for 2 %.
    P = planes.positions @ R_raw.T + T
    n = planes.normals
    if (n[:, 0] * P[:, 1] - n[:, 1] * P[:, 0]).sum() < 0:
        R_raw, T = -R_raw, -T
    return project_to_rotation(R_raw), T


@functools.lru_cache(maxsize=64)
def _array_plane(x_bytes: bytes) -> tuple[float, np.ndarray, np.ndarray]:
    """``(flatness, centre, basis)`` of the points x (bytes of an (m, 3) float array): s3/s1
    of the centred points (:func:`geometry_ratios`' coplanar ratio), their centroid, and the
    right-handed orthonormal basis (3, 3) whose first two rows span their best plane. Cached:
    it depends on the array alone, which a live stream resects again and again."""
    x = np.frombuffer(x_bytes).reshape(-1, 3)
    centre = x.mean(axis=0)
    _, s, basis = np.linalg.svd(x - centre, full_matrices=False)
    if np.linalg.det(basis) < 0:
        basis[2] *= -1.0  # e3 = e1 × e2, so that R e3 = u × v
    flatness = float(s[2] / s[0]) if s[0] > 0 else 0.0
    for array in (centre, basis):
        array.flags.writeable = False
    return flatness, centre, basis


def _planar_linear_initial(planes: _MeasuredPlanes, full_rows: np.ndarray, centre, basis):
    """000's linear estimate for an array whose receivers lie in one plane, where eq 14's
    twelve unknowns are not determined: with x = c + a e1 + b e2 in the array's plane, a
    receiver's distance from its fan plane is n·(a u + b v + t′) + d, u = R e1, v = R e2,
    t′ = R c + T — nine unknowns, homogeneous when d is set to 0 as 000 does. The
    eigenvector of the smallest eigenvalue of GᵀG gives them up to scale; [u v] is made
    orthonormal (polar decomposition) and the scale follows from it.

    A flat plate otherwise starts from P3P, whose roots cost as much as the refinement
    (issue 22). ``full_rows``: the rows of receivers with both angles; ``centre`` and
    ``basis``: the plane of those receivers (:func:`_array_plane`). Returns ``(R, T)``, or
    None when the system does not single out a solution.
    """
    x = planes.positions[full_rows]
    n = planes.normals[full_rows]
    if len(x) < 10:  # five receivers with both fans: 10 equations for 8 unknowns and a scale
        return None
    ab = (x - centre) @ basis[:2].T  # (M, 2) in-plane coordinates
    G = np.concatenate([n * ab[:, :1], n * ab[:, 1:], n], axis=1)  # (M, 9): u, v, t′
    evals, evecs, info = lapack.dsyev(G.T @ G)
    if info != 0 or not (evals[1] > 0 and evals[0] <= 0.1 * evals[1]):
        return None
    p = evecs[:, 0]
    polar = _orthonormal_pair(p[:3], p[3:6])  # u, v to scale
    if polar is None:
        return None
    u, v, scale = polar
    t = p[6:] / scale
    # (u, v, t′) and (−u, −v, −t′) fit alike; the receivers' side of their fans decides, as
    # in _linear_initial, resting on t′.
    P = ab @ np.stack([u, v]) + t
    if (n[:, 0] * P[:, 1] - n[:, 1] * P[:, 0]).sum() < 0:
        u, v, t = -u, -v, -t
    R = np.stack([u, v, _cross(u, v)], axis=1) @ basis  # R eᵢ = u, v, u × v
    return R, t - R @ centre


def _orthonormal_pair(u: np.ndarray, v: np.ndarray):
    """The polar decomposition of the 3 × 2 matrix M = [u v]: ``(u′, v′, scale)`` with
    [u′ v′] = M (MᵀM)^−½ the nearest orthonormal pair and ``scale`` the mean of M's two
    singular values; None when they differ by more than a factor 10 (u and v nearly
    parallel: no rotation fits).

    Written out because MᵀM is 2 × 2: with a = u·u, b = u·v, c = v·v and s = σ1 σ2 =
    √(ac − b²), (MᵀM)^½ = (MᵀM + s I) / (σ1 + σ2) and σ1 + σ2 = √(a + c + 2s), so the
    inverse square root is adj(MᵀM + s I) / (s (σ1 + σ2)) — a few scalar operations where
    numpy's SVD of a 3 × 2 matrix costs a fifth of the planar start.
    """
    a, b, c = float(u @ u), float(u @ v), float(v @ v)
    det = a * c - b * b
    if not det > 0:
        return None
    s = math.sqrt(det)
    total = math.sqrt(a + c + 2.0 * s)  # σ1 + σ2
    largest = 0.5 * (total + math.sqrt(max(total * total - 4.0 * s, 0.0)))
    smallest = s / largest
    if not smallest > 0.1 * largest:
        return None
    k = 1.0 / (s * total)
    return (u * (c + s) - v * b) * k, (v * (a + s) - u * b) * k, 0.5 * total


def _fit_planes_on_so3(planes: _MeasuredPlanes, sigma: np.ndarray, R, T, steps: int = 2):
    """Improve an initial pose against the measured planes, R on SO(3) (Gauss–Newton).

    To first order an angle residual is θ_measured − θ_predicted ≈ −s e / g, e the
    receiver's distance from the plane at the measured angle and g = (ẑ × n)·P its lever
    (docs/conventions.md), so e / (σ g) is the residual of the maximum-likelihood refinement
    without its trigonometry: the planes stay fixed, and e is linear in T and, with
    R = exp([ε]×) R, in ε. Two such steps bring 000's linear estimate (whose rotation is
    only the nearest one to an unconstrained 3 × 3 matrix) to a few hundredths of σ of the
    maximum-likelihood pose, so that Levenberg–Marquardt confirms it in one step instead of
    reaching it in three. ``sigma`` (M,) holds the planes' angle sigmas. A step that does
    not lower the weighted distances is not taken.
    """
    P = planes.positions @ R.T + T
    n = planes.normals
    lever = n[:, 0] * P[:, 1] - n[:, 1] * P[:, 0]
    weights = 1.0 / (sigma * np.abs(lever))
    G = planes.design * weights[:, None]
    G_rotation, G_translation = G[:, :9], G[:, 9:]
    d = planes.offsets * weights
    e = G_rotation @ R.ravel() + G_translation @ T + d
    cost = e @ e
    A = np.empty((len(e), 6))
    A[:, 3:] = G_translation
    for _ in range(steps):
        # ∂vec(R)/∂ε: the columns are vec([e_k]× R) (generators of so(3) times R).
        A[:, :3] = G_rotation @ (_SO3_GENERATORS @ R).reshape(3, 9).T
        step = _solve_positive_definite(A.T @ A, A.T @ e)
        if step is None:
            break
        R_try = rodrigues(-step[:3]) @ R
        T_try = T - step[3:]
        e_try = G_rotation @ R_try.ravel() + G_translation @ T_try + d
        cost_try = e_try @ e_try
        if not cost_try < cost:
            break
        R, T, e, cost = R_try, T_try, e_try, cost_try
    return R, T


# The P3P start, vectorized: every chosen triple of receivers and every root at once.
#
# Grunert's quartic (as Haralick et al. 1994 write it) gives the candidate roots of all
# triples from one batched eigenvalue call, Newton's method on the three distance equations
# polishes them all together, and one prediction scores every resulting pose. Before, the
# roots were bracketed on a 2001-point grid per interval and branch and polished with Brent's
# method one by one, triple after triple: 80 % of the resection of a coplanar array.

# Complex roots of the quartic whose imaginary part is at most this share of their modulus
# are tried as well: far away the roots crowd around v = 1, and rounding of the quartic's
# coefficients can turn two close real roots into a complex pair (their real part ± the
# imaginary part then seed Newton's method towards each of them).
_P3P_NEAR_REAL = 1e-3
_P3P_NEWTON_STEPS = 10
# Newton's method stops when every distance equation holds to this share of the size of its
# terms (s²: rounding) ...
_P3P_CONVERGED = 1e-14
# ... except for candidates still off by more than this share of d² after this many steps,
# which no longer hold the iteration up (a truly complex root).
_P3P_HOPELESS = 1e-4
_P3P_HOPELESS_AFTER = 3
# A polished root is accepted when each distance equation holds to this share of its d².
_P3P_RESIDUAL = 1e-9
# Two roots of one triple closer than this share of their depth are one root.
_P3P_SAME_ROOT = 1e-8


class _Triangles(NamedTuple):
    """The triangles of an array that P3P starts from, and what depends on them alone:
    ``index`` (K, 3) their receivers, ``squared`` (K, 3) their squared sides (|P2 P3|²,
    |P1 P3|², |P1 P2|²), ``weights`` (K, 5, 9) the coefficients (A4 … A0) of Grunert's
    quartic on the monomials of the bearings' cosines (see :func:`_p3p_depths`), and the
    triangles' centroids and centred corners that :func:`_triangle_poses` fits."""

    index: np.ndarray
    squared: np.ndarray
    weights: np.ndarray
    centroids: np.ndarray  # (K, 3)
    centred: np.ndarray  # (K, 3, 3) corners less their centroid


@functools.lru_cache(maxsize=64)
def _triangles(x_bytes: bytes, count: int) -> _Triangles:
    """:class:`_Triangles` of ``count`` well-spread triples of the points x (bytes of an
    (m, 3) float array), cached: a live stream resects the same array again and again."""
    x = np.frombuffer(x_bytes).reshape(-1, 3)
    index = _well_spread_triples(x, count)
    corners = x[index]
    # Three points on one line do not fix the rotation about it (fit_similarity's test).
    spread = np.linalg.svd(corners - corners.mean(axis=1, keepdims=True), compute_uv=False)
    spans = spread[:, 1] >= 1e-9 * spread[:, 0]
    index, corners = index[spans], corners[spans]
    a2 = np.sum((corners[:, 1] - corners[:, 2]) ** 2, axis=1)
    b2 = np.sum((corners[:, 0] - corners[:, 2]) ** 2, axis=1)
    c2 = np.sum((corners[:, 0] - corners[:, 1]) ** 2, axis=1)
    m, p = (a2 - c2) / b2, (a2 + c2) / b2
    cc, ac = c2 / b2, a2 / b2
    zero = np.zeros_like(m)
    # Monomials: 1, cα², cβ, cα cγ, cα² cβ, cβ², cα cβ cγ, cγ², cγ² cβ (Haralick et al. 1994).
    weights = np.stack(
        [
            [(m - 1) ** 2, -4 * cc, zero, zero, zero, zero, zero, zero, zero],
            [zero, zero, 4 * m * (1 - m), -4 * (1 - p), 8 * cc, zero, zero, zero, zero],
            [2 * (m**2 - 1), 4 * (1 - cc), zero, zero, zero, 4 * m**2, -8 * p, 4 * (1 - ac), zero],
            [zero, zero, -4 * m * (1 + m), -4 * (1 - p), zero, zero, zero, zero, 8 * ac],
            [(1 + m) ** 2, zero, zero, zero, zero, zero, zero, -4 * ac, zero],
        ]
    ).transpose(2, 0, 1)
    triangles = _Triangles(
        index,
        np.stack([a2, b2, c2], axis=1),
        np.ascontiguousarray(weights),
        corners.mean(axis=1),
        corners - corners.mean(axis=1, keepdims=True),
    )
    for array in triangles:
        array.flags.writeable = False
    return triangles


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a × b of (L, 3) arrays (np.cross costs several times as much on few rows)."""
    return a.take(_CROSS_A, axis=-1) * b.take(_CROSS_B, axis=-1) - a.take(
        _CROSS_B, axis=-1
    ) * b.take(_CROSS_A, axis=-1)


def _triangle_poses(triangles: _Triangles, which: np.ndarray, corners: np.ndarray):
    """Poses (R (L, 3, 3), T (L, 3)) that put the array's triangles ``which`` (L,) onto the
    triangles ``corners`` (L, 3, 3) in the tx frame: the rigid least-squares fits (Kabsch, no
    reflections, as :func:`core.geometry.rotations.fit_similarity` without scale), all at
    once. The array's side of each fit is cached with the triangles."""
    centroids = corners.sum(axis=1) / 3.0
    cov = np.swapaxes(corners - centroids[:, None], 1, 2) @ triangles.centred[which]
    U, _, Vt = np.linalg.svd(cov)
    R = U @ Vt
    # A reflection (det −1): flip the axis of the smallest singular value.
    reflected = np.einsum("li,li->l", _cross(R[:, :, 0], R[:, :, 1]), R[:, :, 2]) < 0
    if reflected.any():
        U[reflected, :, 2] *= -1.0
        R[reflected] = U[reflected] @ Vt[reflected]
    T = centroids - np.einsum("lij,lj->li", R, triangles.centroids[which])
    return R, T


def _bearings(tx: Transmitter, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`Transmitter.rays` of scan angles (N, 2) — the origins and unit directions of the
    receivers' lines — with row-wise cross products, for the P3P start's hot path."""
    normals = tx.normals_at(theta)
    n1, n2 = normals[:, 0], normals[:, 1]
    u = _cross(n1, n2)
    u /= np.sqrt((u * u).sum(axis=1, keepdims=True))
    # The emitting side of fan 1, or fan 2's where fan 1's test is ill-conditioned:
    # (ẑ × n)·u = n_x u_y − n_y u_x.
    side1 = n1[:, 0] * u[:, 1] - n1[:, 1] * u[:, 0]
    side2 = n2[:, 0] * u[:, 1] - n2[:, 1] * u[:, 0]
    side = np.where(np.abs(side1) >= np.abs(side2), side1, side2)
    u[side < 0] *= -1.0
    cos12 = (n1 * n2).sum(axis=1, keepdims=True)
    d1, d2 = -tx.offsets
    det = 1.0 - cos12 * cos12
    origins = ((d1 - cos12 * d2) / det) * n1 + ((d2 - cos12 * d1) / det) * n2
    return origins, u


def _p3p_depths(
    bearings: np.ndarray, squared: np.ndarray, weights: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Distances (s1, s2, s3) along three unit bearings that reproduce the three pairwise
    distances of the array points: all real positive solutions of the P3P problem, for K
    triangles at once.

    ``bearings`` (K, 3, 3) (triangle, point, coordinate); ``squared`` and ``weights`` as in
    :class:`_Triangles`. Returns ``(depths, triangle)``: (L, 3) depths of every solution and
    (L,) the index of its triangle, in order. With s2 = u s1 and s3 = v s1, v solves
    Grunert's quartic; its roots are the eigenvalues of the companion matrices (one batched
    call), s1 follows from |P1 − P3|, s3 = v s1, and s2 from |P1 − P2| on the branch that
    fits |P2 − P3| best; Newton's method on the three distance equations polishes every
    candidate at once to rounding, on (K, 4) arrays (triangle, root of its quartic).
    Candidates that do not converge to a solution (a truly complex root) are dropped.
    """
    cosines = bearings @ np.swapaxes(bearings, 1, 2)
    ca, cb, cg = cosines[:, 1, 2:3], cosines[:, 0, 2:3], cosines[:, 0, 1:2]  # (K, 1)
    ca2, cg2 = ca * ca, cg * cg
    monomials = np.concatenate(
        [np.ones_like(ca), ca2, cb, ca * cg, ca2 * cb, cb * cb, ca * cb * cg, cg2, cg2 * cb],
        axis=1,
    )
    A = np.einsum("kim,km->ki", weights, monomials)
    a2, b2, c2 = squared[:, 0:1], squared[:, 1:2], squared[:, 2:3]
    with np.errstate(all="ignore"):  # a vanishing A4 (a root at infinity, rejected below)
        companion = np.zeros((len(A), 4, 4))
        companion[:, 0] = A[:, 1:] / -A[:, :1]
        companion[:, 1, 0] = companion[:, 2, 1] = companion[:, 3, 2] = 1.0
        bad = None
        if not np.isfinite(A[:, 0]).all() or not (A[:, 0] != 0.0).all():
            bad = ~(np.isfinite(companion[:, 0]).all(axis=1))
            companion[bad] = np.eye(4, k=-1)
        roots = np.linalg.eigvals(companion)
        # A complex pair close to the real axis: two close real roots that rounding of the
        # coefficients merged. Its real part ± the imaginary part seeds each of them.
        v = roots.real
        paired = roots.imag != 0.0
        if paired.any():
            near = np.abs(roots.imag) <= _P3P_NEAR_REAL * np.abs(roots)
            v = np.where(near, v + roots.imag, np.nan)
            paired &= near
        # s1 from |P1 − P3|, s3 = v s1, s2 from |P1 − P2| on the branch that fits |P2 − P3|.
        s1 = np.sqrt(b2 / (1.0 + v * v - 2.0 * v * cb))
        s3 = v * s1
        half = np.sqrt(np.maximum(c2 - s1 * s1 * (1.0 - cg2), 0.0))
        plus = s1 * cg + half
        minus = plus - 2.0 * half
        s3_2ca = 2.0 * s3 * ca
        s2 = np.where(
            np.abs(plus * (plus - s3_2ca) + s3 * s3 - a2)
            <= np.abs(minus * (minus - s3_2ca) + s3 * s3 - a2),
            plus,
            minus,
        )
        s1, s2, s3, residual = _p3p_polished(s1, s2, s3, ca, cb, cg, a2, b2, c2)
        ok = (residual <= _P3P_RESIDUAL) & (s1 > 0) & (s2 > 0) & (s3 > 0)
    if bad is not None:
        ok[bad] = False  # a quartic without a leading coefficient, or P1, P2 on one bearing
    if (paired & ok).any():
        # One root per solution: the two seeds of a complex pair may meet.
        scale = _P3P_SAME_ROOT * s1
        same = (np.abs(s1[:, :, None] - s1[:, None, :]) <= scale[:, :, None]) & (
            np.abs(s2[:, :, None] - s2[:, None, :]) <= scale[:, :, None]
        )
        same &= ok[:, None, :] & _LOWER_4
        ok &= ~same.any(axis=2)
    k, j = np.nonzero(ok)
    return np.stack([s1[k, j], s2[k, j], s3[k, j]], axis=1), k


# (4, 4): True below the diagonal: root j < i of the same quartic.
_LOWER_4 = np.tril(np.ones((4, 4), dtype=bool), -1)


def _p3p_polished(s1, s2, s3, ca, cb, cg, a2, b2, c2):
    """Newton's method on the three distance equations |Pj − Pk|² = d², all candidates at
    once (1-D arrays of depths, cosines and squared distances); the 3 × 3 systems are solved
    by cofactors. Stops when every residual is at rounding level, except those still far
    from a solution after a few steps (a truly complex root), or after
    ``_P3P_NEWTON_STEPS``. Returns the depths and the largest relative residual of each
    candidate's equations (share of d²)."""
    # The quartic's roots are never at rounding level: one step at least.
    for step in range(_P3P_NEWTON_STEPS + 1):
        # Half the Jacobian [[0, p, q], [r, 0, t], [u, w, 0]]; s · row = |Pj − Pk|².
        p, q = s2 - s3 * ca, s3 - s2 * ca
        r, t = s1 - s3 * cb, s3 - s1 * cb
        u, w = s1 - s2 * cg, s2 - s1 * cg
        f0 = s2 * p + s3 * q - a2
        f1 = s1 * r + s3 * t - b2
        f2 = s1 * u + s2 * w - c2
        if step > 0:
            residual = np.maximum(np.maximum(np.abs(f0) / a2, np.abs(f1) / b2), np.abs(f2) / c2)
            # Rounding: the equations' terms are of the order s², their sum of the order d².
            unsettled = residual > _P3P_CONVERGED * (s1 * s1 + s2 * s2 + s3 * s3) / (a2 + b2 + c2)
            if step >= _P3P_HOPELESS_AFTER:
                unsettled &= residual < _P3P_HOPELESS
            if step == _P3P_NEWTON_STEPS or not unsettled.any():
                break
        det = 2.0 * (p * t * u + q * r * w)
        s1 = s1 - (q * w * f1 + p * t * f2 - t * w * f0) / det
        s2 = s2 - (t * u * f0 + q * r * f2 - q * u * f1) / det
        s3 = s3 - (r * w * f0 + p * u * f1 - p * r * f2) / det
    return s1, s2, s3, residual


@functools.lru_cache(maxsize=32)
def _index_triples(m: int) -> np.ndarray:
    """All (i, j, k), i < j < k < m, in lexicographic order, (C, 3)."""
    triples = np.array(list(itertools.combinations(range(m), 3)), dtype=int).reshape(-1, 3)
    triples.flags.writeable = False
    return triples


def _well_spread_triples(x: np.ndarray, count: int) -> np.ndarray:
    """Up to ``count`` triples of the points x (m, 3) for P3P, (≤ count, 3): the largest
    triangles, each new one sharing at most one point with those already taken while such
    triples remain (so that one bad receiver cannot spoil every start), then the next largest.
    The areas of all triples come from one cross product."""
    triples = _index_triples(len(x))
    areas = np.linalg.norm(
        np.cross(x[triples[:, 1]] - x[triples[:, 0]], x[triples[:, 2]] - x[triples[:, 0]]),
        axis=1,
    )
    by_area = np.argsort(areas)[::-1].tolist()
    masks = (1 << triples).sum(axis=1).tolist()  # each triple's points as bits
    chosen: list[int] = []
    for t in by_area:
        if len(chosen) == count:
            break
        if all((masks[t] & masks[c]).bit_count() <= 1 for c in chosen):
            chosen.append(t)
    for t in by_area:
        if len(chosen) >= count:
            break
        if t not in chosen:
            chosen.append(t)
    return triples[chosen]


def _angle_chi2(tx: Transmitter, x, theta, sigma, observed, R, T) -> np.ndarray | float:
    """χ² of a pose over every observed angle, single-fan receivers included; an angle the
    pose puts beyond its fan counts as a residual of ``_UNREACHABLE_PENALTY`` sigmas, as in
    the refinement. ``R`` (3, 3) and ``T`` (3,) give a float; (L, 3, 3) and (L, 3) the χ² of
    L poses (L,) from one prediction."""
    points = x @ np.swapaxes(R, -1, -2) + T[..., None, :]
    predicted = tx.predict_angles(points, unreachable="nan")
    unreachable = observed & np.isnan(predicted)
    r = np.where(observed & ~unreachable, wrap_angle(theta - predicted) / sigma, 0.0)
    chi2 = (r * r).sum(axis=(-2, -1))
    if unreachable.any():
        chi2 = chi2 + _UNREACHABLE_PENALTY**2 * np.count_nonzero(unreachable, axis=(-2, -1))
    return float(chi2) if np.ndim(R) == 2 else chi2


class _Start(NamedTuple):
    """A start of the refinement: its pose and where it came from ("linear", "linear, all
    planes" or "p3p")."""

    rotation: np.ndarray
    translation: np.ndarray
    method: str


class _P3PStarts:
    """P3P on several well-spread triples of receivers that saw both fans, every real root of
    each (up to four), all computed and scored at once the first time a solve asks for them
    (:func:`_first_start`, then :func:`_all_starts` if the first solution fails its test).

    ``chi2`` (L,) over all observed angles, ``triple`` (L,) the rank of each root's triple
    (0 the largest), ``starts`` the L poses, in the order of ``triple``.
    """

    def __init__(self, tx: Transmitter, x, theta, sig, observed, full, triples: int = 4):
        self._args = (tx, x, theta, sig, observed, full, triples)
        self._scored = None

    def scored(self) -> tuple[np.ndarray, np.ndarray, list[_Start]]:
        if self._scored is None:
            self._scored = self._compute(*self._args)
        return self._scored

    @staticmethod
    def _compute(tx, x, theta, sig, observed, full, triples):
        origins, bearings = _bearings(tx, theta[full])
        x_full = np.ascontiguousarray(x[full], dtype=float)
        triangles = _triangles(x_full.tobytes(), triples)
        depths, which = _p3p_depths(bearings[triangles.index], triangles.squared, triangles.weights)
        if not len(depths):
            return np.empty(0), np.empty(0, dtype=int), []
        idx = triangles.index[which]  # (L, 3) receivers of each root
        R, T = _triangle_poses(triangles, which, origins[idx] + depths[:, :, None] * bearings[idx])
        finite = np.isfinite(R).all(axis=(1, 2)) & np.isfinite(T).all(axis=1)
        if not finite.all():
            R, T, which = R[finite], T[finite], which[finite]
        chi2 = _angle_chi2(tx, x, theta, sig, observed, R, T)
        return chi2, which, [_Start(R[i], T[i], "p3p") for i in range(len(R))]


def _ranked(scored: list[tuple[float, _Start]]) -> list[tuple[float, _Start]]:
    """``(χ², start)`` pairs ordered by their χ² over all observed angles (lowest first; equal
    ones keep their order)."""
    return sorted(scored, key=lambda item: item[0])


# ---------------------------------------------------------------------------- SO(3) refinement
class _Evaluation(NamedTuple):
    """The angle model at one parameter vector; rows are the observed angles (M of them)."""

    residuals: np.ndarray  # (M,) (θ_measured − θ_predicted) / σ
    jacobian: np.ndarray  # (M, 6) with respect to (ε, T), ε a left perturbation of rotation
    jacobian_delta: np.ndarray  # (M, 6) with respect to the parameters (δ, T)
    rotation: np.ndarray  # (3, 3) R = exp([δ]×) R0
    unreachable: np.ndarray  # (M,) True where the pose puts the receiver beyond the fan


class _AngleModel:
    """Weighted angle residuals and their Jacobian for R = exp([δ]×) R0, params (δ, T).

    Only the observed angles are kept, as the rows of ``planes`` (the measured planes of the
    same angles). ``least_squares`` asks for the residuals and then the Jacobian at the same
    point; both come from one evaluation, cached on the parameter vector.
    """

    def __init__(self, tx, planes: _MeasuredPlanes, theta, sigma, R0):
        rows = planes.rows
        self.x = planes.positions
        self.inv_sigma = 1.0 / sigma.ravel()[rows]
        # wrap(θ − θ̂) = π − mod(π − θ + θ̂, 2π): the first part per solve, once.
        self._pi_minus_theta = np.pi - theta.ravel()[rows]
        # The residual is −θ̂/σ, so its gradient is ∂θ̂/∂P times −1/σ.
        self.fans = tx.fan_rows(planes.plane, gradient_weights=-self.inv_sigma)
        self.R0 = R0
        self._cache_key = None
        self._cache = None

    def evaluate(self, p) -> _Evaluation:
        key = p.tobytes()
        if key == self._cache_key:
            return self._cache
        R_delta, J_l = rodrigues_with_jacobian(p[:3])
        R = R_delta @ self.R0
        Rx = self.x @ R.T
        predicted, J_T, reachable = self.fans.angles_with_gradient(Rx + p[3:], reduce=False)
        r = self._weighted_residuals(predicted)
        # dP = ε × Rx + dT, so ∂r/∂ε = Rx × ∂r/∂P.
        J_eps = Rx.take(_CROSS_A, axis=1) * J_T.take(_CROSS_B, axis=1)
        J_eps -= Rx.take(_CROSS_B, axis=1) * J_T.take(_CROSS_A, axis=1)
        unreachable = ~reachable
        if np.count_nonzero(unreachable):
            r[unreachable] = _UNREACHABLE_PENALTY
            J_T[unreachable] = 0.0
            J_eps[unreachable] = 0.0
        J = np.concatenate([J_eps, J_T], axis=1)
        # The optimizer moves δ, and dε = J_l(δ) dδ.
        J_delta = np.concatenate([J_eps @ J_l, J_T], axis=1)
        self._cache_key = key
        self._cache = _Evaluation(r, J, J_delta, R, unreachable)
        return self._cache

    def residuals(self, p):
        return self.evaluate(p).residuals

    def jacobian(self, p):
        return self.evaluate(p).jacobian_delta

    def residuals_alone(self, p):
        """The residuals without any Jacobian: what a finite-difference solver would call."""
        return self.residuals_at(rodrigues(p[:3]) @ self.R0, p[3:])

    def residuals_at(self, R, T):
        """The residuals of the pose (R, T), an angle beyond its fan at
        ``_UNREACHABLE_PENALTY`` sigmas."""
        predicted, reachable = self.fans.angles(self.x @ R.T + T, reduce=False)
        r = self._weighted_residuals(predicted)
        r[~reachable] = _UNREACHABLE_PENALTY
        return r

    def _weighted_residuals(self, predicted):
        return (np.pi - np.mod(self._pi_minus_theta + predicted, TWO_PI)) * self.inv_sigma


# Component indices of a × b = a[A] * b[B] − a[B] * b[A], row by row.
_CROSS_A = np.array([1, 2, 0])
_CROSS_B = np.array([2, 0, 1])


# least_squares' default bounds, already as arrays of the six parameters (it would build them
# on every call).
_UNBOUNDED = (np.full(6, -np.inf), np.full(6, np.inf))

# Relative tolerances of the refinement. LM stops after the step that falls below them; that
# step already squared the error (zero-residual data end at rounding level, 1e-10 mm) and with
# noise the remaining change is < 1e-5 mm — a thousandth of any realistic σ.
_TOLERANCES = {"xtol": 1e-6, "ftol": 1e-6, "gtol": 1e-6}

Solver = Literal["minpack", "least_squares", "least_squares-fd"]


class _EvaluationLimit(Exception):
    """The refinement used up its residual evaluations."""


class _CountedModel:
    """The angle model as ``leastsq`` calls it, counting its residual calls up to a limit and
    the points where it asked for the Jacobian.

    ``leastsq`` runs without ``full_output``, which would also compute a covariance that
    nothing here uses (about a tenth of a resection). Without it, lmder's own evaluation limit
    would end in a RuntimeWarning, so the limit is enforced here by raising; and with
    tolerances above machine precision lmder's other ends (info 6–8) cannot happen.
    ``leastsq`` calls both functions once at the start point to check their shapes: that
    residual call counts towards the limit, and the Jacobian lmder then asks for at the same
    point is the same Jacobian evaluation.
    """

    def __init__(self, model: _AngleModel, max_evaluations: int):
        self._model = model
        self._left = max_evaluations
        self._last_jacobian_point = None
        self.jacobian_points = 0

    def residuals(self, p):
        if self._left <= 0:
            raise _EvaluationLimit
        self._left -= 1
        return self._model.residuals(p)

    def jacobian(self, p):
        key = p.tobytes()
        if key != self._last_jacobian_point:
            self._last_jacobian_point = key
            self.jacobian_points += 1
        return self._model.jacobian(p)


def _refine_so3(
    tx, planes, theta, sigma, R0, T0, *, solver: Solver = "minpack", max_evaluations=200
):
    """Levenberg–Marquardt on (δ, T) from the initial pose (R0, T0), analytic Jacobian.

    The algorithm is MINPACK's ``lmder``, which ``scipy.optimize.least_squares(method="lm")``
    runs. ``solver="minpack"`` (what :func:`resect` uses) calls it through
    ``scipy.optimize.leastsq``: since scipy 1.16 ``least_squares`` wraps every call in its
    ``VectorFunction``, which copies and compares x on each evaluation, an eighth to a
    quarter of a whole resection of six receivers. Both drivers hand lmder the same
    functions, tolerances and scaling (``diag=None``, ``factor=100``), so they take the same
    steps to the same solution — ``solver="least_squares"`` is kept to show that (tested).
    ``"least_squares-fd"`` lets ``least_squares`` difference the residuals instead: the
    benchmark's baseline. ``max_evaluations`` bounds the residual evaluations.

    Returns ``(R, T, iterations, evaluation)``: the pose, the number of Jacobian evaluations,
    and the model at the solution (its Jacobian is the one with respect to a left
    perturbation at R).
    """
    model = _AngleModel(tx, planes, theta, sigma, R0)
    p0 = np.concatenate([np.zeros(3), T0])
    if solver == "minpack":
        counted = _CountedModel(model, max_evaluations)
        try:
            x, status = optimize.leastsq(
                counted.residuals,
                p0,
                Dfun=counted.jacobian,
                maxfev=max_evaluations + 2,  # never reached: _CountedModel stops first
                **_TOLERANCES,
            )
        except _EvaluationLimit:
            _raise_not_converged(f"{max_evaluations} evaluations were not enough")
        if status not in (1, 2, 3, 4):  # a tolerance met; see _CountedModel
            _raise_not_converged(f"MINPACK's lmder ended with info {status}")
        iterations = counted.jacobian_points
    elif solver in ("least_squares", "least_squares-fd"):
        analytic = solver == "least_squares"
        sol = optimize.least_squares(
            model.residuals if analytic else model.residuals_alone,
            p0,
            jac=model.jacobian if analytic else "2-point",
            method="lm",
            max_nfev=max_evaluations,
            bounds=_UNBOUNDED,
            **_TOLERANCES,
        )
        if sol.status <= 0:
            _raise_not_converged(sol.message)
        x = sol.x
        iterations = sol.njev if sol.njev is not None else sol.nfev
    else:
        raise InputError(f"Unknown refinement solver {solver!r}.")
    if np.count_nonzero(np.isfinite(x)) < len(x):
        _raise_not_converged("the solution is not finite")
    # The model evaluates residuals and Jacobian together, and the solution is normally the
    # last point tried, so this comes from the cache.
    solution = model.evaluate(x)
    return solution.rotation, x[3:].copy(), int(iterations), solution


def _raise_not_converged(reason: str) -> NoReturn:
    raise ConvergenceError(
        f"The resection did not converge ({reason}).",
        "Capture the posture again; if it keeps failing, check the transmitter parameters.",
    )


# ---------------------------------------------------------------------------- 000's formulation
def _refine_paper(planes: _MeasuredPlanes, R0, T0, penalty, max_evaluations=200):
    """000 eq 13: min Σ e² + μ Σ f_m² over (r1..r9, t1..t3), e from eq 10, f from eq 12."""
    G = planes.design
    sqrt_mu = np.sqrt(penalty)
    pairs = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]

    def fun(p):
        Rm = p[:9].reshape(3, 3)
        f = [Rm[i] @ Rm[k] - (1.0 if i == k else 0.0) for i, k in pairs]
        return np.concatenate([G @ p + planes.offsets, sqrt_mu * np.array(f)])

    def jac(p):
        Rm = p[:9].reshape(3, 3)
        Jf = np.zeros((6, 12))
        for row, (i, k) in enumerate(pairs):
            Jf[row, 3 * i : 3 * i + 3] += Rm[k]
            Jf[row, 3 * k : 3 * k + 3] += Rm[i]
        return np.vstack([G, sqrt_mu * Jf])

    p0 = np.concatenate([R0.ravel(), T0])
    sol = optimize.least_squares(
        fun, p0, jac=jac, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=max_evaluations
    )
    if sol.status <= 0:
        raise ConvergenceError(f"000's penalty formulation did not converge ({sol.message}).")
    p = sol.x
    A = jac(p)
    iterations = sol.njev if sol.njev is not None else sol.nfev
    return p[:9].reshape(3, 3), p[9:].copy(), A, int(iterations)


def _paper_covariance(tx, x, sigma, planes: _MeasuredPlanes, R, T, A):
    """Sandwich covariance of the unweighted penalty estimator, mapped to (ε, T).

    Only the distance rows carry noise: σ_e = σ_θ g (g = |∂e/∂θ|, see Transmitter).
    Returns the covariance, the distances e and their sigmas σ_e (M,).
    """
    _, dtheta = tx.angle_jacobian(x @ R.T + T)
    g = 1.0 / np.linalg.norm(dtheta, axis=2)  # |∂θ/∂P| = 1/g since |n| = 1
    sigma_e = (sigma * g).ravel()[planes.rows]
    G = planes.design
    AtA_inv = np.linalg.pinv(A.T @ A)
    meat = G.T @ (G * sigma_e[:, None] ** 2)
    cov12 = AtA_inv @ meat @ AtA_inv
    # Left perturbation from dR: [ε]× = sym-skew part of dR Rᵀ, i.e. ε = vee((dR Rᵀ − R dRᵀ)/2).
    L = np.zeros((6, 12))
    Rt = R.T
    for k in range(9):
        dR = np.zeros((3, 3))
        dR.flat[k] = 1.0
        W = 0.5 * (dR @ Rt - R @ dR.T)
        L[0:3, k] = [W[2, 1], W[0, 2], W[1, 0]]
    L[3:, 9:] = np.eye(3)
    return L @ cov12 @ L.T, planes.distances(R, T), sigma_e


# Below this ratio of its extreme singular values the equilibrated Jacobian counts as
# singular: the rank tolerance numpy's matrix_rank uses for a (12, 6) matrix.
_SINGULAR_RATIO = 12 * np.finfo(float).eps


def _normal_matrix_svd(J: np.ndarray) -> tuple[np.ndarray | None, float, np.ndarray | None]:
    """``((JᵀJ)⁻¹, condition number, leverages)`` of a weighted Jacobian J (M, n).

    The condition number is that of J with its columns scaled to unit length, so that it
    does not depend on the units of rotation and translation. The SVD of that J = U S Vᵀ C
    gives (JᵀJ)⁻¹ = W Wᵀ, W = C⁻¹ V S⁻¹, without forming JᵀJ, whose condition is the square
    of it; and since J W = U, the leverages diag(J (JᵀJ)⁻¹ Jᵀ) (M,) are the squared row
    lengths of U. All three are None / inf when J is singular.
    """
    column_norms = np.sqrt(np.einsum("ij,ij->j", J, J))
    if np.count_nonzero(column_norms > 0) < len(column_norms):
        return None, float("inf"), None
    U, s, Vt, info = lapack.dgesdd(J / column_norms, full_matrices=0)
    if info != 0 or not s[-1] > _SINGULAR_RATIO * s[0]:
        return None, float("inf"), None
    W = Vt.T / (s * column_norms[:, None])
    return W @ W.T, float(s[0] / s[-1]), np.einsum("ij,ij->i", U, U)


# ---------------------------------------------------------------------------- public API
#: How many of the ranked starts are refined when the first solution fails its global test.
REFINED_STARTS = 4

# Two refined poses closer than this (mm at the probe, rad in rotation) are the same minimum.
_SAME_POSE_MM = 1.0
_SAME_POSE_RAD = 1e-4


def resect(
    tx: Transmitter,
    array: ReceiverArray,
    angles,
    sigma=DEFAULT_SIGMA,
    *,
    method: Literal["so3", "paper"] = "so3",
    initial: Literal["auto", "linear", "p3p"] = "auto",
    scale_by_variance_factor: bool = True,
    reject_gross_errors: bool = False,
    alpha: float = 0.001,
    penalty: float = 1e8,
    max_evaluations: int = 200,
) -> ResectionResult:
    """Solve the pose ``tx_from_array`` of a receiver array from one transmitter.

    The first start is 000's linear estimate (≥ 6 non-coplanar receivers with both angles),
    its planar form for a flat array (≥ 5 coplanar receivers with both angles, with
    ``initial="auto"``), or else the best P3P root; its solution is returned when it passes
    the global test. Otherwise every start that applies — the linear estimates from the
    receivers with both angles and from all planes, the planar one, P3P on several
    well-spread triples with all their roots —
    is ranked by χ² over *all* observed angles, the best :data:`REFINED_STARTS` are refined,
    and the lowest χ² wins (``starts_tried`` says how many were refined).

    Parameters
    ----------
    tx : Transmitter
        The transmitter's internal parameters.
    array : ReceiverArray
        Receiver positions in the array frame (probe at the origin).
    angles : array_like (N, 2)
        Scan angles θ1, θ2 in rad per receiver, NaN where not seen.
    sigma : float or array_like (N, 2)
        A-priori angle standard deviation(s) in rad (e.g. the standard error of each
        averaged angle from the capture).
    method : {"so3", "paper"}
        Maximum likelihood on SO(3) (default) or 000's penalty form (eqs 10–13).
    initial : {"auto", "linear", "p3p"}
        "auto" uses every start above; "linear" or "p3p" only those (not the planar one).
    scale_by_variance_factor : bool
        Scale the covariance by σ̂0² (the a-posteriori one).
    reject_gross_errors : bool
        While the global test fails and redundancy remains, solve once without each
        receiver in turn and reject the one whose removal alone lets the rest pass; when
        removing any of several would, none is rejected (the data do not say which) and the
        result keeps its failed test.
    alpha : float
        Significance level of the global test and of the w-test (two-sided).
    penalty : float
        μ of eq 13 for ``method="paper"``, in mm² (distances are in mm).
    max_evaluations : int
        Bound on residual evaluations of one refinement; when every start reaches it,
        :class:`ConvergenceError` is raised.

    Returns
    -------
    ResectionResult
        The pose with its covariance, residuals, w-tests, the global test
        (``global_test_p``, ``global_test_passed``) and the solve's ``diagnostics``.

    Raises
    ------
    InputError, TooFewObservationsError, GeometryError, ConvergenceError
        Bad arguments, fewer than 3 receivers, degenerate geometry, no convergence.

    Examples
    --------
    The seed-000 array in 000 Table 3's first posture, 10 µrad of noise per angle:

    >>> import numpy as np
    >>> from core.scenes.seed000 import (
    ...     seed000_array, seed000_postures, seed000_transmitter, simulate_angles)
    >>> tx, array, pose = seed000_transmitter(), seed000_array(), seed000_postures()[0]
    >>> angles = simulate_angles(tx, array, pose, np.random.default_rng(0), sigma=1e-5)
    >>> result = resect(tx, array, angles, sigma=1e-5)
    >>> result.redundancy, result.global_test_passed
    (6, True)
    >>> offset = result.translation - pose.translation  # the probe's error, mm
    >>> bool(np.sqrt(offset @ np.linalg.solve(result.probe_covariance, offset)) < 4)
    True
    """
    theta, sig, observed, full = _validate(tx, array, angles, sigma)
    options = _validated_options(
        method, initial, scale_by_variance_factor, alpha, penalty, max_evaluations
    )
    notes: list[str] = []
    result = _resect_multistart(tx, array, theta, sig, observed, full, options, notes)
    rejected: list[int] = []
    while reject_gross_errors and not result.global_test_passed and result.redundancy > 1:
        choice = _receiver_to_reject(tx, array, theta, sig, observed, result, options)
        if choice is None:
            break
        worst, reduced = choice
        w = np.nan_to_num(np.abs(result.normalized_residuals), nan=0.0).max(axis=1)
        notes.append(
            f"Receiver {array.names[worst]} rejected as a gross error (|w| = {w[worst]:.1f}); "
            "without it the others pass the global test."
            if reduced.global_test_passed
            else f"Receiver {array.names[worst]} rejected as a gross error (|w| = {w[worst]:.1f})."
        )
        rejected.append(worst)
        observed = observed.copy()
        observed[worst] = False
        theta = np.where(observed, theta, np.nan)
        result = reduced
    if not result.global_test_passed and result.redundancy > 0:
        notes.append(
            f"The pose fails its global test (σ̂0² = {result.variance_factor:.3g}, p = "
            f"{result.global_test_p:.2g} < α = {result.alpha:g}): a receiver saw a reflection "
            "or was blocked, the array moved, or the sigmas are too optimistic. Capture the "
            "posture again."
        )
    if not (notes or rejected):
        return result  # dataclasses.replace would copy it for nothing: a tenth of a pose
    return dataclasses.replace(
        result, notes=(*notes, *result.notes), rejected_receivers=tuple(rejected)
    )


@dataclass(frozen=True)
class _Options:
    method: str
    initial: str
    scale_by_variance_factor: bool
    alpha: float
    penalty: float
    max_evaluations: int


def _validated_options(
    method, initial, scale_by_variance_factor, alpha, penalty, max_evaluations
) -> _Options:
    if method not in ("so3", "paper"):
        raise InputError(f"Unknown resection method {method!r}; use 'so3' or 'paper'.")
    if initial not in ("auto", "linear", "p3p"):
        raise InputError(
            f"Unknown initial estimate {initial!r}.", "Use initial='auto', 'linear' or 'p3p'."
        )
    if isinstance(alpha, bool) or not isinstance(alpha, int | float | np.floating):
        raise InputError(f"alpha must be a number in (0, 0.5); got {alpha!r}.")
    if not 0.0 < float(alpha) < 0.5:
        raise InputError(
            f"alpha, the significance level of the tests, must lie in (0, 0.5); got {alpha}.",
            "0.001 is the usual choice.",
        )
    if isinstance(penalty, bool) or not isinstance(penalty, int | float | np.floating):
        raise InputError(f"penalty must be a positive number; got {penalty!r}.")
    if not (math.isfinite(penalty) and penalty > 0):
        raise InputError(
            f"penalty, the weight μ of 000's orthogonality penalty (eq 13), must be a "
            f"positive finite number of mm²; got {penalty}.",
            "The default 1e8 makes R orthonormal to ~1e-8.",
        )
    if isinstance(max_evaluations, bool) or not isinstance(max_evaluations, int | np.integer):
        raise InputError(f"max_evaluations must be a whole number; got {max_evaluations!r}.")
    if max_evaluations < 1:
        raise InputError(f"max_evaluations must be at least 1; got {max_evaluations}.")
    return _Options(
        method,
        initial,
        bool(scale_by_variance_factor),
        float(alpha),
        float(penalty),
        int(max_evaluations),
    )


def _first_start(tx, x, theta, sig, observed, full, planes, options, spread_enough, p3p):
    """The start tried first: 000's linear estimate when it applies, else the P3P root with
    the lowest χ² over all observed angles (``p3p``: the solve's :class:`_P3PStarts`)."""
    if options.initial in ("auto", "linear") and spread_enough:
        n_full = int(np.count_nonzero(full))
        every_row_full = 2 * n_full == len(planes.rows)
        linear = _linear_initial(planes, None if every_row_full else full[planes.receivers])
        if linear is not None:
            return _Start(*linear, "linear")
    if options.initial == "auto" and not spread_enough:
        planar = _planar_start(tx, x, theta, sig, observed, full, planes)
        if planar is not None:
            return planar[1]
    if options.initial == "linear":
        raise GeometryError(
            "000's linear initial estimate needs at least 6 non-coplanar receivers that saw "
            "both fans, with a well-conditioned system.",
            "Use initial='auto' or 'p3p'.",
        )
    chi2, triple, starts = p3p.scored()
    if not starts:
        raise GeometryError(
            "No pose reproduces the observed bearings: the scan angles are inconsistent with "
            "the array geometry.",
            "Check that the array definition matches the receivers in use, then capture again.",
        )
    # The roots of the largest triangles only, while one of them fits every observed angle
    # to within a factor 1e6 of its noise (a P3P root is unrefined: right ones are within
    # ~1e3; the multistart of a failed global test ranks them all anyway): the best root of
    # the first triples that hold such a root, else the best of all.
    good = chi2 < 1e6 * np.count_nonzero(observed)
    if good.any():
        chi2 = np.where(triple <= triple[good].min(), chi2, np.inf)
    return starts[int(np.argmin(chi2))]


def _planar_start(tx, x, theta, sig, observed, full, planes) -> tuple[float, _Start] | None:
    """(χ², start) of the planar linear start of a flat array (:func:`_planar_linear_initial`),
    when its receivers with both fans lie in one plane and it fits every observed angle to
    within a factor 1e6 of its noise, as a P3P root must to be taken first."""
    if np.count_nonzero(full) < 5:
        return None
    flatness, centre, basis = _array_plane(np.ascontiguousarray(x[full], dtype=float).tobytes())
    if flatness >= COPLANAR_RATIO:
        return None  # a 3-D array short of receivers is not flat: P3P, as before
    planar = _planar_linear_initial(planes, full[planes.receivers], centre, basis)
    if planar is None:
        return None
    if tx.max_elevation is None:
        # The refinement's own model of the observed angles gives the same χ² as
        # _angle_chi2 in a third of the time. A transmitter with an elevation spec takes
        # the full prediction: _angle_chi2 counts a point beyond the spec as out of reach
        # and that model does not, and every start must be ranked by the same χ².
        r = _AngleModel(tx, planes, theta, sig, planar[0]).residuals_at(*planar)
        chi2 = float(r @ r)
    else:
        chi2 = _angle_chi2(tx, x, theta, sig, observed, *planar)
    if not chi2 < 1e6 * np.count_nonzero(observed):
        return None
    return chi2, _Start(*planar, "planar linear")


def _all_starts(tx, x, theta, sig, observed, full, planes, options, spread_enough, p3p):
    """Every start that applies, ranked by χ² over all observed angles."""
    scored: list[tuple[float, _Start]] = []
    if options.initial in ("auto", "linear") and spread_enough:
        linear = _linear_initial(planes, full[planes.receivers])
        starts = [] if linear is None else [_Start(*linear, "linear")]
        if not full[planes.receivers].all():  # single-fan receivers' planes too
            linear_all = _linear_initial(planes, None)
            if linear_all is not None:
                starts.append(_Start(*linear_all, "linear, all planes"))
        scored += [(_angle_chi2(tx, x, theta, sig, observed, *s[:2]), s) for s in starts]
    if options.initial == "auto" and not spread_enough:
        planar = _planar_start(tx, x, theta, sig, observed, full, planes)
        if planar is not None:
            scored.append(planar)  # its χ² is already computed
    if options.initial in ("auto", "p3p"):
        chi2, _, starts = p3p.scored()
        scored += zip(chi2.tolist(), starts, strict=True)
    return _ranked(scored)


def _same_pose(a: ResectionResult, b: ResectionResult) -> bool:
    return (
        np.linalg.norm(a.translation - b.translation) < _SAME_POSE_MM
        and np.linalg.norm(rotvec_from_matrix(a.rotation @ b.rotation.T)) < _SAME_POSE_RAD
    )


def _resect_multistart(tx, array, theta, sig, observed, full, options: _Options, notes):
    """The pose from the first start if it passes its global test, else the lowest χ² of
    the best-ranked starts refined (see :func:`resect`)."""
    x = array.positions
    collinear, coplanar = array.geometry_ratios(full)
    if collinear < 1e-6:
        raise GeometryError(
            "The receivers that saw both fans lie on one line, so the pose is undetermined.",
            "Turn the array so that receivers off that line are visible.",
        )
    planes = _MeasuredPlanes(tx, x, theta, observed)
    spread_enough = np.count_nonzero(full) >= 6 and coplanar >= COPLANAR_RATIO
    p3p = _P3PStarts(tx, x, theta, sig, observed, full)
    first = _first_start(tx, x, theta, sig, observed, full, planes, options, spread_enough, p3p)
    first_error: FieldCalError | None = None
    try:
        result = _solve_from(tx, array, theta, sig, observed, planes, first, options)
    except (ConvergenceError, GeometryError) as error:
        result, first_error = None, error
    if result is not None and result.global_test_passed:
        return _with_exactness_note(result, notes)
    ranked = _all_starts(tx, x, theta, sig, observed, full, planes, options, spread_enough, p3p)
    solutions = [] if result is None else [result]
    tried = 1
    for _, start in ranked:
        if tried > REFINED_STARTS:
            break
        if start is first or np.allclose(start.translation, first.translation, atol=_SAME_POSE_MM):
            continue  # it would lead to the minimum already found
        tried += 1
        try:
            candidate = _solve_from(tx, array, theta, sig, observed, planes, start, options)
        except (ConvergenceError, GeometryError):
            continue
        if not any(_same_pose(candidate, s) for s in solutions):
            solutions.append(candidate)
    if not solutions:
        raise first_error
    best = min(solutions, key=lambda r: r.chi2)
    best = dataclasses.replace(best, starts_tried=tried)
    if result is not None and best is not result and not _same_pose(best, result):
        notes.append(
            f"The first start ({first.method}) led to a false minimum (χ² {result.chi2:.3g}); "
            f"the pose from a {best.initial_method} start fits all angles (χ² {best.chi2:.3g})."
        )
    return _with_exactness_note(best, notes)


def _with_exactness_note(result: ResectionResult, notes) -> ResectionResult:
    if result.redundancy == 0:
        notes.append(
            "The pose is exactly determined (as many angles as unknowns): nothing checks it, "
            "and it may be one of several mirror-like solutions. Capture with more receivers "
            "visible."
        )
    return result


def _receiver_to_reject(tx, array, theta, sig, observed, result, options):
    """The receiver whose removal alone lets the others pass the global test, as
    ``(index, reduced result)``; None when no removal does, or several do (the data do not
    say which receiver is wrong: none is discarded). When no removal passes, the largest
    |w| is rejected only if its removal lowers χ² per redundancy the most among all."""
    start = _Start(result.rotation, result.translation, result.initial_method)
    trials = []
    for k in np.flatnonzero(result.used):
        trial = observed.copy()
        trial[k] = False
        full = trial.all(axis=1)
        if np.count_nonzero(full) < 3:
            continue
        reduced_theta = np.where(trial, theta, np.nan)
        planes = _MeasuredPlanes(tx, array.positions, reduced_theta, trial)
        if len(planes.rows) - 6 < 1 or array.geometry_ratios(full)[0] < 1e-6:
            continue
        try:
            reduced = _solve_from(tx, array, reduced_theta, sig, trial, planes, start, options)
        except (ConvergenceError, GeometryError):
            reduced = None
        if reduced is None or not reduced.global_test_passed:
            # A large gross error pulls the current pose far: the receivers left may need
            # every start, as a first solve does.
            try:
                again = _resect_multistart(tx, array, reduced_theta, sig, trial, full, options, [])
            except (ConvergenceError, GeometryError):
                again = None
            if again is not None and (reduced is None or again.chi2 < reduced.chi2):
                reduced = again
        if reduced is None:
            continue
        trials.append((int(k), reduced))
    passing = [(k, r) for k, r in trials if r.global_test_passed]
    if len(passing) == 1:
        return passing[0]
    if len(passing) > 1 or not trials:
        return None
    w = np.nan_to_num(np.abs(result.normalized_residuals), nan=0.0).max(axis=1)
    worst = int(np.argmax(np.where(result.used, w, 0.0)))
    best_k, best = min(trials, key=lambda item: item[1].variance_factor)
    return (best_k, best) if best_k == worst else None


def _solve_from(
    tx, array, theta, sig, observed, planes, start: _Start, options: _Options
) -> ResectionResult:
    """Refine one start and assess the solution (residuals, covariance, tests)."""
    x = array.positions
    sigma_rows = sig.ravel()[planes.rows]
    R0, T0 = _fit_planes_on_so3(planes, sigma_rows, start.rotation, start.translation)

    n_obs = len(planes.rows)
    n_params = 6
    if options.method == "so3":
        R, T, iterations, solution = _refine_so3(
            tx, planes, theta, sig, R0, T0, max_evaluations=options.max_evaluations
        )
        r, J = solution.residuals, solution.jacobian
        cov_apriori, condition_number, leverages = _normal_matrix_svd(J)
        if cov_apriori is None:
            raise GeometryError(
                "The observations do not determine the array's pose (singular normal matrix).",
                "Capture with more receivers visible, or turn the array.",
            )
        chi2 = float(r @ r)
        distances = planes.distances(R, T)
    else:
        R, T, A, iterations = _refine_paper(
            planes, R0, T0, options.penalty, options.max_evaluations
        )
        cov_apriori, distances, sigma_e = _paper_covariance(tx, x, sig, planes, R, T, A)
        model = _AngleModel(tx, planes, theta, sig, project_to_rotation(R))
        solution = model.evaluate(np.concatenate([np.zeros(3), T]))
        r, J = solution.residuals, solution.jacobian
        _, condition_number, _ = _normal_matrix_svd(J)
        leverages = np.einsum("ij,ij->i", J @ cov_apriori, J)
        chi2 = float(np.sum((distances / sigma_e) ** 2))
    if np.count_nonzero(solution.unreachable):
        raise ConvergenceError(
            "The solved pose puts a receiver where the fans cannot reach it; the solution is "
            "not trustworthy.",
            "Capture the posture again with the array held still.",
        )

    result = _assessed(
        array, theta, sig, observed, planes, options, start, R, T, r, chi2, distances,
        cov_apriori, condition_number, leverages, iterations, n_obs - n_params,
    )  # fmt: skip
    test_chi2 = _chi2_with_array_error(tx, array, planes, R, T, r, sig)
    return replace(result, test_chi2=test_chi2) if math.isfinite(test_chi2) else result


def _chi2_with_array_error(tx, array, planes, R, T, r, sig) -> float:
    """χ² of the residuals against the timing noise *and* the array's stated calibration
    error, for the global test; NaN when the array states none (the test then uses
    :attr:`ResectionResult.chi2`).

    Within one posture the array's calibration error is one independent error per receiver
    coordinate, so each angle's variance gains σ_x² ‖∂θ/∂P‖². It enters the test only: the
    weights and the covariance keep the timing noise alone, because the array error is
    *shared* by every posture of a point, and :func:`core.station.postures.combine_postures`
    models it jointly — counting it here as well would count it twice.
    """
    sigma_x = float(array.position_sigma)
    if not sigma_x > 0:
        return float("nan")
    _, dtheta = tx.angle_jacobian(array.in_frame(R, T))
    gradient = dtheta.reshape(-1, 3)[planes.rows]
    sigma_rows = sig.ravel()[planes.rows]
    residual = r * sigma_rows
    variance = sigma_rows**2 + sigma_x**2 * np.einsum("ij,ij->i", gradient, gradient)
    return float(np.sum(residual**2 / variance))


def _assessed(
    array, theta, sig, observed, planes, options, start, R, T, r, chi2, distances,
    cov_apriori, condition_number, leverages, iterations, redundancy,
) -> ResectionResult:  # fmt: skip
    """The result of a refined pose: covariance, residuals, w-tests and the suspect."""
    x = array.positions
    sigma_rows = sig.ravel()[planes.rows]
    variance_factor = chi2 / redundancy if redundancy > 0 else float("nan")
    scale = variance_factor if (options.scale_by_variance_factor and redundancy > 0) else 1.0
    covariance = cov_apriori * scale

    # Baarda's w-test with the a-priori sigma: w = v / (σ √q_vv), Q_vv = I − J N⁻¹ Jᵀ.
    # Observations without redundancy (q_vv ≈ 0) cannot be tested and get w = 0.
    q_vv = 1.0 - leverages
    w = np.where(q_vv > 1e-6, r / np.sqrt(np.maximum(q_vv, 1e-6)), 0.0)
    residuals = np.full(theta.shape, np.nan)
    residuals.ravel()[planes.rows] = r * sigma_rows
    residuals_mm = np.full(theta.shape, np.nan)
    residuals_mm.ravel()[planes.rows] = distances
    normalized = np.full(theta.shape, np.nan)
    normalized.ravel()[planes.rows] = w
    critical = _critical_value(options.alpha)
    # Data snooping names one suspect at a time: a gross error raises the w of observations
    # that share the pose with it, so only the largest |w| above the critical value counts.
    gross = np.zeros(len(x), dtype=bool)
    worst = int(np.abs(w).argmax())
    if abs(w[worst]) > critical:
        gross[planes.receivers[worst]] = True

    return ResectionResult(
        rotation=R,
        translation=T,
        covariance=covariance,
        covariance_apriori=cov_apriori,
        residuals=residuals,
        residuals_mm=residuals_mm,
        normalized_residuals=normalized,
        gross_errors=gross,
        used=observed[:, 0] | observed[:, 1],
        sigma=sig,
        variance_factor=variance_factor,
        redundancy=redundancy,
        iterations=iterations,
        condition_number=condition_number,
        method=options.method,
        initial_method=start.method,
        orthonormality_error=float(np.sqrt(np.square(R.T @ R - _IDENTITY).sum())),
        critical_value=critical,
        notes=(),
    )


@functools.lru_cache(maxsize=16)
def _critical_value(alpha: float) -> float:
    """The w-test's threshold, cached: scipy's normal quantile costs a tenth of a solve."""
    return critical_value(alpha)


# ---------------------------------------------------------------------------- batch mode
@dataclass(frozen=True, eq=False)
class BatchResectionResult:
    """Poses of many epochs solved at once (e.g. every revolution of a capture).

    Attributes:
        rotations: (E, 3, 3); translations: (E, 3) in mm (probe points).
        covariances: (E, 6, 6) a-priori (sigma-based) covariances, as in
            :attr:`ResectionResult.covariance_apriori`.
        variance_factors: (E,) a-posteriori variance factors σ̂0² (≈ 1 when sigma is right).
        converged: (E,) False where an epoch could not be solved (its pose is NaN).
        iterations: (E,) Gauss–Newton/LM iterations each epoch took.
    """

    rotations: np.ndarray
    translations: np.ndarray
    covariances: np.ndarray
    variance_factors: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray

    @property
    def probes(self) -> np.ndarray:
        return self.translations


def linearize_poses(tx: Transmitter, positions, angles, inv_sigma, rotations, translations):
    """Weighted angle residuals and their Jacobian at one pose ``tx_from_array`` or many.

    Args:
        tx: the transmitter.
        positions: (N, 3) receiver positions in the array frame, mm.
        angles: (..., N, 2) measured scan angles in rad, NaN where not seen.
        inv_sigma: 1/σ of each angle in 1/rad, broadcastable to (..., N, 2).
        rotations: (..., 3, 3) and translations: (..., 3): the poses (R, T), with the same
            leading shape as ``angles``.

    Returns ``(residuals, jacobian, unusable)``: the residuals (θ_measured − θ_predicted)/σ
    (..., N, 2), wrapped to ±π/σ; their derivatives (..., N, 2, 6) with respect to (ε, T),
    ε a left perturbation of R in the tx frame (rad) and T in mm, the order of every pose
    covariance (docs/conventions.md); and a mask (..., N, 2) of angles that cannot be used,
    because they were not seen or the pose puts the receiver beyond the fan. Residuals and
    Jacobian rows are 0 there. ``JᵀJ`` at the true pose is the Fisher information of the pose.
    """
    Rx = positions @ np.swapaxes(rotations, -1, -2)
    shape = Rx.shape[:-1]
    predicted, dtheta = tx.angle_jacobian((Rx + translations[..., None, :]).reshape(-1, 3))
    predicted = predicted.reshape(*shape, 2)
    dtheta = dtheta.reshape(*shape, 2, 3)
    r = wrap_angle(angles - predicted) * inv_sigma
    J = np.empty((*shape, 2, 6))
    # dP = ε × Rx + dT, so ∂θ/∂ε = Rx × ∂θ/∂P = (∂θ/∂P) [−Rx]×; the residual is −θ/σ.
    J[..., :3] = dtheta @ skew(-Rx)
    J[..., 3:] = dtheta
    J *= -inv_sigma[..., None]
    unusable = ~np.isfinite(r)
    if unusable.any():
        r[unusable] = 0.0
        J[unusable] = 0.0
    return r, J, unusable


def resect_batch(
    tx: Transmitter,
    array: ReceiverArray,
    angles,
    sigma=DEFAULT_SIGMA,
    *,
    initial: tuple[np.ndarray, np.ndarray] | None = None,
    max_iterations: int = 30,
    tolerance: float = 1e-10,
) -> BatchResectionResult:
    """Resect many epochs at once, vectorized: ``angles`` is (E, N, 2), NaN where unseen.

    All epochs start from ``initial`` = (R, T), or by default from :func:`resect` on the
    per-receiver median angles — right for a capture, where the array is meant to be still.
    Each epoch then runs its own Levenberg–Marquardt iteration, re-linearized on SO(3) at
    every accepted step; an epoch that has not converged after ``max_iterations`` (the array
    really moved) is solved alone with :func:`resect`, and marked not converged only if that
    fails too.
    """
    theta = np.array(angles, dtype=float)
    if theta.ndim != 3 or theta.shape[1:] != (len(array), 2):
        raise InputError(
            f"Batch angles must have shape (epochs, {len(array)}, 2); got {theta.shape}."
        )
    if np.any(np.isinf(theta)):
        raise InputError("Scan angles contain infinity.", "Check the capture for corrupt events.")
    E = len(theta)
    sig = np.broadcast_to(np.asarray(sigma, dtype=float), theta.shape)
    inv_sigma = 1.0 / sig
    if initial is None:
        with np.errstate(all="ignore"):
            median = _circular_median(theta)
        start = resect(tx, array, median, sigma=np.nanmedian(sig, axis=0))
        initial = (start.rotation, start.translation)
    R = np.broadcast_to(initial[0], (E, 3, 3)).copy()
    T = np.broadcast_to(initial[1], (E, 3)).copy()
    x = array.positions

    J, unusable, cost, converged, iterations = _batch_levenberg_marquardt(
        tx, x, theta, inv_sigma, R, T, max_iterations, tolerance
    )
    covariances, variance_factors = _batch_statistics(J, unusable, cost, converged)
    # The array really moved in these epochs: each is solved alone, from its own starts.
    for e in np.flatnonzero(~converged):
        try:
            single = resect(tx, array, theta[e], sigma=sig[e])
        except (ConvergenceError, GeometryError, TooFewObservationsError):
            R[e], T[e] = np.nan, np.nan
            continue
        R[e], T[e] = single.rotation, single.translation
        covariances[e] = single.covariance_apriori
        variance_factors[e] = single.variance_factor
        converged[e] = True
    return BatchResectionResult(R, T, covariances, variance_factors, converged, iterations)


def _batch_levenberg_marquardt(tx, x, theta, inv_sigma, R, T, max_iterations, tolerance):
    """Every epoch's own Levenberg–Marquardt iteration, all epochs at once, re-linearized on
    SO(3) at every accepted step; updates R (E, 3, 3) and T (E, 3) in place. Returns the
    final Jacobians, the unusable observations, the costs, which epochs converged and each
    epoch's iteration count."""
    E = len(theta)
    r, J, unusable = linearize_poses(tx, x, theta, inv_sigma, R, T)
    cost = np.sum(r**2, axis=(1, 2))
    lam = np.full(E, 1e-3)
    active = np.ones(E, dtype=bool)
    iterations = np.zeros(E, dtype=int)
    for _ in range(max_iterations):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        Ja = J[idx].reshape(idx.size, -1, 6)
        ra = r[idx].reshape(idx.size, -1)
        H = np.einsum("emi,emj->eij", Ja, Ja)
        g = np.einsum("emi,em->ei", Ja, ra)
        damped = H + lam[idx, None, None] * np.einsum("eii->ei", H)[:, :, None] * np.eye(6)
        try:
            step = -np.linalg.solve(damped, g[..., None])[..., 0]
        except np.linalg.LinAlgError:  # some epoch is singular: fall back to pseudo-inverses
            step = -(np.linalg.pinv(damped) @ g[..., None])[..., 0]
        R_try = _rodrigues_batch(step[:, :3]) @ R[idx]
        T_try = T[idx] + step[:, 3:]
        r_try, J_try, unusable_try = linearize_poses(
            tx, x, theta[idx], inv_sigma[idx], R_try, T_try
        )
        cost_try = np.sum(r_try**2, axis=(1, 2))
        # An observation that the trial pose cannot predict makes the step unacceptable.
        newly_unusable = (unusable_try & ~unusable[idx]).any(axis=(1, 2))
        better = (cost_try <= cost[idx]) & ~newly_unusable
        accepted = idx[better]
        R[accepted], T[accepted] = R_try[better], T_try[better]
        r[accepted], J[accepted] = r_try[better], J_try[better]
        iterations[idx] += 1
        scale = 1.0 + np.linalg.norm(T[idx], axis=1)
        small_step = np.linalg.norm(step[:, 3:], axis=1) <= tolerance * scale
        small_step &= np.linalg.norm(step[:, :3], axis=1) <= tolerance
        relative_change = np.abs(cost[idx] - cost_try) <= tolerance * np.maximum(cost[idx], 1e-300)
        cost[accepted] = cost_try[better]
        lam[idx] = np.where(better, lam[idx] * 0.1, lam[idx] * 10.0)
        done = (better & (small_step | relative_change)) | (lam[idx] > 1e12)
        active[idx[done]] = False

    converged = ~active & (lam < 1e12)
    return J, unusable, cost, converged, iterations


def _batch_statistics(J, unusable, cost, converged):
    """Each converged epoch's a-priori covariance (E, 6, 6) and its variance factor."""
    E = len(J)
    covariances = np.full((E, 6, 6), np.nan)
    Jf = J.reshape(E, -1, 6)
    H = np.einsum("emi,emj->eij", Jf, Jf)
    ok = converged & (np.linalg.det(H) > 0)
    covariances[ok] = np.linalg.inv(H[ok])
    redundancy = (~unusable).sum(axis=(1, 2)) - 6
    with np.errstate(all="ignore"):
        variance_factors = np.where(redundancy > 0, cost / redundancy, np.nan)
    return covariances, variance_factors


def _rodrigues_batch(v: np.ndarray) -> np.ndarray:
    """Rotation matrices (E, 3, 3) of rotation vectors (E, 3)."""
    angle = np.linalg.norm(v, axis=1)[:, None, None]
    K = skew(v)
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    a = np.where(small, 1.0, np.sin(safe) / safe)
    b = np.where(small, 0.5, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * K + b * (K @ K)


def _circular_median(theta: np.ndarray) -> np.ndarray:
    """Per-receiver median of scan angles over epochs, robust to the wrap at 2π."""
    first_seen = np.argmax(np.isfinite(theta), axis=0)
    reference = np.take_along_axis(theta, first_seen[None], axis=0)[0]
    offset = wrap_angle(theta - reference)
    return np.mod(reference + np.nanmedian(offset, axis=0), 2 * np.pi)
