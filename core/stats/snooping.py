"""Data snooping: outlier tests and reliability of least-squares adjustments.

* Baarda's w-test (data snooping): ``w = cᵀ P v / √(cᵀ P Q_vv P c)`` with the a-priori
  covariance — standard normal without a gross error, tested two-sided at level α.
* Minimal detectable bias (internal reliability): ``∇ = δ0 / √(cᵀ P Q_vv P c)`` with
  ``δ0 = z(1 − α/2) + z(power)``, the error the w-test finds with the given power.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy import stats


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
