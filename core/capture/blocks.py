"""Combining the blocks of a capture: each block's sums, added up into one result.

:mod:`core.capture.averaging` averages a capture block by block (blocks of
:data:`~core.capture.averaging.BLOCK_REVOLUTIONS` revolutions): each block has its own clock
fit and its own robust rejection, and leaves, per receiver and fan, the sums a mean, a
scatter, a lag-1 correlation and a straight-line drift need. :func:`combine_blocks` adds
them up. A capture of one block is reported as that block's own result, exactly as if
there were no blocks.

What combining changes against one fit over the whole window, and why it does not matter
for a capture of many blocks: the lag-1 pairs across a block boundary (one in 256) are not
counted, and γ1 is estimated about each block's mean rather than the window's — both at the
level of one revolution in a block, far below the statistical scatter of γ1 itself.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np

from core.capture.results import REJECTION_REASONS, AveragedAngles, freeze, merge_intervals
from core.instruments.transmitter import TWO_PI, wrap_angle


@dataclass(frozen=True, eq=False)
class BlockStatistics:
    """One block's sums. Revolutions ``k`` count from the capture's anchor; arrays are
    (N, 2) per receiver and fan unless marked (N,) per receiver."""

    k_first: int
    k_last: int
    columns: int  # distinct revolutions with data
    used: np.ndarray
    seen: np.ndarray  # revolutions in which the fan's crossing was reported
    mean_angle: np.ndarray  # rad in [0, 2π), NaN where unused
    m2: np.ndarray  # Σ (angle − block mean)²
    sum_k: np.ndarray
    sum_kk: np.ndarray
    sum_kx: np.ndarray  # Σ k (angle − block mean)
    lag1: np.ndarray
    pairs: np.ndarray
    period_ticks: float  # at the block's middle
    drift_ppm_per_s: float
    start_s: float
    first_seen: np.ndarray  # (N,) first revolution a receiver reported, k_first − 1 if none
    last_seen: np.ndarray  # (N,) last one, k_first − 1 if none
    inner_absence: np.ndarray  # (N,) longest run without a report between its first and last
    host_first: float  # earliest host time of the block's first revolution
    host_last: float  # latest host time of its last revolution
    gaps: tuple  # gaps inside the block

    @property
    def revolutions(self) -> int:
        return self.k_last - self.k_first + 1

    @classmethod
    def of(cls, g, valid, m, reference, period_ticks: float, tick_hz: float, gap_revolutions):
        """From an averaging grid (``core.capture.averaging._Grid``) and its moments."""
        k = (g.ks + g.shift).astype(float)
        kv = np.where(valid, k, 0.0)
        reported = g.reported
        absolute = g.ks + g.shift
        none = absolute[0] - 1
        first_seen = np.where(reported.any(axis=1), absolute[np.argmax(reported, axis=1)], none)
        last_column = reported.shape[1] - 1 - np.argmax(reported[:, ::-1], axis=1)
        last_seen = np.where(reported.any(axis=1), absolute[last_column], none)
        seen_k = np.where(reported, absolute, none)
        previous = np.maximum.accumulate(seen_k, axis=1)
        step = np.zeros_like(seen_k)
        step[:, 1:] = np.where(reported[:, 1:], absolute[1:] - previous[:, :-1] - 1, 0)
        inner = np.where(previous[:, :-1] > none, step[:, 1:], 0).max(axis=1, initial=0)
        first_hosts, last_hosts = g.host[:, 0], g.host[:, -1]
        host_first = np.nanmin(first_hosts) if np.isfinite(first_hosts).any() else np.nan
        host_last = np.nanmax(last_hosts) if np.isfinite(last_hosts).any() else np.nan
        return cls(
            k_first=int(absolute[0]),
            k_last=int(absolute[-1]),
            columns=g.C,
            used=m.used,
            seen=g.seen_fan.sum(axis=-1),
            mean_angle=np.where(m.used > 0, np.mod(reference + m.mean, TWO_PI), np.nan),
            m2=(m.centred**2).sum(-1),
            sum_k=kv.sum(-1),
            sum_kk=(kv * kv).sum(-1),
            sum_kx=(kv * m.centred).sum(-1),
            lag1=m.lag1,
            pairs=m.pair_count,
            period_ticks=period_ticks,
            drift_ppm_per_s=float(2.0 * g.clock.c2 / period_ticks**2 * tick_hz * 1e6),
            start_s=(g.origin + g.clock.strobe(np.array(float(g.kmin)))) / tick_hz,
            first_seen=first_seen,
            last_seen=last_seen,
            inner_absence=inner,
            host_first=float(host_first),
            host_last=float(host_last),
            gaps=tuple(g.gaps(gap_revolutions)),
        )


@dataclass(frozen=True, eq=False)
class BlockAverage:
    """What one block gave: its own result (None when its events define no clock), its
    sums, and its rejections (the reasons of steps 3–7; the screening counts are kept by
    whoever screened)."""

    averaged: AveragedAngles | None
    stats: BlockStatistics | None
    counts: dict
    rejected: np.ndarray
    events_per_row: np.ndarray  # (N,) events the block was given, per receiver


def empty_result(ids, transmitter_id, tick_hz, options, counts, rejected, gaps) -> AveragedAngles:
    """The result of a capture in which no block defined a clock: nothing usable."""
    n = len(ids)
    nan = np.full((n, 2), np.nan)
    return AveragedAngles(
        receiver_ids=tuple(int(i) for i in ids),
        transmitter_id=transmitter_id,
        tick_hz=tick_hz,
        angles=freeze(nan.copy()),
        std=freeze(nan.copy()),
        standard_errors=freeze(nan.copy()),
        used=freeze(np.zeros((n, 2), dtype=np.int64)),
        rejected=freeze(rejected.copy()),
        missing=freeze(np.zeros((n, 2), dtype=np.int64)),
        usable=freeze(np.zeros(n, dtype=bool)),
        rejections=dict(counts),
        gaps=merge_intervals(gaps),
        period_s=float("nan"),
        drift_ppm_per_s=float("nan"),
        drift=freeze(nan.copy()),
        drift_standard_errors=freeze(nan.copy()),
        longest_blocked_s=freeze(np.zeros(n)),
        revolutions=0,
        missing_revolutions=0,
        start_s=float("nan"),
        duration_s=0.0,
        period_source=options.period_source,
    )


def combine_blocks(
    blocks, screen_counts, screen_rejected, noted_gaps, ids, transmitter_id, tick_hz, options
) -> AveragedAngles:
    """One capture's result from its blocks (in any order) and the screening's counts.

    Blocks whose clock does not continue the capture's (see :func:`_on_the_clock`) are
    refused whole, their events counted as strobe outliers: a block holds only its own
    events, so junk with a wrong revolution number can form a block of its own, which the
    robust fit of a real block would have rejected.
    """
    counts = dict.fromkeys(REJECTION_REASONS, 0)
    rejected = screen_rejected.copy()
    for reason, count in screen_counts.items():
        counts[reason] += count
    with_data = sorted((b for b in blocks if b.stats is not None), key=lambda b: b.stats.k_first)
    accepted = _on_the_clock(with_data, tick_hz)
    for block in blocks:
        if block.stats is None or id(block) in accepted:
            for reason, count in block.counts.items():
                counts[reason] += count
            rejected += block.rejected
        else:
            counts["strobe_outlier"] += int(block.events_per_row.sum())
            rejected += block.events_per_row[:, None]
    with_data = [b for b in with_data if id(b) in accepted]
    noted = list(noted_gaps)
    if not with_data:
        return empty_result(ids, transmitter_id, tick_hz, options, counts, rejected, noted)
    if len(with_data) == 1:
        own = with_data[0].averaged
        return replace(
            own,
            rejections=counts,
            rejected=freeze(rejected),
            gaps=merge_intervals(noted + list(own.gaps)),
        )
    return _combine(
        [b.stats for b in with_data], counts, rejected, noted, ids, transmitter_id, tick_hz, options
    )


#: A block continues the capture's clock when its first strobe lies within this share of a
#: period of where its neighbour's clock puts it: far more than a head's drift moves it
#: across a block or a long gap, far less than a wrong revolution number does.
CLOCK_TOLERANCE_PERIODS = 0.25


def _on_the_clock(blocks, tick_hz: float) -> set:
    """The ids of the blocks that continue one clock: from the block with the most angles
    outward, each block's first strobe predicted from the last block accepted."""
    if not blocks:
        return set()
    sizes = [int(b.stats.used.sum()) for b in blocks]
    start = int(np.argmax(sizes))
    accepted = {id(blocks[start])}
    for neighbours in (blocks[start + 1 :], blocks[:start][::-1]):
        last = blocks[start].stats
        for block in neighbours:
            s = block.stats
            period = last.period_ticks / tick_hz
            predicted = last.start_s + (s.k_first - last.k_first) * period
            same_head = abs(s.period_ticks / last.period_ticks - 1.0) < 0.01
            if same_head and abs(s.start_s - predicted) <= CLOCK_TOLERANCE_PERIODS * period:
                accepted.add(id(block))
                last = s
    return accepted


