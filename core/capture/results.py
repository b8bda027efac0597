"""What a posture capture yields: :class:`AveragedAngles`, the averaged scan angles of one
posture from one transmitter with their statistics, and the reasons an event can be rejected.

This module depends on nothing else of :mod:`core.capture`, so that the averaging
(:mod:`core.capture.averaging`), the live capture (:mod:`core.capture.live`) and the quality
gates (:mod:`core.capture.gates`) all read one definition and none imports another's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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


def freeze(array: np.ndarray) -> np.ndarray:
    """``array``, made read-only (results are immutable)."""
    array.flags.writeable = False
    return array


def merge_intervals(intervals) -> list[tuple[float, float]]:
    """Sorted, overlapping (start, end) intervals merged into one list."""
    items = sorted((float(a), float(b)) for a, b in intervals)
    merged: list[list[float]] = []
    for start, end in items:
        if merged and start <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], end)
        else:
            merged.append([start, end])
    return [(a, b) for a, b in merged]
