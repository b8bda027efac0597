"""Statistics of least-squares adjustments: outlier tests, reliability and robust weights.

* Baarda's w-test (data snooping): ``w = cᵀ P v / √(cᵀ P Q_vv P c)`` with the a-priori
  covariance — standard normal without a gross error, tested two-sided at level α.
* Minimal detectable bias (internal reliability): ``∇ = δ0 / √(cᵀ P Q_vv P c)`` with
  ``δ0 = z(1 − α/2) + z(power)``, the error the w-test finds with the given power.
* IGG weights (001 eq 42, after Zhou Jiangwen): 1 below ``c``, ``c/|u|`` between ``c`` and
  ``b``, 0 from ``b`` on, for standardized residuals ``u``.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy import stats

from core.errors import InputError


@functools.lru_cache(maxsize=64)
def critical_value(alpha: float) -> float:
    """Two-sided standard-normal quantile: 3.29 for α = 0.001 (cached; ppf is slow)."""
    return float(stats.norm.ppf(1.0 - alpha / 2.0))


@functools.lru_cache(maxsize=64)
def noncentrality(alpha: float, power: float = 0.8) -> float:
    """Baarda's δ0 for a two-sided test at ``alpha`` with ``power``: 4.13 for (0.001, 0.8)."""
    return critical_value(alpha) + float(stats.norm.ppf(power))


def equivalent_normal_deviate(statistic, dof) -> np.ndarray:
    """|z| with the same two-sided significance as a χ²(dof) test statistic.

    Lets a 3-D point test share thresholds (IGG's c and b, the w-test's critical value) with
    the 1-D w-test; for dof = 1 it is exactly √statistic.
    """
    statistic = np.asarray(statistic, dtype=float)
    shape = statistic.shape
    t = statistic.reshape(-1)
    k = np.broadcast_to(np.asarray(dof, dtype=float), shape).reshape(-1)
    out = np.full(t.shape, np.nan)
    ok = np.isfinite(t) & (k > 0)
    # The log-survival keeps large statistics from collapsing to p = 0.
    p = np.exp(stats.chi2.logsf(t[ok], k[ok]))
    z = stats.norm.isf(p / 2.0)
    # Beyond double range (p underflows): any huge value does; √T keeps the order.
    out[ok] = np.where(p > 0.0, z, np.sqrt(t[ok]))
    out[np.isposinf(t) & (k > 0)] = np.inf
    return out.reshape(shape)


def igg_weights(standardized, c: float = 1.5, b: float = 3.0) -> np.ndarray:
    """IGG weight function (001 eq 42) of standardized residuals; NaN residuals weigh 1."""
    if not 0.0 < c < b:
        raise InputError(
            f"IGG thresholds must satisfy 0 < c < b; got c = {c}, b = {b}.",
            "The usual choice is c = 1.5 and b = 3.0 (in standard deviations).",
        )
    u = np.abs(np.asarray(standardized, dtype=float))
    q = np.ones_like(u)
    middle = (u >= c) & (u < b)
    q[middle] = c / u[middle]
    q[u >= b] = 0.0
    return q
