"""From a 3×3 covariance to the figures a crew reads: "± x mm (95 %)".

A point's error δ ~ N(0, Σ) (mm). FieldCal's headline figure is the **radius of the sphere
about the estimate that holds the true point with probability p** (95 %):
P(‖δ‖ ≤ r) = p. It answers "how far off can this point be?" in one number, whatever the
shape of Σ; for an isotropic Σ = σ² I it is 2.796 σ, for an error along one line only
1.960 σ, in a plane 2.448 σ.

‖δ‖² = Σ λ_i z_i² (λ the eigenvalues of Σ, z standard normal) has no closed-form
distribution. Written in spherical coordinates, δ = ρ s(u) with ρ ~ χ₃ and u uniform on the
sphere, s(u) = √(Σ λ_i u_i²), so

    P(‖δ‖ ≤ r) = E_u[F_χ₃(r / s(u))],   E‖δ‖ = E[ρ] E_u[s(u)] = 2√(2/π) E_u[s(u)],

an integral over one octant of a smooth function, done by a product Gauss–Legendre rule
with the largest eigenvalue on the polar axis (so that even a rank-one Σ is integrated
exactly). The quantile is found by Newton's method from the Welch–Satterthwaite (Patnaik)
scaled-χ² approximation (:func:`radial_quantile_exact`). Maps need it at 10⁴–10⁶ points,
so :func:`radial_quantile` reads it from a bicubic spline of r/σ_max over the two ratios
σ_mid/σ_max and σ_min/σ_mid, each in [0, 1], on which it is smooth and even; the table is
computed once per probability with the exact method (agreement better than 1e-5, tested).
Also here: per-coordinate expanded uncertainties (k = 1.96) and
the 95 % ellipsoid (semi-axes √(χ²₃(p) λ_i)).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy import interpolate, special, stats

from core.errors import InputError

#: Coverage probability of FieldCal's expanded figures.
PROBABILITY = 0.95

_NODES_PER_AXIS = 16
_NEWTON_STEPS = 8
_TABLE_NODES = 41
_SQRT_2_OVER_PI = math.sqrt(2.0 / math.pi)


def _octant_rule(n: int):
    """Directions (K, 3) and weights (K,) integrating over the unit sphere's first octant,
    normalized to the mean: z = cos(polar angle) uniform on [0, 1], azimuth on [0, π/2]."""
    x, w = np.polynomial.legendre.leggauss(n)
    z = (x + 1) / 2
    phi = (x + 1) * np.pi / 4
    Z, PHI = np.meshgrid(z, phi, indexing="ij")
    W = np.outer(w, w) / 4.0
    rho = np.sqrt(1.0 - Z**2)
    directions = np.stack([rho * np.cos(PHI), rho * np.sin(PHI), Z], axis=-1).reshape(-1, 3)
    return directions, W.ravel()


_DIRECTIONS, _WEIGHTS = _octant_rule(_NODES_PER_AXIS)


def _eigenvalues(covariances) -> tuple[np.ndarray, tuple]:
    C = np.asarray(covariances, dtype=float)
    if C.shape[-2:] != (3, 3):
        raise InputError(f"Covariances must have shape (..., 3, 3); got {C.shape}.")
    shape = C.shape[:-2]
    flat = C.reshape(-1, 3, 3)
    finite = np.all(np.isfinite(flat), axis=(1, 2))
    lam = np.full((len(flat), 3), np.nan)
    if finite.any():
        lam[finite] = np.linalg.eigvalsh(flat[finite])  # ascending
    if np.any(lam[finite] < -1e-9 * np.maximum(lam[finite, 2:], 1e-300)):
        raise InputError("A covariance matrix is not positive semi-definite.")
    return np.maximum(lam, 0.0), shape


def _scales(lam: np.ndarray) -> np.ndarray:
    """s(u) (N, K) at the rule's directions, largest eigenvalue on the polar axis."""
    return np.sqrt(lam @ (_DIRECTIONS**2).T)  # columns (x, y, z) ↔ λ ascending


def _chi3_cdf_pdf(x: np.ndarray):
    """CDF and density of the χ distribution with 3 degrees of freedom."""
    with np.errstate(over="ignore", invalid="ignore"):
        g = _SQRT_2_OVER_PI * np.exp(-0.5 * x * x)
        cdf = special.erf(x / math.sqrt(2.0)) - x * g
        pdf = x * x * g
    big = ~np.isfinite(x) | (x > 40.0)
    return np.where(big, 1.0, cdf), np.where(big, 0.0, pdf)


def radial_probability(covariances, radius) -> np.ndarray:
    """P(‖δ‖ ≤ radius) for δ ~ N(0, Σ): (...,) for covariances (..., 3, 3), radius in mm."""
    lam, shape = _eigenvalues(covariances)
    r = np.broadcast_to(np.asarray(radius, dtype=float), shape).reshape(-1)
    s = _scales(lam)
    with np.errstate(divide="ignore", invalid="ignore"):
        cdf, _ = _chi3_cdf_pdf(r[:, None] / s)
    return (cdf @ _WEIGHTS).reshape(shape)