def _stack(stats, name: str) -> np.ndarray:
    return np.stack([getattr(s, name) for s in stats])


def _combine(stats, counts, rejected, noted, ids, transmitter_id, tick_hz, options):
    """The sums of several blocks (ascending) as one result. The arrays are stacked in block
    order and summed by numpy, so a live capture and a capture averaged at once, which hold
    the same blocks, get the same digits."""
    kmin, kmax = stats[0].k_first, max(s.k_last for s in stats)
    K = kmax - kmin + 1
    spans = np.array([s.revolutions for s in stats], dtype=float)
    period_ticks = float((spans * [s.period_ticks for s in stats]).sum() / spans.sum())
    drift_ppm = float((spans * [s.drift_ppm_per_s for s in stats]).sum() / spans.sum())
    used_b = _stack(stats, "used")
    used = used_b.sum(axis=0)
    safe_used = np.maximum(used, 1)
    # A common reference: the circular mean of the block means, weighted by their counts.
    means = np.nan_to_num(_stack(stats, "mean_angle"))
    reference = np.arctan2((used_b * np.sin(means)).sum(0), (used_b * np.cos(means)).sum(0))
    d = np.where(used_b > 0, wrap_angle(means - reference), 0.0)
    mu = (used_b * d).sum(0) / safe_used
    m2 = (_stack(stats, "m2") + used_b * (d - mu) ** 2).sum(0)
    quantum = TWO_PI / period_ticks
    variance = m2 / np.maximum(used - 1, 1)
    std = np.where(used >= 2, np.maximum(np.sqrt(variance), quantum / math.sqrt(6.0)), np.nan)
    pairs = _stack(stats, "pairs").sum(0)
    gamma1 = _stack(stats, "lag1").sum(0) / np.maximum(pairs, 1)
    mean_variance = (std**2 * used + 2.0 * np.maximum(gamma1, 0.0) * pairs) / safe_used**2
    needed = max(options.min_revolutions, math.ceil(options.min_coverage * K))
    fan_ok = used >= needed
    angles = np.where(fan_ok, np.mod(reference + mu, TWO_PI), np.nan)
    drift, drift_se = _combined_drift(
        stats, used_b, d, mu, m2, used, safe_used, K, mean_variance, std
    )
    period_s = period_ticks / tick_hz
    return AveragedAngles(
        receiver_ids=tuple(int(i) for i in ids),
        transmitter_id=transmitter_id,
        tick_hz=tick_hz,
        angles=freeze(angles),
        std=freeze(std),
        standard_errors=freeze(np.sqrt(mean_variance)),
        used=freeze(used),
        rejected=freeze(rejected),
        missing=freeze(K - _stack(stats, "seen").sum(0)),
        usable=freeze(fan_ok.all(axis=1)),
        rejections=counts,
        gaps=merge_intervals(noted + _gaps(stats, options.gap_revolutions)),
        period_s=period_s,
        drift_ppm_per_s=drift_ppm,
        drift=freeze(drift),
        drift_standard_errors=freeze(drift_se),
        longest_blocked_s=freeze(_longest_absence(stats, kmin, kmax) * period_s),
        revolutions=K,
        missing_revolutions=K - sum(s.columns for s in stats),
        start_s=stats[0].start_s,
        duration_s=K * period_s,
        period_source=options.period_source,
    )


