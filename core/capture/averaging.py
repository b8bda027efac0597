"""Posture capture: from a stream of sweep events to averaged scan angles with their scatter.

One posture of the array is held still for a capture of about 2 s (003 §6: the uncertainty
falls quickly up to ~0.5 s and little beyond ~2 s). Every revolution of the head gives each
receiver one sweep event; :func:`average_sweeps` turns the events of one transmitter into,
per receiver and fan, the mean scan angle, the scatter of one revolution, the standard error
of the mean, and how many revolutions were used, rejected or missing — and says why.

The steps, in order (each rejection is counted under its reason, see
:data:`REJECTION_REASONS`):

1. Events of other transmitters are ignored; events of receivers not in the array, without a
   strobe, with negative times, or flagged by the front end are rejected.
2. **The head's revolution clock.** The strobe times of all receivers are fitted robustly
   against the (unwrapped, 32-bit) revolution counter, ``t0(k) = c0 + c1 k + c2 k²`` plus
   one fixed latency per receiver channel: that gives the period at every revolution and its
   drift (``c2``), even for revolutions whose own next strobe is missing. Events whose strobe
   does not fit (a wrong time or a wrong revolution number) are rejected.
3. Duplicated revolutions (the same receiver and revolution twice) keep the copy whose strobe
   fits best; the order of arrival does not matter.
4. **The period of each revolution** comes from consecutive strobes (000 eq 4,
   ``T = t0' − t0``): the event's own ``t0_next``, else the receiver's next revolution's
   strobe, else the fitted clock. A revolution whose own period disagrees with the head's
   (a missed strobe, a glitch) is rejected as a period jump. ``period_source="fit"`` uses the
   fitted clock throughout, for front ends whose per-receiver strobe times are unreliable
   (with good strobes it is noisier: interpolating between the strobes on either side of the
   crossings cancels part of their jitter).
5. Scan angles ``θ_j = 2π (t_j − t0) / T``
   (:func:`core.instruments.transmitter.scan_angle`); a crossing outside its revolution is
   rejected, a missing fan is counted.
6. Per receiver and fan, angles are taken relative to their circular mean (so the wrap at 2π
   does no harm) and revolutions farther than ``outlier_threshold`` robust standard
   deviations (1.4826 × MAD) from the median are rejected; the rest are averaged.
7. A fan with fewer than ``max(min_revolutions, min_coverage × revolutions)`` good
   revolutions gets no angle (NaN) and its receiver is marked unusable, never silently
   averaged.

All times are integer ticks of the front end's clock; arithmetic on them is done on
differences so that no precision is lost on long-running clocks.

:class:`PostureCapture` buffers a posture's events as a reader thread delivers them and
averages on request; the checks it shows the crew live are in :mod:`core.capture.gates`.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from core.capture.events import (
    FLAG_DEVICE_ERROR,
    FLAG_MULTIPATH,
    FLAG_PLANE1_MISSING,
    FLAG_PLANE2_MISSING,
    FLAG_SATURATED,
    MISSING_TICK,
    SWEEP_EVENT_DTYPE,
    EventBlock,
)
from core.capture.gates import (
    DEFAULT_SCATTER_LIMIT_RAD,
    DEFAULT_STILL_LIMIT_RAD,
    QualityGate,
    evaluate_gates,
)
from core.errors import InputError
from core.instruments.transmitter import TWO_PI, scan_angle, wrap_angle

#: Default capture per posture, s (003 §6: at least 1 s, preferably 2 s).
DEFAULT_DURATION_S = 2.0

#: Front-end flags that make a revolution unusable. Low signal is kept: it is noisier, and the
#: robust rejection and the scatter show that.
DEFAULT_REJECT_FLAGS = FLAG_DEVICE_ERROR | FLAG_SATURATED | FLAG_MULTIPATH

#: What each key of :attr:`AveragedAngles.rejections` counts.
REJECTION_REASONS: dict[str, str] = {
    "unknown_receiver": "events from a receiver that is not part of the array",
    "missing_strobe": "events without a strobe time",
    "negative_time": "events with a negative time stamp",
    "flagged": "events the front end flagged (device error, saturation, multipath)",
    "strobe_outlier": "events whose strobe does not fit the head's revolution clock",
    "duplicate": "second copies of a receiver's revolution",
    "period_jump": "events whose own period disagrees with the head's period",
    "plane_missing": "fan crossings not seen in a revolution (per fan)",
    "outside_revolution": "fan crossings outside their revolution (per fan)",
    "outlier": "scan angles far from the receiver's median (robust MAD test, per fan)",
}

# Scale from the median absolute deviation to the standard deviation of a normal distribution.
_MAD_TO_SIGMA = 1.482602218505602
# Timing tolerances are never tighter than this many ticks: rounding to ticks alone moves a
# time by up to half a tick, and a noise-free clock has a MAD of zero.
_TICK_FLOOR = 3.0
_COLUMNS = ("revolution", "t0", "t1", "t2", "t0_next", "flags", "host_time")


@dataclass(frozen=True)
class _Options:
    min_revolutions: int = 10
    min_coverage: float = 0.2
    outlier_threshold: float = 4.0
    period_source: Literal["strobes", "fit"] = "strobes"
    reject_flags: int = DEFAULT_REJECT_FLAGS
    gap_revolutions: int = 3

    def __post_init__(self) -> None:
        if int(self.min_revolutions) != self.min_revolutions or self.min_revolutions < 2:
            raise InputError("min_revolutions must be an integer of at least 2.")
        if not 0.0 <= self.min_coverage <= 1.0:
            raise InputError("min_coverage must lie between 0 and 1.")
        if not (np.isfinite(self.outlier_threshold) and self.outlier_threshold >= 2.0):
            raise InputError("outlier_threshold must be at least 2 (robust standard deviations).")
        if self.period_source not in ("strobes", "fit"):
            raise InputError(
                f"Unknown period_source {self.period_source!r}; use 'strobes' or 'fit'."
            )
        if int(self.gap_revolutions) != self.gap_revolutions or self.gap_revolutions < 1:
            raise InputError("gap_revolutions must be a positive integer.")


@dataclass(frozen=True, eq=False)
class AveragedAngles:
    """Averaged scan angles of one posture from one transmitter, with their statistics.

    Row ``k`` of every (N, ...) array belongs to ``receiver_ids[k]``; column ``j`` to fan j+1.

    Attributes:
        angles: (N, 2) mean θ1, θ2 in rad, in [0, 2π); NaN where a fan had too few good
            revolutions (the receiver is then unusable).
        std: (N, 2) standard deviation of one revolution's angle, rad (never below what
            rounding to ticks allows); NaN with fewer than 2 revolutions.
        standard_errors: (N, 2) standard error of the mean, rad — the sigma for ``resect``;
            it includes the correlation of consecutive revolutions that share a strobe.
        used: (N, 2) revolutions averaged.
        rejected: (N, 2) revolutions rejected (bad events count against both fans).
        missing: (N, 2) revolutions of the window in which the fan's crossing was not
            reported (receiver blocked, fan missed).
        usable: (N,) True where both fans have enough good revolutions.
        rejections: per-reason counts (keys of :data:`REJECTION_REASONS`).
        gaps: (start_host_time, end_host_time) of data gaps: those the transport noted and
            runs of at least ``gap_revolutions`` revolutions in which no receiver reported.
        period_s: head period at the middle of the window, s (NaN without data).
        drift_ppm_per_s: relative change of the period per second, ppm/s (> 0: slowing).
        drift: (N, 2) change of each angle across the window from a straight-line fit, rad
            (the array moving); drift_standard_errors: its standard error.
        longest_blocked_s: (N,) longest stretch in which a receiver reported nothing, s.
        revolutions: revolutions spanned by the window; missing_revolutions: how many of
            them no receiver reported at all.
        start_s: first revolution's strobe, s on the events' clock; duration_s: the
            window's length (revolutions × period).
    """

    receiver_ids: tuple[int, ...]
    transmitter_id: int
    tick_hz: float
    angles: np.ndarray
    std: np.ndarray
    standard_errors: np.ndarray
    used: np.ndarray
    rejected: np.ndarray
    missing: np.ndarray
    usable: np.ndarray
    rejections: dict
    gaps: list
    period_s: float
    drift_ppm_per_s: float
    drift: np.ndarray
    drift_standard_errors: np.ndarray
    longest_blocked_s: np.ndarray
    revolutions: int
    missing_revolutions: int
    start_s: float
    duration_s: float
    period_source: str

    @property
    def sigma(self) -> np.ndarray:
        """Alias of :attr:`standard_errors`, the name ``resect`` uses."""
        return self.standard_errors

    @property
    def usable_count(self) -> int:
        return int(self.usable.sum())

    @property
    def total_rejected(self) -> int:
        return int(sum(self.rejections.values()))


# ---------------------------------------------------------------------------- input checks
def as_sweep_events(events, tick_hz: float | None = None) -> np.ndarray:
    """Events as a structured array of :data:`SWEEP_EVENT_DTYPE` (a copy if converted).

    Accepts an array with the record's fields (e.g. read back from a project file with
    another byte order) or an :class:`EventBlock`, whose clock must then match ``tick_hz``.
    """
    if isinstance(events, EventBlock):
        if tick_hz is not None and not math.isclose(events.tick_hz, tick_hz, rel_tol=1e-12):
            raise InputError(
                f"These events are timed at {events.tick_hz:g} Hz, the capture at {tick_hz:g} Hz.",
                "Start a new capture for the other front end's clock.",
            )
        events = events.events
    if not isinstance(events, np.ndarray) or events.dtype.names != SWEEP_EVENT_DTYPE.names:
        raise InputError(
            "Sweep events must be a structured array of SWEEP_EVENT_DTYPE.",
            "Build them with core.capture.empty_events or events_from_seconds.",
        )
    events = events.reshape(-1)
    if events.dtype != SWEEP_EVENT_DTYPE:
        events = events.astype(SWEEP_EVENT_DTYPE)
    return events


def _check_tick_hz(tick_hz) -> float:
    try:
        value = float(tick_hz)
    except (TypeError, ValueError):
        value = float("nan")
    if not np.isfinite(value) or value <= 0:
        raise InputError(f"The tick rate must be a positive frequency in Hz; got {tick_hz!r}.")
    return value


def _check_receiver_ids(receiver_ids) -> np.ndarray:
    ids = np.asarray(receiver_ids)
    if ids.ndim != 1 or len(ids) == 0:
        raise InputError("receiver_ids must list the array's receiver IDs, in array order.")
    if not np.issubdtype(ids.dtype, np.integer):
        raise InputError(f"Receiver IDs must be integers; got {ids.dtype}.")
    if len(np.unique(ids)) != len(ids):
        raise InputError("Receiver IDs must be unique.", "Check the array definition.")
    return ids.astype(np.int64)


# ---------------------------------------------------------------------------- robust helpers
def _nan_median(values: np.ndarray) -> np.ndarray:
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


def _median(values: np.ndarray) -> float:
    """Median of a non-empty 1-D array; ``np.median``'s generality costs more than the
    partition itself on the sizes a capture has."""
    n = len(values)
    half = n // 2
    if n % 2:
        return float(np.partition(values, half)[half])
    part = np.partition(values, (half - 1, half))
    return 0.5 * (float(part[half - 1]) + float(part[half]))  # int64 ticks must not overflow


def _robust_sigma(residuals: np.ndarray) -> float:
    if len(residuals) == 0:
        return 0.0
    return _MAD_TO_SIGMA * _median(np.abs(residuals - _median(residuals)))


def _unwrap_revolutions(revolution: np.ndarray, good: np.ndarray) -> np.ndarray:
    """The 32-bit revolution counter as signed offsets from the middle of the good data."""
    rev = revolution.astype(np.int64)
    if not good.any():
        return rev - rev.min(initial=0)
    reference = rev[good][0]
    offset = (rev - reference + 2**31) % 2**32 - 2**31
    reference = (reference + int(_median(offset[good]))) % 2**32
    return (rev - reference + 2**31) % 2**32 - 2**31


@dataclass(frozen=True)
class _StrobeClock:
    """``t0(k) = c0 + c1 k + c2 k²`` in ticks relative to ``origin``."""

    c0: float
    c1: float
    c2: float

    def strobe(self, k: np.ndarray) -> np.ndarray:
        return self.c0 + k * (self.c1 + self.c2 * k)

    def period(self, k: np.ndarray) -> np.ndarray:
        """Duration of revolution k, ``t0(k + 1) − t0(k)`` — what 000 eq 4 calls T."""
        return self.c1 + self.c2 * (2.0 * k + 1.0)


def _group_median(values: np.ndarray, groups: np.ndarray, count: int) -> np.ndarray:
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
    if own.size >= len(t) // 2 and own.size:
        period0 = _median(own)
    else:  # too few events know their next strobe: slopes between revolutions instead
        order = np.lexsort((t, k))
        dk = np.diff(k[order])
        steps = dk > 0
        if not steps.any():
            return None
        period0 = _median(np.diff(t[order])[steps] / dk[steps])
    if not np.isfinite(period0) or period0 <= 0:
        return None
    # Robust straight line first; the quadratic is then fitted to what the line leaves, which
    # is small, so the normal equations lose no digits.
    c0 = _median(t - period0 * k)
    remainder = t - (c0 + period0 * k)
    inliers = np.abs(remainder) <= max(threshold * _robust_sigma(remainder), _TICK_FLOOR)
    span = max(float(np.abs(k).max()), 1.0)
    clock = None
    for _ in range(2):
        u = k[inliers] / span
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
        clock = _StrobeClock(c0 + a, period0 + b / span, c / span**2)
        residual = t - clock.strobe(k)
        tolerance = max(threshold * _robust_sigma(residual[inliers]), _TICK_FLOOR)
        refined = np.abs(residual) <= tolerance
        if np.array_equal(refined, inliers):
            break  # the fit rests on the events it accepts: nothing to refine
        inliers = refined
    if clock is None or clock.c1 <= 0 or not inliers.any():
        return None
    return clock, inliers


def _fit_strobe_clock(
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
            latency = _group_median(t - clock.strobe(k), rows, count)
            latency -= np.median(latency)
            fit = _fit_clock(k, t - latency[rows], tn, threshold)
    if fit is None:
        return None, np.zeros(len(k), dtype=bool), np.zeros(count)
    return fit[0], fit[1], latency


def _longest_absence(present: np.ndarray, revolutions: np.ndarray) -> np.ndarray:
    """Per row of ``present`` (N, C) over columns at ``revolutions`` (C,), ascending: the
    longest run of the window's revolutions in which that row reported nothing."""
    first, last = revolutions[0] - 1, revolutions[-1]
    seen = np.where(present, revolutions, first)
    last_seen = np.maximum.accumulate(seen, axis=1)
    before = np.concatenate([np.full((len(present), 1), first), last_seen[:, :-1]], axis=1)
    inner = np.where(present, revolutions - before - 1, 0).max(axis=1, initial=0)
    return np.maximum(inner, last - last_seen[:, -1])


