"""The head's revolution clock, fitted robustly to the strobe times of a capture.

The strobe times of all receivers are fitted against the (unwrapped, 32-bit) revolution
counter, ``t0(k) = c0 + c1 k + c2 k²``, plus one fixed latency per receiver channel: that
gives the period at every revolution and its drift (``c2``), even for revolutions whose own
next strobe is missing. Events whose strobe does not fit are the fit's outliers. The robust
medians it rests on are here too; :mod:`core.capture.averaging` uses them for the angles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.stats.robust import MAD_TO_SIGMA

# Timing tolerances are never tighter than this many ticks: rounding to ticks alone moves a
# time by up to half a tick, and a noise-free clock has a MAD of zero.
TICK_FLOOR = 3.0


def nan_median(values: np.ndarray) -> np.ndarray:
    """Median along the last axis ignoring NaN (NaN where a row is empty), without the
    per-row overhead or the warnings of ``np.nanmedian``."""
    shape = values.shape
    flat = values.reshape(-1, shape[-1])
    ordered = np.sort(flat, axis=-1)  # NaN sorts last
    count = shape[-1] - np.isnan(flat).sum(axis=-1)
    rows = np.arange(len(flat))
    lo = np.maximum((count - 1) // 2, 0)
    hi = np.minimum(count // 2, shape[-1] - 1)
    median = 0.5 * (ordered[rows, lo] + ordered[rows, hi])
    return np.where(count > 0, median, np.nan).reshape(shape[:-1])


def median(values: np.ndarray) -> float:
    """Median of a non-empty 1-D array; ``np.median``'s generality costs more than the
    partition itself on the sizes a capture has."""
    n = len(values)
    half = n // 2
    if n % 2:
        return float(np.partition(values, half)[half])
    part = np.partition(values, (half - 1, half))
    return 0.5 * (float(part[half - 1]) + float(part[half]))  # int64 ticks must not overflow


def robust_sigma(residuals: np.ndarray) -> float:
    if len(residuals) == 0:
        return 0.0
    return MAD_TO_SIGMA * median(np.abs(residuals - median(residuals)))


def unwrap_revolutions(revolution: np.ndarray, good: np.ndarray) -> np.ndarray:
    """The 32-bit revolution counter as signed offsets from the middle of the good data."""
    rev = revolution.astype(np.int64)
    if not good.any():
        return rev - rev.min(initial=0)
    reference = rev[good][0]
    offset = (rev - reference + 2**31) % 2**32 - 2**31
    reference = (reference + int(median(offset[good]))) % 2**32
    return (rev - reference + 2**31) % 2**32 - 2**31


@dataclass(frozen=True)
class StrobeClock:
    """``t0(k) = c0 + c1 k + c2 k²`` in ticks relative to ``origin``."""

    c0: float
    c1: float
    c2: float

    def strobe(self, k: np.ndarray) -> np.ndarray:
        return self.c0 + k * (self.c1 + self.c2 * k)

    def period(self, k: np.ndarray) -> np.ndarray:
        """Duration of revolution k, ``t0(k + 1) − t0(k)`` — what 000 eq 4 calls T."""
        return self.c1 + self.c2 * (2.0 * k + 1.0)


def group_median(values: np.ndarray, groups: np.ndarray, count: int) -> np.ndarray:
    """Median of ``values`` per group 0..count−1 (0 for an empty group), vectorized."""
    out = np.zeros(count)
    m = len(values)
    if m == 0:
        return out
    # Sort by (group, value) through the values' ranks: one float and one integer sort cost
    # less than lexsort, and ranks keep even absurd values in order.
    by_value = np.argsort(values)
    rank = np.empty(m, dtype=np.int64)
    rank[by_value] = np.arange(m)
    ordered = values[by_value][np.sort(groups * m + rank) % m]
    sizes = np.bincount(groups, minlength=count)
    starts = np.cumsum(sizes) - sizes
    last = len(values) - 1
    lo = np.minimum(starts + np.maximum(sizes - 1, 0) // 2, last)
    hi = np.minimum(starts + sizes // 2, last)
    return np.where(sizes > 0, 0.5 * (ordered[lo] + ordered[hi]), out)


def _fit_clock(k: np.ndarray, t: np.ndarray, tn: np.ndarray, threshold: float):
    """Robust fit of one clock ``t0 = c0 + c1 k + c2 k²`` to strobe times ``t`` (ticks, float)
    against revolutions ``k``. Returns ``(clock, inliers)`` or None when the data cannot
    define a period. ``tn`` holds each event's own period (NaN where unknown) for a start."""
    own = tn[np.isfinite(tn) & (tn > 0)]
    from_own = bool(own.size >= len(t) // 2 and own.size)
    if from_own:
        period0 = median(own)
    else:  # too few events know their next strobe: slopes between revolutions instead
        order = np.lexsort((t, k))
        dk = np.diff(k[order])
        steps = dk > 0
        if not steps.any():
            return None
        period0 = median(np.diff(t[order])[steps] / dk[steps])
    if not np.isfinite(period0) or period0 <= 0:
        return None
    # Robust straight line first; the quadratic is then fitted to what the line leaves, which
    # is small, so the normal equations lose no digits.
    c0 = median(t - period0 * k)
    remainder = t - (c0 + period0 * k)
    inliers = np.abs(remainder) <= max(threshold * robust_sigma(remainder), TICK_FLOOR)
    span = max(float(np.abs(k).max()), 1.0)
    clock = None
    for _ in range(2):
        u = k[inliers] / span
        if u.size and u.min() == u.max() and from_own:
            # One revolution (the first or last of a capture block): its strobes and their
            # own next strobes are the whole clock there.
            return StrobeClock(c0, period0, 0.0), inliers
        if u.size < 2 or u.min() == u.max():
            return None
        r = remainder[inliers]
        # Normal equations of r ≈ a + b u + c u² from moments (u in [−1, 1]: well
        # conditioned); a straight line when only two distinct revolutions remain.
        u2 = u * u
        m = [float(u.size), u.sum(), u2.sum(), (u2 * u).sum(), (u2 * u2).sum()]
        rhs = np.array([r.sum(), (u * r).sum(), (u2 * r).sum()])
        normal = np.array([[m[0], m[1], m[2]], [m[1], m[2], m[3]], [m[2], m[3], m[4]]])
        if np.any((u > u.min()) & (u < u.max())):
            a, b, c = np.linalg.solve(normal, rhs)
        else:
            det = normal[0, 0] * normal[1, 1] - normal[0, 1] ** 2
            a = (rhs[0] * normal[1, 1] - rhs[1] * normal[0, 1]) / det
            b = (rhs[1] * normal[0, 0] - rhs[0] * normal[0, 1]) / det
            c = 0.0
        clock = StrobeClock(c0 + a, period0 + b / span, c / span**2)
        residual = t - clock.strobe(k)
        tolerance = max(threshold * robust_sigma(residual[inliers]), TICK_FLOOR)
        refined = np.abs(residual) <= tolerance
        if np.array_equal(refined, inliers):
            break  # the fit rests on the events it accepts: nothing to refine
        inliers = refined
    if clock is None or clock.c1 <= 0 or not inliers.any():
        return None
    return clock, inliers


def fit_strobe_clock(
    k: np.ndarray, t: np.ndarray, tn: np.ndarray, rows: np.ndarray, count: int, threshold: float
):
    """The head's clock from the strobe times of all receivers, and each channel's latency.

    Every receiver sees the one strobe through its own channel, whose fixed latency shifts
    its strobe and crossings alike (harmless for its angles). One common clock is fitted
    first; if that throws out most of some receiver's events — the mark of a latency, not of
    bad events — the latencies are estimated (median residual per receiver) and the clock is
    fitted again to the strobes less their latency.

    Returns ``(clock, inliers, latency)``, or ``(None, all False, zeros)`` when the data
    cannot define a period; ``rows`` gives each event's receiver row (of ``count``).
    """
    latency = np.zeros(count)
    fit = _fit_clock(k, t, tn, threshold) if len(k) else None
    if fit is not None:
        clock, inliers = fit
        lost = np.bincount(rows[~inliers], minlength=count)
        if np.any(lost > np.bincount(rows, minlength=count) // 2):
            latency = group_median(t - clock.strobe(k), rows, count)
            latency -= np.median(latency)
            fit = _fit_clock(k, t - latency[rows], tn, threshold)
    if fit is None:
        return None, np.zeros(len(k), dtype=bool), np.zeros(count)
    return fit[0], fit[1], latency