def _combined_drift(stats, used_b, d, mu, m2, used, safe_used, K, mean_variance, std):
    """The straight-line fit of each angle against its revolution over all blocks, from
    the blocks' sums (angles x = block mean offset d + centred value): the same estimate as
    :func:`core.capture.averaging._drift` over one window."""
    sum_k = _stack(stats, "sum_k")
    Sk = sum_k.sum(0)
    Skk = _stack(stats, "sum_kk").sum(0)
    Skx = (_stack(stats, "sum_kx") + d * sum_k).sum(0) - mu * Sk
    kbar = Sk / safe_used
    sxx = Skk - safe_used * kbar**2
    fit_ok = (used >= 3) & (sxx > 0)
    sxx_safe = np.where(fit_ok, sxx, 1.0)
    slope = np.where(fit_ok, Skx / sxx_safe, np.nan)  # rad per revolution
    resid = m2 - np.where(fit_ok, slope**2 * sxx, 0.0)
    slope_var = np.maximum(resid, 0.0) / np.maximum(used - 2, 1) / sxx_safe
    slope_var *= np.where(used >= 2, mean_variance * safe_used / std**2, 1.0)
    drift = np.where(fit_ok, slope * K, np.nan)
    return drift, np.where(fit_ok, np.sqrt(slope_var) * K, np.nan)


def _gaps(stats, gap_revolutions: int) -> list:
    found = [gap for s in stats for gap in s.gaps]
    for before, after in itertools.pairwise(stats):
        apart = after.k_first - before.k_last - 1 >= gap_revolutions
        if apart and np.isfinite(before.host_last) and np.isfinite(after.host_first):
            found.append((before.host_last, after.host_first))
    return found


def _longest_absence(stats, kmin: int, kmax: int) -> np.ndarray:
    """Per receiver, the longest run of the window's revolutions without a report: inside
    a block, or from one block's last report to a later block's first."""
    first = _stack(stats, "first_seen")
    last = _stack(stats, "last_seen")
    starts = np.array([s.k_first for s in stats])[:, None]
    seen = first >= starts  # the receiver reported in that block
    longest = np.where(seen, _stack(stats, "inner_absence"), 0).max(axis=0)
    last_filled = np.where(seen, last, kmin - 1)
    previous = np.maximum.accumulate(last_filled, axis=0)
    before = np.vstack([np.full((1, first.shape[1]), kmin - 1), previous[:-1]])
    across = np.where(seen, first - before - 1, 0).max(axis=0)
    return np.maximum(np.maximum(longest, across), kmax - previous[-1])
