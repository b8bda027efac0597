"""Intersection: receiver positions from two or more transmitters with known poses.

Observations: scan angles θ_sj of receiver point m from station s (plane j = 1, 2), NaN
where a fan did not reach it. Every observed angle puts the point on a plane in the world
frame (001 eqs 16–20): n_w·p + d_w = 0 with n_w = R n_j(θ), d_w = d_j − n_w·t.

* ``method="linear"``: 001's coplanar (bundle) solution — the planes stacked as A p = B
  (eq 21) and solved by unweighted least squares (eq 15). It is the initial value of the
  maximum-likelihood solution and the paper's form for comparison.
* ``method="ml"`` (default): maximum likelihood for angle noise. The residual is the angle
  θ_measured − θ_predicted(p), weighted by 1/σ, minimized by Gauss–Newton from the linear
  solution; the covariance is (JᵀWJ)⁻¹, which is the Cramér–Rao bound for this model. The
  linear solution weighs every plane alike, so a far transmitter's planes — whose distance
  error grows with range — count as much as a near one's; that is what ML corrects.
* ``robust="igg"`` / ``"huber"``: iteratively reweighted least squares on top (001 eqs
  37–42 with the constants and standardization of :mod:`core.stats.robust`). With
  ``method="linear"`` this is the paper's eq 41; with ``method="ml"`` the same weights act
  on the angle residuals. Without gross errors every weight stays 1 and the result is the
  plain one.

Everything is vectorized over the points: ``angles`` may be (S, N, 2) or (S, *batch, 2),
e.g. (S, epochs, receivers, 2) for a live stream; stations are looped over, points never.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from core.errors import InputError, TooFewObservationsError
from core.instruments.transmitter import wrap_angle
from core.network.stations import Station, as_stations
from core.station.resection import DEFAULT_SIGMA
from core.stats.diagnostics import SolveDiagnostics, chi2_tail
from core.stats.robust import MIN_SCALE_SAMPLE, RobustWeights, mad_scale, robust_weights

# Eigenvalue ratio of the 3×3 normal matrix below which a point counts as undetermined: its
# worst direction is ~30 000 times less certain than its best (its planes nearly share a
# line — one station only, or a point on the baseline, fixed by Δz alone).
_SINGULAR_RATIO = 1e-9
# Smallest redundancy number for which a residual can be tested (standardized).
_MIN_REDUNDANCY_NUMBER = 1e-6
_MAX_GN_ITERATIONS = 30
_MAX_ROBUST_ITERATIONS = 30
_WARM_UP_ROUNDS = 10  # Huber rounds that start IGG
# Points solved together: bounds the memory of the per-point residual covariances
# (2S × 2S each) for long captures.
_BLOCK_POINTS = 65536
_STEP_TOL = 1e-10  # relative to 1 + |p|
_WEIGHT_TOL = 1e-6  # robust weights that change less than this have settled
_SETTLED_MOVE = 1e-2  # a reweighted point that moves less than this many σ has settled


#: α of the batch's pooled global test: the resection's default (``resect(alpha=...)``).
GLOBAL_TEST_ALPHA = 0.001


@dataclass(frozen=True, eq=False)
class IntersectionResult:
    """Intersected points with their uncertainty and per-observation diagnostics.

    Shapes: ``B`` is the batch shape of the input angles (S, *B, 2), usually (N,).

    Attributes:
        points: (*B, 3) positions in the world frame, mm; NaN where not determined.
        covariances: (*B, 3, 3) in mm², from the a-priori angle sigmas and the final
            weights: (JᵀWJ)⁻¹ (the Cramér–Rao bound for ``method="ml"``). Not scaled by the
            variance factor — with two stations a point has one redundant observation, far
            too few to estimate a variance from.
        residuals: (S, *B, 2) θ_measured − θ_predicted in rad (NaN where unobserved).
        residuals_mm: (S, *B, 2) signed point-to-plane distances in mm (001 eq 37's e).
        normalized_residuals: (S, *B, 2) standardized residuals v / (σ √q) (Baarda's w).
        weights: (S, *B, 2) final robust weights: 1 kept, (0, 1) down-weighted, 0 rejected.
        variance_factors: (*B,) Σ w v²/σ² divided by the redundancy (NaN without redundancy).
        redundancy: (*B,) used observations minus 3.
        determined: (*B,) False where the observations cannot fix the point (fewer than
            three independent planes: one station only, or the point on a baseline).
        unresolved: (*B,) True where a gross error was detected but cannot be located: every
            observation of the point looks equally wrong (always so with two stations and
            one redundant observation). The point is the unweighted solution; a live stream
            should drop it.
        converged: (*B,) False where Gauss–Newton or the reweighting did not settle.
        method: "linear" or "ml"; robust: "none", "igg" or "huber".
        scale: σ0 the standardized residuals were divided by (1: a-priori sigmas trusted).
        iterations: Gauss–Newton iterations of the last solve (the most any point took).
        robust_iterations: reweighting rounds.
    """

    points: np.ndarray
    covariances: np.ndarray
    residuals: np.ndarray
    residuals_mm: np.ndarray
    normalized_residuals: np.ndarray
    weights: np.ndarray
    variance_factors: np.ndarray
    redundancy: np.ndarray
    determined: np.ndarray
    unresolved: np.ndarray
    converged: np.ndarray
    method: str
    robust: str
    scale: float
    iterations: int
    robust_iterations: int

    @property
    def std(self) -> np.ndarray:
        """(*B, 3) standard deviations of the coordinates, mm."""
        return np.sqrt(np.einsum("...ii->...i", self.covariances))

    @property
    def rejected(self) -> np.ndarray:
        """(S, *B, 2) observations given zero weight by the robust estimator."""
        return self.weights == 0.0

    @property
    def diagnostics(self) -> SolveDiagnostics:
        """The batch's diagnostics, as every solver result gives them: the global test
        pooled over the determined points (Σχ² on Σ redundancy; each point's own σ̂0² is in
        :attr:`variance_factors`), at the resection's α, and notes counting the points not
        determined, not converged or with a gross error that cannot be located."""
        determined = np.asarray(self.determined, dtype=bool).reshape(-1)
        redundancy = np.asarray(self.redundancy).reshape(-1)[determined]
        factors = np.asarray(self.variance_factors, dtype=float).reshape(-1)[determined]
        tested = redundancy > 0
        dof = int(redundancy[tested].sum())
        chi2 = float(np.nansum(factors[tested] * redundancy[tested]))
        notes = []
        for count, what in (
            (int((~determined).sum()), "not determined by the observations"),
            (int((~np.asarray(self.converged, dtype=bool).reshape(-1)).sum()), "not converged"),
            (int(np.asarray(self.unresolved).sum()), "with a gross error that cannot be located"),
        ):
            if count:
                notes.append(f"{count} of {determined.size} points {what}.")
        return SolveDiagnostics(
            converged=bool(np.all(self.converged)),
            iterations=int(self.iterations),
            variance_factor=chi2 / dof if dof else float("nan"),
            redundancy=dof,
            global_test_p=chi2_tail(chi2, dof),
            alpha=GLOBAL_TEST_ALPHA,
            notes=tuple(notes),
        )

    def summary(self) -> str:
        """One line for logs."""
        n = int(np.asarray(self.determined).size)
        return f"{n} points intersected ({self.method}, robust {self.robust}): " + (
            self.diagnostics.summary()
        )


# ---------------------------------------------------------------------------- input
def _as_float_array(values, what: str) -> np.ndarray:
    try:
        return np.array(values, dtype=float)
    except (TypeError, ValueError):
        raise InputError(
            f"{what} must be numbers (NaN where missing); got {type(values).__name__} that "
            "cannot be read as numbers.",
            "Check the capture or the file the values came from.",
        ) from None


def _prepare(stations, angles, sigma):
    stations = as_stations(stations)
    S = len(stations)
    theta = _as_float_array(angles, "Scan angles")
    if theta.ndim < 2 or theta.shape[0] != S or theta.shape[-1] != 2:
        raise InputError(
            f"Angles must have shape ({S}, N, 2) — one (θ1, θ2) pair per station and point "
            f"— or ({S}, ..., 2) for a batch; got {theta.shape}."
        )
    if np.any(np.isinf(theta)):
        raise InputError("Scan angles contain infinity.", "Check the capture for corrupt events.")
    batch_shape = theta.shape[1:-1]
    sig = _as_float_array(sigma, "Angle sigmas")
    if sig.ndim == 1 and sig.size == S and theta.ndim > 2:
        sig = sig.reshape(S, *([1] * (theta.ndim - 1)))
    try:
        sig = np.broadcast_to(sig, theta.shape)
    except ValueError:
        raise InputError(
            f"Angle sigmas of shape {np.shape(sigma)} do not fit angles of shape {theta.shape}.",
            "Give one sigma, one per station, or one per angle.",
        ) from None
    observed = np.isfinite(theta)
    if np.any(~np.isfinite(sig[observed])) or np.any(sig[observed] <= 0):
        raise InputError("Angle sigmas must be positive and finite.")
    M = int(np.prod(batch_shape)) if batch_shape else 1
    return (
        stations,
        theta.reshape(S, M, 2),
        np.ascontiguousarray(sig.reshape(S, M, 2)),
        batch_shape,
    )


# ---------------------------------------------------------------------------- 3×3 algebra
def _solve_normal(H: np.ndarray, g: np.ndarray):
    """Solve H x = g for stacks of symmetric 3×3 systems; returns (x, H⁻¹, determined).

    Closed-form (adjugate) inverse: an order of magnitude faster than LAPACK for 3×3 stacks.
    A point counts as determined when 27 det H / tr(H)³ — a lower bound on 27 λmin/λmax —
    exceeds the singularity ratio.
    """
    a, b, c = H[:, 0, 0], H[:, 0, 1], H[:, 0, 2]
    d, e, f = H[:, 1, 1], H[:, 1, 2], H[:, 2, 2]
    adj = np.empty_like(H)
    adj[:, 0, 0] = d * f - e * e
    adj[:, 0, 1] = adj[:, 1, 0] = c * e - b * f
    adj[:, 0, 2] = adj[:, 2, 0] = b * e - c * d
    adj[:, 1, 1] = a * f - c * c
    adj[:, 1, 2] = adj[:, 2, 1] = b * c - a * e
    adj[:, 2, 2] = a * d - b * b
    det = a * adj[:, 0, 0] + b * adj[:, 0, 1] + c * adj[:, 0, 2]
    trace = a + d + f
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        determined = (trace > 0) & (27.0 * det > _SINGULAR_RATIO * trace**3)
        H_inv = adj / np.where(determined, det, np.nan)[:, None, None]
    x = np.einsum("mab,mb->ma", H_inv, g)
    return x, H_inv, determined


def _normal_equations(J: np.ndarray, r: np.ndarray, w: np.ndarray):
    """JᵀWJ (M, 3, 3) and JᵀWr (M, 3) from J (S, M, 2, 3), r and w (S, M, 2)."""
    Jw = J * w[..., None]
    H = np.einsum("smja,smjb->mab", Jw, J)
    g = np.einsum("smja,smj->ma", Jw, r)
    return H, g


# ---------------------------------------------------------------------------- models
def _planes(stations: tuple[Station, ...], theta: np.ndarray):
    """World planes (S, M, 2, 3) and offsets (S, M, 2) of all observations (0 unobserved)."""
    S, M = theta.shape[:2]
    normals = np.zeros((S, M, 2, 3))
    offsets = np.zeros((S, M, 2))
    observed = np.isfinite(theta)
    for s, station in enumerate(stations):
        n, d = station.planes(np.where(observed[s], theta[s], 0.0))
        normals[s] = np.where(observed[s][..., None], n, 0.0)
        offsets[s] = np.where(observed[s], d, 0.0)
    return normals, offsets


def _linear_solution(normals, offsets, w):
    """001 eq 15 (with eq 41's weights w): p = (AᵀWA)⁻¹ AᵀW B, rows a = n_w, b = −d_w."""
    H, g = _normal_equations(normals, -offsets, w)
    return _solve_normal(H, g)


def _angle_model(stations, theta, inv_sigma, points, observed):
    """Weighted angle residuals r = (θ − θ̂)/σ (S, M, 2), their Jacobian ∂θ̂/∂p / σ
    (S, M, 2, 3) and a mask (M,) of points where an observed fan cannot reach the point."""
    S, M = theta.shape[:2]
    r = np.zeros((S, M, 2))
    J = np.zeros((S, M, 2, 3))
    unreachable = np.zeros(M, dtype=bool)
    finite = np.all(np.isfinite(points), axis=1)
    safe = np.where(finite[:, None], points, 0.0)
    for s, station in enumerate(stations):
        predicted, dtheta = station.angle_jacobian(safe)
        lost = observed[s] & ~np.isfinite(predicted)
        unreachable |= lost.any(axis=1)
        use = observed[s] & ~lost
        r[s] = np.where(use, wrap_angle(theta[s] - np.where(use, predicted, 0.0)), 0.0)
        J[s] = np.where(use[..., None], dtheta, 0.0)
    r *= inv_sigma
    J *= inv_sigma[..., None]
    return r, J, unreachable | ~finite


def _gauss_newton(stations, theta, inv_sigma, observed, w, start, active):
    """Per-point Gauss–Newton on the weighted angle residuals, vectorized over points.

    A step that raises a point's cost (or moves it beyond a fan) is halved for that point
    only. Returns (points, r, J, converged, iterations).
    """
    P = start.copy()
    r, J, bad = _angle_model(stations, theta, inv_sigma, P, observed)
    cost = np.where(bad, np.inf, np.einsum("smj,smj->m", w, r * r))
    damping = np.ones(len(P))
    active = active & ~bad
    converged = ~active
    iterations = 0
    while iterations < _MAX_GN_ITERATIONS:
        idx = np.flatnonzero(active & ~converged)
        if idx.size == 0:
            break
        iterations += 1
        H, g = _normal_equations(J[:, idx], r[:, idx], w[:, idx])
        full_step, _, ok = _solve_normal(H, g)
        full_step = np.where(ok[:, None], full_step, 0.0)
        step = full_step * damping[idx, None]
        trial = P[idx] + step
        r_t, J_t, bad_t = _angle_model(
            stations, theta[:, idx], inv_sigma[:, idx], trial, observed[:, idx]
        )
        cost_t = np.where(bad_t, np.inf, np.einsum("smj,smj->m", w[:, idx], r_t * r_t))
        better = cost_t <= cost[idx]
        accepted = idx[better]
        P[accepted] = trial[better]
        r[:, accepted] = r_t[:, better]
        J[:, accepted] = J_t[:, better]
        # At the minimum a full step is below rounding and may not lower the cost: stop
        # on the size of the Gauss–Newton step itself, not only on accepted steps.
        scale = 1.0 + np.linalg.norm(P[idx], axis=1)
        small = np.linalg.norm(full_step, axis=1) <= _STEP_TOL * scale
        cost[accepted] = cost_t[better]
        damping[idx] = np.where(better, np.minimum(1.0, damping[idx] * 2.0), damping[idx] * 0.5)
        converged[idx] |= small | ~ok | (damping[idx] < 1e-6)
    return P, r, J, converged & active, iterations


def _flat(a: np.ndarray) -> np.ndarray:
    """(S, M, 2, ...) → (M, 2S, ...): the observations of each point side by side."""
    S, M = a.shape[:2]
    return np.moveaxis(a, 1, 0).reshape(M, 2 * S, *a.shape[3:])


def _unflat(a: np.ndarray, S: int) -> np.ndarray:
    """(M, 2S) → (S, M, 2)."""
    return np.moveaxis(a.reshape(a.shape[0], S, 2), 0, 1)


def _residual_covariance(A, w, N_inv, prior):
    """Covariance (M, K, K) of the residuals v = (I − H) ε of the weighted least-squares
    estimate with hat H = A N⁻¹ Aᵀ W, for errors ε of diagonal covariance ``prior``.

    A (M, K, 3), w and prior (M, K). It holds whatever the weights: a rejected observation
    (w = 0) gets the variance of its prediction error, 1 + a N⁻¹ aᵀ in prior units.
    """
    K = A.shape[1]
    H = np.einsum("mka,mab,mlb->mkl", A, np.nan_to_num(N_inv), A) * w[:, None, :]
    I_H = np.eye(K) - H
    return np.einsum("mkl,ml,mjl->mkj", I_H, prior, I_H)


def _by_point(reweight, u, current, Q):
    """Apply a robust ``reweight`` (see :meth:`RobustWeights.reweight`) to arrays laid out
    (S, M, 2), with the correlations of the standardized residuals from their covariance
    Q (M, 2S, 2S)."""
    S, M = u.shape[:2]
    columns = np.arange(M)
    diagonal = np.einsum("mkk->mk", Q)

    def correlation(a, b):
        with np.errstate(invalid="ignore", divide="ignore"):
            rho = Q[columns, a, b] / np.sqrt(diagonal[columns, a] * diagonal[columns, b])
        return np.nan_to_num(rho, nan=1.0)

    weights, inseparable = reweight(_flat(u).T, _flat(current).T, correlation)
    return _unflat(weights.T, S), inseparable


class _Block:
    """One block of points (S stations, M points, 2 fans) of :func:`intersect`: the
    observations and their planes, and the two computations every round needs."""

    def __init__(self, stations, theta, sig, method):
        self.stations, self.theta, self.method = stations, theta, method
        self.M = theta.shape[1]
        self.observed = np.isfinite(theta)
        self.inv_sigma = np.where(self.observed, 1.0 / sig, 0.0)
        self.normals, self.offsets = _planes(stations, theta)

    def solve(self, idx, w_sub, start):
        """Estimate the points ``idx`` with weights ``w_sub`` (S, len(idx), 2).

        Returns (P, r, J, H_inv, determined, converged, iterations) for those points.
        """
        stations = self.stations
        th, inv_s, obs = self.theta[:, idx], self.inv_sigma[:, idx], self.observed[:, idx]
        P_lin, _, det_lin = _linear_solution(self.normals[:, idx], self.offsets[:, idx], w_sub)
        if self.method == "linear":
            P = P_lin
            r, J, bad = _angle_model(stations, th, inv_s, P, obs)
            converged, iters = det_lin & ~bad, 1
        else:
            begin = np.where(np.isfinite(start), start, P_lin)
            P, r, J, converged, iters = _gauss_newton(
                stations, th, inv_s, obs, w_sub, begin, det_lin
            )
        H, _ = _normal_equations(J, np.zeros_like(r), w_sub)
        _, H_inv, determined = _solve_normal(H, np.zeros((len(idx), 3)))
        determined &= det_lin
        return P, r, J, H_inv, determined, converged & determined, iters

    def standardized(self, idx, P, r, J, w_sub, H_inv):
        """Standardized residuals (S, n, 2) of points ``idx`` and their covariance Q."""
        obs = self.observed[:, idx]
        if self.method == "ml":
            v, A, N_inv, prior = r, J, H_inv, np.ones_like(r)
        else:
            # 001 eq 41's residuals are plane distances e, each with σ_e = σ_θ × its lever
            # arm, and the hat matrix is that of the unweighted estimator actually used.
            n = self.normals[:, idx]
            v = np.einsum("smja,ma->smj", n, np.nan_to_num(P)) + self.offsets[:, idx]
            prior = 1.0 / np.maximum(np.sum(J * J, axis=-1), 1e-300)  # σ_e², J = ∂θ/∂p / σ_θ
            Hl, _ = _normal_equations(n, np.zeros_like(v), w_sub)
            A, (_, N_inv, _) = n, _solve_normal(Hl, np.zeros((len(idx), 3)))
        Q = _residual_covariance(_flat(A), _flat(w_sub), N_inv, _flat(np.where(obs, prior, 1.0)))
        q = _unflat(np.einsum("mkk->mk", Q), len(self.stations))
        testable = obs & (q > _MIN_REDUNDANCY_NUMBER * np.where(obs, prior, 1.0))
        return np.where(testable, v / np.sqrt(np.where(testable, q, 1.0)), np.nan), Q


@dataclass
class _BlockState:
    """The block's current solution, updated point by point as the reweighting goes."""

    w: np.ndarray
    P: np.ndarray
    r: np.ndarray
    J: np.ndarray
    H_inv: np.ndarray
    determined: np.ndarray
    converged: np.ndarray
    iterations: int
    u: np.ndarray | None = None
    Q: np.ndarray | None = None
    unresolved: np.ndarray | None = None
    robust_iterations: int = 0


def _solve_block(stations, theta, sig, weight_fn, method, sigma0):
    """:func:`intersect` on one block of points (S, M, 2): a dict of flat result arrays
    (points first), the Gauss–Newton and the reweighting iteration counts."""
    block = _Block(stations, theta, sig, method)
    everything = np.arange(block.M)
    w = block.observed.astype(float)
    state = _BlockState(w, *block.solve(everything, w, np.full((block.M, 3), np.nan)))
    state.u, state.Q = block.standardized(everything, state.P, state.r, state.J, w, state.H_inv)
    state.unresolved = np.zeros(block.M, dtype=bool)
    if weight_fn is not None:
        # A redescending function (IGG rejects) needs a robust start: least squares smears a
        # gross error over the other residuals, and rejecting on those would throw good
        # observations away. So the monotone part (Huber with the same k0, a convex problem)
        # runs first — a few rounds, enough for a start — then the full weight function.
        phases = (
            [(weight_fn, _MAX_ROBUST_ITERATIONS)]
            if weight_fn.k1 is None
            else [
                (RobustWeights("huber", weight_fn.k0), _WARM_UP_ROUNDS),
                (weight_fn, _MAX_ROBUST_ITERATIONS),
            ]
        )
        for phase, max_rounds in phases:
            _reweight_phase(block, state, phase, max_rounds, sigma0)
    return _block_results(block, state), int(state.iterations), int(state.robust_iterations)


def _reweight_phase(block: _Block, state: _BlockState, phase, max_rounds: int, sigma0):
    """Up to ``max_rounds`` rounds of one robust weight function over the points still
    moving; a point whose gross error cannot be located is flagged and keeps the weights it
    had before the phase."""
    observed, w = block.observed, state.w
    fallback = w.copy()
    pending = state.determined & ~state.unresolved
    rounds = 0
    while pending.any() and rounds < max_rounds:
        idx = np.flatnonzero(pending)
        w_new, inseparable = _by_point(
            phase.reweight, state.u[:, idx] / sigma0, w[:, idx], state.Q[idx]
        )
        w_new *= observed[:, idx]
        # A point whose gross error cannot be located — the suspects are inseparable, or the
        # reweighted planes no longer fix the point — keeps its earlier weights, flagged.
        Hn, _ = _normal_equations(block.normals[:, idx], np.zeros_like(w_new), w_new)
        _, _, still = _solve_normal(Hn, np.zeros((len(idx), 3)))
        lost = inseparable | ~still
        state.unresolved[idx[lost]] = True
        w_new[:, lost] = fallback[:, idx[lost]]
        changed = np.max(np.abs(w_new - w[:, idx]), axis=(0, 2)) > _WEIGHT_TOL
        pending[idx[~changed | lost]] = False  # a flagged point is final
        idx, w_new = idx[changed], w_new[:, changed]
        if idx.size == 0:
            break
        rounds += 1
        state.robust_iterations += 1
        w[:, idx] = w_new
        P_i, r_i, J_i, H_i, det_i, conv_i, state.iterations = block.solve(idx, w_new, state.P[idx])
        # Reweighting converges linearly; stop a point once it moves by less than a
        # hundredth of its standard deviation, whatever its weights still do.
        move2 = np.sum((P_i - state.P[idx]) ** 2, axis=1)
        variance = np.trace(H_i, axis1=1, axis2=2) / 3.0
        with np.errstate(invalid="ignore"):
            pending[idx[move2 < _SETTLED_MOVE**2 * variance]] = False
        state.P[idx], state.r[:, idx], state.J[:, idx], state.H_inv[idx] = P_i, r_i, J_i, H_i
        state.determined[idx] &= det_i
        state.converged[idx] = conv_i
        state.u[:, idx], state.Q[idx] = block.standardized(idx, P_i, r_i, J_i, w_new, H_i)
    # Weights still changing after the last round mean the reweighting oscillates.
    if max_rounds == _MAX_ROBUST_ITERATIONS:
        state.converged &= ~pending


def _block_results(block: _Block, state: _BlockState) -> dict:
    """The block's flat result arrays, NaN where a point is not determined."""
    observed, w, r, P = block.observed, state.w, state.r, state.P
    determined = state.determined
    predicted_ok = np.isfinite(P).all(axis=1)
    residuals = np.where(observed, r / np.where(observed, block.inv_sigma, 1.0), np.nan)
    residuals_mm = np.einsum("smja,ma->smj", block.normals, np.nan_to_num(P)) + block.offsets
    residuals_mm = np.where(observed, residuals_mm, np.nan)
    used = (w > 0) & observed
    redundancy = used.sum(axis=(0, 2)) - 3
    chi2 = np.einsum("smj,smj->m", w, r * r)
    with np.errstate(invalid="ignore", divide="ignore"):
        variance_factors = np.where(redundancy > 0, chi2 / redundancy, np.nan)
    variance_factors[~determined] = np.nan
    return {
        "points": np.where((determined & predicted_ok)[:, None], P, np.nan),
        "covariances": np.where(determined[:, None, None], state.H_inv, np.nan),
        "residuals": residuals,
        "residuals_mm": residuals_mm,
        "normalized_residuals": np.where(observed, state.u, np.nan),
        "weights": np.where(observed, w, np.nan),
        "variance_factors": variance_factors,
        "redundancy": redundancy,
        "determined": determined,
        "unresolved": state.unresolved,
        "converged": state.converged,
    }


# ---------------------------------------------------------------------------- public API
def intersect(
    stations,
    angles,
    robust: str | RobustWeights | None = None,
    *,
    sigma=DEFAULT_SIGMA,
    method: Literal["ml", "linear"] = "ml",
    scale: Literal["apriori", "mad"] = "apriori",
) -> IntersectionResult:
    """Receiver positions from scan angles of stations with known poses.

    Points whose observations cannot fix them are NaN with ``determined`` False.

    Parameters
    ----------
    stations : sequence of Station or (transmitter, rotation, translation)
        The poses ``world_from_tx`` (mm).
    angles : array_like (S, N, 2) or (S, *batch, 2)
        Scan angles in rad, NaN where unseen.
    robust : {None, "igg", "huber"} or RobustWeights
        Plain least squares, IGG (001 eq 42) or Huber reweighting.
    sigma : float or array_like
        A-priori standard deviation of one scan angle (rad): a scalar, one per station
        (S,), or an array broadcastable to ``angles``.
    method : {"ml", "linear"}
        Angle-domain maximum likelihood (default) or 001 eq 15's linear intersection.
    scale : {"apriori", "mad"}
        How the robust weights standardize: "apriori" trusts ``sigma`` (σ0 = 1); "mad"
        estimates σ0 from the median absolute standardized residual of the whole batch
        (needs at least 20 testable residuals, else the a-priori one is used).

    Returns
    -------
    IntersectionResult
        Points with covariances, residuals, weights and per-point variance factors.

    Raises
    ------
    TooFewObservationsError
        When no point at all can be determined.
    InputError
        Shapes that do not fit, bad sigmas, no points.

    Examples
    --------
    001's two transmitters intersecting the six receivers of its frame, noise-free:

    >>> import numpy as np
    >>> from core.scenes import seed001 as sc
    >>> stations, frame = sc.table_i_stations(), sc.table_i_frame()
    >>> result = intersect(stations, sc.observe(stations, frame))
    >>> result.points.shape, bool(np.abs(result.points - frame).max() < 1e-6)
    ((6, 3), True)
    """
    if method not in ("ml", "linear"):
        raise InputError(f"Unknown intersection method {method!r}; use 'ml' or 'linear'.")
    if scale not in ("apriori", "mad"):
        raise InputError(f"Unknown scale {scale!r}; use 'apriori' or 'mad'.")
    weight_fn = robust_weights(robust)
    stations, theta, sig, batch_shape = _prepare(stations, angles, sigma)
    S, M = theta.shape[:2]
    if S < 2:
        raise TooFewObservationsError(
            "Intersection needs at least two stations; one transmitter gives only a line.",
            "Add a second transmitter that sees the receivers.",
        )
    if M == 0:
        raise InputError(
            f"angles hold no points (shape {np.shape(angles)}): nothing to intersect.",
            "Pass at least one receiver's scan angles from each station.",
        )
    blocks = [slice(i, min(i + _BLOCK_POINTS, M)) for i in range(0, M, _BLOCK_POINTS)]
    sigma0 = 1.0
    if weight_fn is not None and scale == "mad":
        # The scale is pooled over the whole batch, from the plain solution's residuals.
        pooled = []
        for block in blocks:
            plain, _, _ = _solve_block(stations, theta[:, block], sig[:, block], None, method, 1.0)
            u = plain["normalized_residuals"][:, plain["determined"]]
            pooled.append(u[np.isfinite(u)])
        testable = np.concatenate(pooled)
        if testable.size >= MIN_SCALE_SAMPLE:
            sigma0 = mad_scale(testable)
    parts, iterations, robust_iterations = [], 0, 0
    for block in blocks:
        arrays, gn, rounds = _solve_block(
            stations, theta[:, block], sig[:, block], weight_fn, method, sigma0
        )
        parts.append(arrays)
        iterations, robust_iterations = max(iterations, gn), max(robust_iterations, rounds)
    per_point = {
        "points",
        "covariances",
        "variance_factors",
        "redundancy",
        "determined",
        "unresolved",
        "converged",
    }
    merged = {
        k: np.concatenate([p[k] for p in parts], axis=0 if k in per_point else 1) for k in parts[0]
    }
    if not merged["determined"].any():
        raise TooFewObservationsError(
            "No point is determined: each needs fans of at least two stations, and the "
            "point must not lie on the line through them.",
            "Check that the receivers are seen by two or more transmitters.",
        )

    def out(a, lead=()):
        return a.reshape(*lead, *batch_shape, *a.shape[len(lead) + 1 :])

    return IntersectionResult(
        **{k: out(v) if k in per_point else out(v, (S,)) for k, v in merged.items()},
        method=method,
        robust="none" if weight_fn is None else weight_fn.name,
        scale=float(sigma0),
        iterations=iterations,
        robust_iterations=robust_iterations,
    )


def predict_covariance(stations, points, sigma=DEFAULT_SIGMA) -> np.ndarray:
    """Covariance (N, 3, 3) in mm² that ML intersection will have at ``points`` (N, 3).

    From the station poses and the angle sigma alone, no simulated data: (Σ JᵀJ/σ²)⁻¹ over
    every fan that reaches the point (including a transmitter's ``max_elevation``), i.e. the
    Cramér–Rao bound. NaN where the fans that reach a point cannot fix it. ``sigma`` is a
    scalar, one per station (S,), or an array (S, N, 2).
    """
    stations = as_stations(stations)
    P = _as_float_array(points, "Points")
    if P.ndim != 2 or P.shape[1] != 3 or not np.all(np.isfinite(P)):
        raise InputError(f"Points must be a finite (N, 3) array in mm; got shape {P.shape}.")
    S, N = len(stations), len(P)
    sig = _as_float_array(sigma, "Angle sigmas")
    if sig.ndim == 1 and sig.size == S:
        sig = sig[:, None, None]
    sig = np.broadcast_to(sig, (S, N, 2))
    if np.any(~np.isfinite(sig)) or np.any(sig <= 0):
        raise InputError("Angle sigmas must be positive and finite.")
    out = np.empty((N, 3, 3))
    for start in range(0, N, _BLOCK_POINTS):  # planning maps may have millions of points
        block = slice(start, min(start + _BLOCK_POINTS, N))
        n = block.stop - block.start
        J = np.zeros((S, n, 2, 3))
        for s, station in enumerate(stations):
            seen = np.isfinite(station.predict_angles(P[block]))
            _, dtheta = station.angle_jacobian(P[block])
            J[s] = np.where(seen[..., None], dtheta / sig[s, block][..., None], 0.0)
        H, _ = _normal_equations(J, np.zeros((S, n, 2)), np.ones((S, n, 2)))
        out[block] = _solve_normal(H, np.zeros((n, 3)))[1]
    return out