def _merge_intervals(intervals) -> list[tuple[float, float]]:
    items = sorted((float(a), float(b)) for a, b in intervals)
    merged: list[list[float]] = []
    for start, end in items:
        if merged and start <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], end)
        else:
            merged.append([start, end])
    return [(a, b) for a, b in merged]


def _frozen(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


# ---------------------------------------------------------------------------- averaging
def average_sweeps(
    events,
    tick_hz: float,
    receiver_ids: Sequence[int],
    transmitter_id: int = 0,
    *,
    min_revolutions: int = 10,
    min_coverage: float = 0.2,
    outlier_threshold: float = 4.0,
    period_source: Literal["strobes", "fit"] = "strobes",
    reject_flags: int = DEFAULT_REJECT_FLAGS,
    gap_revolutions: int = 3,
    noted_gaps: Sequence[tuple[float, float]] = (),
) -> AveragedAngles:
    """Average the sweep events of one transmitter into scan angles per receiver.

    Args:
        events: structured array of :data:`SWEEP_EVENT_DTYPE` (or an :class:`EventBlock`),
            in any order, possibly with other transmitters' events, duplicates and junk.
        tick_hz: ticks per second of the events' clock.
        receiver_ids: the array's receiver IDs in array order (row k ↔ ``receiver_ids[k]``).
        transmitter_id: which transmitter's events to average.
        min_revolutions, min_coverage: a fan needs at least
            ``max(min_revolutions, min_coverage × revolutions)`` good revolutions.
        outlier_threshold: rejection limit in robust standard deviations (MAD-based), for
            the strobe clock, the periods and the angles.
        period_source: "strobes" (consecutive strobes, 000 eq 4) or "fit" (the fitted clock).
        reject_flags: front-end flag bits that reject a revolution.
        gap_revolutions: a run of at least this many revolutions without any event is a gap.
        noted_gaps: (start, end) host times at which the transport lost the link.

    Never raises for bad event contents: every bad event is counted in ``rejections``.
    """
    options = _Options(
        min_revolutions,
        min_coverage,
        outlier_threshold,
        period_source,
        reject_flags,
        gap_revolutions,
    )
    tick_hz = _check_tick_hz(tick_hz)
    ids = _check_receiver_ids(receiver_ids)
    events = as_sweep_events(events, tick_hz)
    noted = [_check_gap(a, b) for a, b in noted_gaps]
    return _Averager(ids, int(transmitter_id), tick_hz, options).run(events, noted)


def _check_gap(start, end) -> tuple[float, float]:
    try:
        a, b = float(start), float(end)
    except (TypeError, ValueError):
        a = b = float("nan")
    if not (np.isfinite(a) and np.isfinite(b)) or b < a:
        raise InputError(
            f"A data gap must run from one host time to a later one; got ({start!r}, {end!r})."
        )
    return a, b


class _Averager:
    """The steps of :func:`average_sweeps` for one transmitter (see the module docstring)."""

    def __init__(self, ids: np.ndarray, transmitter_id: int, tick_hz: float, options: _Options):
        self.ids = ids
        self.n = len(ids)
        self.transmitter_id = transmitter_id
        self.tick_hz = tick_hz
        self.options = options
        self.counts = dict.fromkeys(REJECTION_REASONS, 0)
        self.rejected = np.zeros((self.n, 2), dtype=np.int64)

    # -- bookkeeping
    def _reject_events(self, rows: np.ndarray, reason: str) -> None:
        self.counts[reason] += len(rows)
        self.rejected += np.bincount(rows, minlength=self.n)[:, None]

    def run(self, events: np.ndarray, noted_gaps) -> AveragedAngles:
        opts = self.options
        mine = events["transmitter"] == self.transmitter_id
        receiver = events["receiver"][mine]
        order = np.argsort(self.ids)
        slot = np.minimum(np.searchsorted(self.ids[order], receiver), self.n - 1)
        known = self.ids[order][slot] == receiver
        self.counts["unknown_receiver"] = int((~known).sum())
        mine[mine] = known
        # Plain columns: indexing a structured array field by field is what costs here.
        ev = {name: events[name][mine] for name in _COLUMNS}
        row = order[slot[known]]

        t0, t1, t2, tn = (ev[name] for name in ("t0", "t1", "t2", "t0_next"))
        good = np.ones(len(t0), dtype=bool)
        for reason, mask in (
            ("missing_strobe", t0 == MISSING_TICK),
            (
                "negative_time",
                ((t0 != MISSING_TICK) & (t0 < 0))
                | ((t1 != MISSING_TICK) & (t1 < 0))
                | ((t2 != MISSING_TICK) & (t2 < 0))
                | ((tn != MISSING_TICK) & (tn < 0)),
            ),
            ("flagged", (ev["flags"] & opts.reject_flags) != 0),
        ):
            bad = mask & good
            self._reject_events(row[bad], reason)
            good &= ~bad

        k = _unwrap_revolutions(ev["revolution"], good)
        origin = int(_median(t0[good])) if good.any() else 0
        t_rel = (t0 - origin).astype(float)
        own_period = np.where(tn != MISSING_TICK, (tn - t0).astype(float), np.nan)
        clock, fits, latency = _fit_strobe_clock(
            k[good], t_rel[good], own_period[good], row[good], self.n, opts.outlier_threshold
        )
        if clock is None:
            self._reject_events(row[good], "strobe_outlier")
            return self._empty(noted_gaps)
        inlier = np.zeros(len(t0), dtype=bool)
        inlier[np.flatnonzero(good)[fits]] = True
        self._reject_events(row[good & ~inlier], "strobe_outlier")
        good = inlier

        # Duplicates: keep the copy whose strobe fits the clock best.
        idx = np.flatnonzero(good)
        misfit = np.abs(t_rel[idx] - clock.strobe(k[idx]) - latency[row[idx]])
        # Columns are the revolutions that occur, not every revolution between the first and
        # the last: the grid stays as small as the data, however the counter jumps.
        revolutions, col = np.unique(k[idx], return_inverse=True)
        cell = row[idx] * len(revolutions) + col
        if np.bincount(cell).max(initial=0) > 1:
            order = np.lexsort((misfit, cell))
            first = np.ones(len(order), dtype=bool)
            first[1:] = cell[order][1:] != cell[order][:-1]
            self.counts["duplicate"] = int((~first).sum())
            idx = idx[order[first]]
            col = col[order[first]]
        kept = {name: column[idx] for name, column in ev.items()}
        return self._average(kept, row[idx], col, revolutions, origin, clock, noted_gaps)

    def _average(self, ev, row, col, ks, origin, clock, noted_gaps) -> AveragedAngles:
        opts, n = self.options, self.n
        C = len(ks)  # columns: the distinct revolutions, ascending
        K = int(ks[-1] - ks[0]) + 1  # revolutions spanned by the window
        kmin = int(ks[0])
        step = np.diff(ks)
        adjacent = step == 1  # column c + 1 is the revolution after column c
        grid = np.full((n, C), np.nan)

        def dense(values):
            out = grid.copy()
            out[row, col] = values
            return out

        t0 = ev["t0"]
        t0_grid = dense((t0 - origin).astype(float))
        host = dense(np.where(np.isfinite(ev["host_time"]), ev["host_time"], np.nan))
        crossings = []
        for name, flag in (("t1", FLAG_PLANE1_MISSING), ("t2", FLAG_PLANE2_MISSING)):
            t = ev[name]
            seen = (t != MISSING_TICK) & ((ev["flags"] & flag) == 0)
            crossings.append(dense(np.where(seen, (t - t0).astype(float), np.nan)))
        own = ev["t0_next"]
        own_period = dense(np.where(own != MISSING_TICK, (own - t0).astype(float), np.nan))

        fitted = np.broadcast_to(clock.period(ks.astype(float)), (n, C))
        reported_event = np.isfinite(t0_grid)
        present = reported_event.copy()
        if opts.period_source == "strobes":
            following = np.full((n, C), np.nan)
            following[:, :-1] = np.where(adjacent, t0_grid[:, 1:] - t0_grid[:, :-1], np.nan)
            period = np.where(np.isfinite(own_period), own_period, following)
            from_strobes = np.isfinite(period) & present
            deviation = period[from_strobes] - fitted[from_strobes]
            sigma = _robust_sigma(deviation) if deviation.size else 0.0
            tolerance = max(opts.outlier_threshold * sigma, _TICK_FLOOR * math.sqrt(2))
            jump = np.zeros((n, C), dtype=bool)
            jump[from_strobes] = np.abs(deviation) > tolerance
            self._reject_events(np.nonzero(jump)[0], "period_jump")
            present &= ~jump
            period = np.where(from_strobes, period, fitted)
        else:
            period = fitted.copy()

        theta = np.full((n, 2, C), np.nan)
        for j, delta in enumerate(crossings):
            reported = present & np.isfinite(delta)
            self.counts["plane_missing"] += int((present & ~reported).sum())
            outside = reported & ((delta < 0) | (delta >= period))
            self.counts["outside_revolution"] += int(outside.sum())
            self.rejected[:, j] += outside.sum(axis=1)
            ok = reported & ~outside
            theta[:, j][ok] = scan_angle(delta[ok], 0.0, period[ok])

        period_ticks = float(clock.period(np.array(kmin + (K - 1) / 2.0)))
        quantum = TWO_PI / period_ticks  # one tick, as a scan angle
        valid = np.isfinite(theta)
        # Circular mean as the reference, so that angles near 0 and 2π average correctly.
        reference = np.arctan2(
            np.where(valid, np.sin(theta), 0.0).sum(-1), np.where(valid, np.cos(theta), 0.0).sum(-1)
        )
        offset = wrap_angle(theta - reference[..., None])
        median = _nan_median(offset)
        spread = np.abs(offset - median[..., None])
        robust = np.maximum(_MAD_TO_SIGMA * _nan_median(spread), quantum)
        outlier = valid & (spread > opts.outlier_threshold * robust[..., None])
        self.counts["outlier"] += int(outlier.sum())
        self.rejected += outlier.sum(axis=-1)
        valid &= ~outlier

        used = valid.sum(axis=-1)
        safe_used = np.maximum(used, 1)
        values = np.where(valid, offset, 0.0)
        mean = values.sum(-1) / safe_used
        centred = np.where(valid, offset - mean[..., None], 0.0)
        variance = (centred**2).sum(-1) / np.maximum(used - 1, 1)
        # Rounding every time to ticks leaves at least q²/6 of variance (two times, each
        # uniform over one tick q): no capture can honestly claim less.
        std = np.where(used >= 2, np.maximum(np.sqrt(variance), quantum / math.sqrt(6.0)), np.nan)
        # Consecutive revolutions share a strobe when the period comes from strobes, so their
        # errors correlate at lag 1 (covariance f(1 − f) σ_t² for f = θ/2π): the mean's
        # variance is (γ0 + 2 γ1) / n, not γ0 / n. γ1 is estimated from the data and never
        # allowed to make the result look better than independent revolutions would.
        pairs = valid[..., 1:] & valid[..., :-1] & adjacent
        lag1 = np.where(pairs, centred[..., 1:] * centred[..., :-1], 0.0).sum(-1)
        pair_count = pairs.sum(-1)
        gamma1 = lag1 / np.maximum(pair_count, 1)
        mean_variance = (std**2 * used + 2.0 * np.maximum(gamma1, 0.0) * pair_count) / safe_used**2
        standard_errors = np.sqrt(mean_variance)
        needed = max(opts.min_revolutions, math.ceil(opts.min_coverage * K))
        fan_ok = used >= needed
        angles = np.where(fan_ok, np.mod(reference + mean, TWO_PI), np.nan)

        # Straight-line fit of each angle against time: its change across the window.
        period_s = period_ticks / self.tick_hz
        duration_s = K * period_s
        times = np.where(valid, (ks - (ks[0] + ks[-1]) / 2.0) * period_s, 0.0)
        t_mean = times.sum(-1) / safe_used
        dt = np.where(valid, times - t_mean[..., None], 0.0)
        sxx = (dt**2).sum(-1)
        sxy = (dt * centred).sum(-1)
        fit_ok = (used >= 3) & (sxx > 0)
        slope = np.where(fit_ok, sxy / np.where(fit_ok, sxx, 1.0), np.nan)
        resid = (centred**2).sum(-1) - np.where(fit_ok, slope**2 * sxx, 0.0)
        slope_var = np.maximum(resid, 0.0) / np.maximum(used - 2, 1) / np.where(fit_ok, sxx, 1.0)
        # The lag-1 correlation that widens the mean's uncertainty widens the slope's alike.
        slope_var *= np.where(used >= 2, mean_variance * safe_used / std**2, 1.0)
        drift = slope * duration_s
        drift_se = np.where(fit_ok, np.sqrt(slope_var) * duration_s, np.nan)

        # Revolutions in which no receiver reported are the columns that do not exist.
        gaps = list(noted_gaps)
        for c in np.flatnonzero(step - 1 >= opts.gap_revolutions):
            before, after = host[:, c], host[:, c + 1]
            if np.isfinite(before).any() and np.isfinite(after).any():
                gaps.append((np.nanmax(before), np.nanmin(after)))

        seen_fan = np.stack([reported_event & np.isfinite(c) for c in crossings], axis=1)
        return AveragedAngles(
            receiver_ids=tuple(int(i) for i in self.ids),
            transmitter_id=self.transmitter_id,
            tick_hz=self.tick_hz,
            angles=_frozen(angles),
            std=_frozen(std),
            standard_errors=_frozen(standard_errors),
            used=_frozen(used),
            rejected=_frozen(self.rejected.copy()),
            missing=_frozen(K - seen_fan.sum(axis=-1)),
            usable=_frozen(fan_ok.all(axis=1)),
            rejections=dict(self.counts),
            gaps=_merge_intervals(gaps),
            period_s=period_s,
            drift_ppm_per_s=float(2.0 * clock.c2 / period_ticks**2 * self.tick_hz * 1e6),
            drift=_frozen(np.where(fit_ok, drift, np.nan)),
            drift_standard_errors=_frozen(drift_se),
            longest_blocked_s=_frozen(_longest_absence(reported_event, ks) * period_s),
            revolutions=K,
            missing_revolutions=K - C,
            start_s=(origin + clock.strobe(np.array(float(kmin)))) / self.tick_hz,
            duration_s=duration_s,
            period_source=self.options.period_source,
        )

    def _empty(self, noted_gaps) -> AveragedAngles:
        n = self.n
        nan = np.full((n, 2), np.nan)
        return AveragedAngles(
            receiver_ids=tuple(int(i) for i in self.ids),
            transmitter_id=self.transmitter_id,
            tick_hz=self.tick_hz,
            angles=_frozen(nan.copy()),
            std=_frozen(nan.copy()),
            standard_errors=_frozen(nan.copy()),
            used=_frozen(np.zeros((n, 2), dtype=np.int64)),
            rejected=_frozen(self.rejected.copy()),
            missing=_frozen(np.zeros((n, 2), dtype=np.int64)),
            usable=_frozen(np.zeros(n, dtype=bool)),
            rejections=dict(self.counts),
            gaps=_merge_intervals(noted_gaps),
            period_s=float("nan"),
            drift_ppm_per_s=float("nan"),
            drift=_frozen(nan.copy()),
            drift_standard_errors=_frozen(nan.copy()),
            longest_blocked_s=_frozen(np.zeros(n)),
            revolutions=0,
            missing_revolutions=0,
            start_s=float("nan"),
            duration_s=0.0,
            period_source=self.options.period_source,
        )


# ---------------------------------------------------------------------------- live capture
class PostureCapture:
    """Buffers the events of one posture as they arrive and averages them on request.

    ``add`` may be called from a reader thread while another thread asks for ``gates()`` or
    ``result()``: the buffer is guarded by a lock, and the averaging runs on a snapshot.
    Every event added is kept (``events``), whatever its transmitter or quality, so the
    project file can store the raw data. The capture does not stop by itself: the caller
    stops adding once ``is_complete``.

    Args:
        receiver_ids: the array's receiver IDs in array order.
        tick_hz: ticks per second of the events' clock.
        transmitter_id: the transmitter this posture is measured from.
        duration_s: how long to capture (003 §6: ≥ 1–2 s).
        names: receiver names for the gate messages (default "receiver <id>").
        scatter_limit_rad, still_limit_rad: gate limits (see :func:`evaluate_gates`).
        **options: passed to :func:`average_sweeps` (``min_revolutions``, ...).
    """

    def __init__(
        self,
        receiver_ids: Sequence[int],
        tick_hz: float,
        transmitter_id: int = 0,
        duration_s: float = DEFAULT_DURATION_S,
        *,
        names: Sequence[str] | None = None,
        scatter_limit_rad: float = DEFAULT_SCATTER_LIMIT_RAD,
        still_limit_rad: float = DEFAULT_STILL_LIMIT_RAD,
        **options,
    ):
        self.receiver_ids = tuple(int(i) for i in _check_receiver_ids(receiver_ids))
        self.tick_hz = _check_tick_hz(tick_hz)
        self.transmitter_id = int(transmitter_id)
        if not (np.isfinite(duration_s) and duration_s > 0):
            raise InputError(f"The capture duration must be a positive time; got {duration_s}.")
        self.duration_s = float(duration_s)
        if names is not None and len(names) != len(self.receiver_ids):
            raise InputError(f"{len(names)} names for {len(self.receiver_ids)} receivers.")
        self.names = tuple(names) if names is not None else None
        if not (scatter_limit_rad > 0 and still_limit_rad > 0):
            raise InputError("Gate limits must be positive angles in rad.")
        self.scatter_limit_rad = float(scatter_limit_rad)
        self.still_limit_rad = float(still_limit_rad)
        _Options(**options)  # unknown or bad options fail here, not at the first result
        self._options = dict(options)
        self._lock = threading.Lock()
        self.reset()

    def reset(self) -> None:
        """Discard everything buffered and start the posture again."""
        with self._lock:
            # A growing buffer, not a list of chunks: concatenating structured arrays costs
            # more than averaging them. Rows below ``_size`` are never written again, so a
            # snapshot view stays valid while the reader thread appends.
            self._buffer = np.zeros(1024, dtype=SWEEP_EVENT_DTYPE)
            self._size = 0
            self._noted: list[tuple[float, float]] = []
            self._version = 0
            self._cached: tuple[int, AveragedAngles] | None = None

    def add(self, events) -> None:
        """Buffer a chunk of events (any size, any order, any transmitter)."""
        chunk = as_sweep_events(events, self.tick_hz)
        if len(chunk) == 0:
            return
        with self._lock:
            end = self._size + len(chunk)
            if end > len(self._buffer):
                grown = np.zeros(max(end, 2 * len(self._buffer)), dtype=SWEEP_EVENT_DTYPE)
                grown[: self._size] = self._buffer[: self._size]
                self._buffer = grown
            self._buffer[self._size : end] = chunk
            self._size = end
            self._version += 1

    def note_gap(self, start: float, end: float) -> None:
        """Record that the transport lost the port between these host times (s)."""
        gap = _check_gap(start, end)
        with self._lock:
            self._noted.append(gap)
            self._version += 1

    def _snapshot(self) -> tuple[int, np.ndarray, list[tuple[float, float]]]:
        with self._lock:
            return self._version, self._buffer[: self._size], list(self._noted)

    def events_view(self) -> np.ndarray:
        """The events buffered so far, read-only and without a copy (an hour's capture is
        ~280 MB). Later ``add`` calls never change it: they write past its end or into a
        new, larger buffer."""
        view = self._snapshot()[1]
        view.flags.writeable = False
        return view

    @property
    def count(self) -> int:
        """How many events are buffered (without copying them)."""
        with self._lock:
            return self._size

    @property
    def events(self) -> np.ndarray:
        """A copy of every event buffered, in order of arrival."""
        return self._snapshot()[1].copy()

    @property
    def noted_gaps(self) -> tuple[tuple[float, float], ...]:
        with self._lock:
            return tuple(self._noted)

    def result(self) -> AveragedAngles:
        """Averaged angles over everything buffered so far."""
        version, events, noted = self._snapshot()
        cached = self._cached
        if cached is not None and cached[0] == version:
            return cached[1]
        averaged = average_sweeps(
            events,
            self.tick_hz,
            self.receiver_ids,
            self.transmitter_id,
            noted_gaps=noted,
            **self._options,
        )
        self._cached = (version, averaged)
        return averaged

    @property
    def elapsed_s(self) -> float:
        """Seconds of data buffered, on the events' own clock (revolutions × period)."""
        return self.result().duration_s

    @property
    def is_complete(self) -> bool:
        """True once the data span the chosen duration (to within half a revolution, so that
        N revolutions of N·T seconds complete an N·T capture)."""
        result = self.result()
        return result.revolutions > 0 and (
            result.duration_s + 0.5 * result.period_s >= self.duration_s
        )

    def gates(self) -> tuple[QualityGate, ...]:
        """The live quality gates (see :func:`evaluate_gates`)."""
        return evaluate_gates(
            self.result(),
            scatter_limit_rad=self.scatter_limit_rad,
            still_limit_rad=self.still_limit_rad,
            names=self.names,
        )