def _check_probability(probability: float) -> float:
    if not 0.0 < probability < 1.0:
        raise InputError(f"The probability must lie in (0, 1); got {probability}.")
    return float(probability)


def radial_quantile(covariances, probability: float = PROBABILITY) -> np.ndarray:
    """Radius r (mm) with P(‖δ‖ ≤ r) = ``probability``: (...,) for (..., 3, 3) covariances.

    NaN where the covariance is NaN (an undetermined point); 0 for a zero covariance.
    """
    spline = _quantile_table(_check_probability(probability))
    lam, shape = _eigenvalues(covariances)
    sigma = np.sqrt(lam)
    with np.errstate(divide="ignore", invalid="ignore"):
        mid = np.where(sigma[:, 2] > 0, sigma[:, 1] / sigma[:, 2], 0.0)
        low = np.where(sigma[:, 1] > 0, sigma[:, 0] / sigma[:, 1], 0.0)
    out = sigma[:, 2] * spline.ev(np.clip(mid, 0, 1), np.clip(low, 0, 1))
    out[~np.all(np.isfinite(lam), axis=1)] = np.nan
    return out.reshape(shape)


@functools.lru_cache(maxsize=8)
def _quantile_table(probability: float) -> interpolate.RectBivariateSpline:
    ratios = np.linspace(0.0, 1.0, _TABLE_NODES)
    A, B = np.meshgrid(ratios, ratios, indexing="ij")
    lam = np.stack([(A * B) ** 2, A**2, np.ones_like(A)], axis=-1)
    values = radial_quantile_exact(np.apply_along_axis(np.diag, -1, lam), probability)
    return interpolate.RectBivariateSpline(ratios, ratios, values, kx=3, ky=3)


def radial_quantile_exact(covariances, probability: float = PROBABILITY) -> np.ndarray:
    """:func:`radial_quantile` by quadrature and Newton's method at every point (slower;
    the reference the fast table is built from and tested against)."""
    probability = _check_probability(probability)
    lam, shape = _eigenvalues(covariances)
    out = np.full(len(lam), np.nan)
    total = lam.sum(axis=1)
    ok = np.isfinite(total) & (total > 0)
    out[np.isfinite(total) & (total == 0)] = 0.0
    if ok.any():
        L = lam[ok]
        tot = total[ok]
        # Welch–Satterthwaite: ‖δ‖² ≈ c χ²_ν with the same mean and variance.
        c = np.sum(L**2, axis=1) / tot
        nu = tot / c
        r = np.sqrt(c * stats.chi2.ppf(probability, nu))
        s = _scales(L)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_s = np.where(s > 0, 1.0 / s, np.inf)
        for _ in range(_NEWTON_STEPS):
            with np.errstate(invalid="ignore"):
                cdf, pdf = _chi3_cdf_pdf(r[:, None] * inv_s)
            F = cdf @ _WEIGHTS
            dF = np.nan_to_num(pdf * inv_s, posinf=0.0) @ _WEIGHTS
            step = (F - probability) / np.maximum(dF, 1e-300)
            r = np.maximum(r - step, 0.5 * r)  # never past zero
        out[ok] = r
    return out.reshape(shape)


def mean_radial_error(covariances) -> np.ndarray:
    """E‖δ‖ (mm) for δ ~ N(0, Σ) — the "mean error Δd" that 001 reports (eq 44)."""
    lam, shape = _eigenvalues(covariances)
    return (2.0 * _SQRT_2_OVER_PI * (_scales(lam) @ _WEIGHTS)).reshape(shape)


def coordinate_expanded(covariances, probability: float = PROBABILITY) -> np.ndarray:
    """Per-coordinate expanded uncertainties k σ (..., 3), k the two-sided normal factor
    (1.96 at 95 %)."""
    C = np.asarray(covariances, dtype=float)
    k = stats.norm.ppf((1.0 + probability) / 2.0)
    return k * np.sqrt(np.einsum("...ii->...i", C))


def ellipsoid(covariances, probability: float = PROBABILITY) -> tuple[np.ndarray, np.ndarray]:
    """The ``probability`` confidence ellipsoid: semi-axes (..., 3) in mm, largest first, and
    their unit directions as columns (..., 3, 3). Semi-axis i is √(χ²₃(p) λ_i)."""
    C = np.asarray(covariances, dtype=float)
    if C.shape[-2:] != (3, 3):
        raise InputError(f"Covariances must have shape (..., 3, 3); got {C.shape}.")
    lam, vec = np.linalg.eigh(C)
    scale = stats.chi2.ppf(probability, 3)
    return np.sqrt(scale * np.maximum(lam[..., ::-1], 0.0)), vec[..., ::-1]
