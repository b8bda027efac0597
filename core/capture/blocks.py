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


_PAIR_FIELDS = ("used", "seen", "mean_angle", "m2", "sum_k", "sum_kk", "sum_kx", "lag1", "pairs")
_ROW_FIELDS = ("first_seen", "last_seen", "inner_absence")
_SCALAR_FIELDS = (
    "k_first",
    "k_last",
    "columns",
    "period_ticks",
    "drift_ppm_per_s",
    "start_s",
    "host_first",
    "host_last",
)
_REASONS = tuple(REJECTION_REASONS)


class BlockTable:
    """Every block's sums side by side, one row per block (row = block number, so rows are
    in revolution order): combining reads whole columns, never loops over blocks, so its
    cost hardly grows with the capture. A live capture updates the rows of the blocks it
    re-averages; a capture averaged at once fills every row; both combine alike."""

    def __init__(self, receivers: int):
        self.n = receivers
        self.size = 0
        self.averages: list[BlockAverage | None] = []
        self._allocate(16)

    def _allocate(self, capacity: int) -> None:
        old = getattr(self, "_arrays", None)
        n = self.n
        arrays = {name: np.zeros((capacity, n, 2)) for name in _PAIR_FIELDS}
        arrays.update({name: np.zeros((capacity, n)) for name in _ROW_FIELDS})
        arrays.update({name: np.zeros(capacity) for name in _SCALAR_FIELDS})
        arrays["rejected"] = np.zeros((capacity, n, 2), dtype=np.int64)
        arrays["events_per_row"] = np.zeros((capacity, n), dtype=np.int64)
        arrays["counts"] = np.zeros((capacity, len(_REASONS)), dtype=np.int64)
        arrays["filled"] = np.zeros(capacity, dtype=bool)
        arrays["fitted"] = np.zeros(capacity, dtype=bool)
        arrays["has_gaps"] = np.zeros(capacity, dtype=bool)  # so gaps are looked up, not looped
        if old is not None:
            for name, array in old.items():
                arrays[name][: len(array)] = array
        self._arrays = arrays
        self.averages += [None] * (capacity - len(self.averages))

    def __getattr__(self, name):
        arrays = self.__dict__.get("_arrays")
        if arrays is not None and name in arrays:
            return arrays[name][: self.size]
        raise AttributeError(name)

    def set(self, row: int, block: BlockAverage) -> None:
        """Put (or replace) the block in ``row`` (≥ 0)."""
        if row >= len(self.averages):
            self._allocate(max(2 * len(self.averages), row + 1))
        self.size = max(self.size, row + 1)
        a = self._arrays
        a["filled"][row] = True
        a["rejected"][row] = block.rejected
        a["events_per_row"][row] = block.events_per_row
        a["counts"][row] = [block.counts.get(reason, 0) for reason in _REASONS]
        stats = block.stats
        a["fitted"][row] = stats is not None
        a["has_gaps"][row] = stats is not None and bool(stats.gaps)
        if stats is not None:
            for name in _PAIR_FIELDS + _ROW_FIELDS + _SCALAR_FIELDS:
                a[name][row] = getattr(stats, name)
        self.averages[row] = block


def combine_blocks(
    blocks, screen_counts, screen_rejected, noted_gaps, ids, transmitter_id, tick_hz, options
) -> AveragedAngles:
    """One capture's result from its blocks (``{row: BlockAverage}`` or a
    :class:`BlockTable`) and the screening's counts.

    Blocks whose clock does not continue the capture's (see :func:`_on_the_clock`) are
    refused whole, their events counted as strobe outliers: a block holds only its own
    events, so junk with a wrong revolution number can form a block of its own, which the
    robust fit of a real block would have rejected.
    """
    table = blocks
    if not isinstance(blocks, BlockTable):
        table = BlockTable(len(ids))
        for row, block in blocks.items():
            table.set(row, block)
    fitted = np.flatnonzero(table.filled & table.fitted)
    accepted = _on_the_clock(table, fitted, tick_hz)
    # Masks, not set differences: a capture of an hour has 700 blocks, combined 5 times a s.
    is_refused = np.zeros(table.size, dtype=bool)
    is_refused[fitted] = True
    is_refused[accepted] = False
    refused = np.flatnonzero(is_refused)
    counted = np.flatnonzero(table.filled & ~is_refused)
    counts = dict.fromkeys(REJECTION_REASONS, 0)
    for reason, count in screen_counts.items():
        counts[reason] += count
    for reason, count in zip(_REASONS, table.counts[counted].sum(axis=0).tolist(), strict=True):
        counts[reason] += count
    counts["strobe_outlier"] += int(table.events_per_row[refused].sum())
    rejected = (
        screen_rejected
        + table.rejected[counted].sum(axis=0)
        + table.events_per_row[refused].sum(axis=0)[:, None]
    )
    noted = list(noted_gaps)
    if len(accepted) == 0:
        return empty_result(ids, transmitter_id, tick_hz, options, counts, rejected, noted)
    if len(accepted) == 1:
        own = table.averages[int(accepted[0])].averaged
        return replace(
            own,
            rejections=counts,
            rejected=freeze(rejected),
            gaps=merge_intervals(noted + list(own.gaps)),
        )
    return _combine(table, accepted, counts, rejected, noted, ids, transmitter_id, tick_hz, options)


#: A block continues the capture's clock when its first strobe lies within this share of a
#: period of where its neighbour's clock puts it: far more than a head's drift moves it
#: across a block or a long gap, far less than a wrong revolution number does.
CLOCK_TOLERANCE_PERIODS = 0.25


def _continues(table, known: int, other: int, tick_hz: float) -> bool:
    """Does block ``other`` lie on the clock of block ``known``?"""
    period = table.period_ticks[known] / tick_hz
    predicted = table.start_s[known] + (table.k_first[other] - table.k_first[known]) * period
    same_head = abs(table.period_ticks[other] / table.period_ticks[known] - 1.0) < 0.01
    return bool(
        same_head and abs(table.start_s[other] - predicted) <= CLOCK_TOLERANCE_PERIODS * period
    )


def _on_the_clock(table: BlockTable, rows: np.ndarray, tick_hz: float) -> np.ndarray:
    """The rows (of ``rows``, ascending) whose blocks continue one clock: from the block
    with the most angles outward, each block judged by the last block accepted. When every
    block continues its neighbour's clock — a capture without junk blocks — that is known
    from whole columns at once."""
    if len(rows) <= 1:
        return rows
    start = int(np.argmax(table.used[rows].sum(axis=(1, 2))))
    period = table.period_ticks[rows] / tick_hz
    k, t0 = table.k_first[rows], table.start_s[rows]
    ratio = table.period_ticks[rows][1:] / table.period_ticks[rows][:-1]
    step = np.diff(k)
    forward = (np.abs(ratio - 1) < 0.01) & (
        np.abs(t0[1:] - (t0[:-1] + step * period[:-1])) <= CLOCK_TOLERANCE_PERIODS * period[:-1]
    )
    backward = (np.abs(1 / ratio - 1) < 0.01) & (
        np.abs(t0[:-1] - (t0[1:] - step * period[1:])) <= CLOCK_TOLERANCE_PERIODS * period[1:]
    )
    pairs = np.arange(len(rows) - 1)
    if np.all(np.where(pairs >= start, forward, backward)):
        return rows
    accepted = [int(rows[start])]
    for neighbours in (rows[start + 1 :], rows[:start][::-1]):
        last = int(rows[start])
        for row in neighbours.tolist():
            if _continues(table, last, row, tick_hz):
                accepted.append(row)
                last = row
    return np.array(sorted(accepted), dtype=np.int64)


def _combine(table, rows, counts, rejected, noted, ids, transmitter_id, tick_hz, options):
    """The sums of several blocks (ascending rows) as one result. A live capture and a
    capture averaged at once hold the same rows, so they get the same digits."""
    k_first, k_last = table.k_first[rows], table.k_last[rows]
    kmin, kmax = int(k_first[0]), int(k_last.max())
    K = kmax - kmin + 1
    spans = k_last - k_first + 1
    period_ticks = float((spans * table.period_ticks[rows]).sum() / spans.sum())
    drift_ppm = float((spans * table.drift_ppm_per_s[rows]).sum() / spans.sum())
    used_b = table.used[rows]
    used = used_b.sum(axis=0).astype(np.int64)
    safe_used = np.maximum(used, 1)
    # A common reference: the circular mean of the block means, weighted by their counts.
    means = np.nan_to_num(table.mean_angle[rows])
    reference = np.arctan2((used_b * np.sin(means)).sum(0), (used_b * np.cos(means)).sum(0))
    d = np.where(used_b > 0, wrap_angle(means - reference), 0.0)
    mu = (used_b * d).sum(0) / safe_used
    m2 = (table.m2[rows] + used_b * (d - mu) ** 2).sum(0)
    quantum = TWO_PI / period_ticks
    variance = m2 / np.maximum(used - 1, 1)
    std = np.where(used >= 2, np.maximum(np.sqrt(variance), quantum / math.sqrt(6.0)), np.nan)
    pairs = table.pairs[rows].sum(0)
    gamma1 = table.lag1[rows].sum(0) / np.maximum(pairs, 1)
    mean_variance = (std**2 * used + 2.0 * np.maximum(gamma1, 0.0) * pairs) / safe_used**2
    needed = max(options.min_revolutions, math.ceil(options.min_coverage * K))
    fan_ok = used >= needed
    angles = np.where(fan_ok, np.mod(reference + mu, TWO_PI), np.nan)
    sums = (table.sum_k[rows], table.sum_kk[rows], table.sum_kx[rows])
    drift, drift_se = _combined_drift(sums, d, mu, m2, used, safe_used, K, mean_variance, std)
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
        missing=freeze(K - table.seen[rows].sum(0).astype(np.int64)),
        usable=freeze(fan_ok.all(axis=1)),
        rejections=counts,
        gaps=merge_intervals(noted + _gaps(table, rows, options.gap_revolutions)),
        period_s=period_s,
        drift_ppm_per_s=drift_ppm,
        drift=freeze(drift),
        drift_standard_errors=freeze(drift_se),
        longest_blocked_s=freeze(_longest_absence(table, rows, kmin, kmax) * period_s),
        revolutions=K,
        missing_revolutions=K - int(table.columns[rows].sum()),
        start_s=float(table.start_s[rows[0]]),
        duration_s=K * period_s,
        period_source=options.period_source,
    )


def _combined_drift(sums, d, mu, m2, used, safe_used, K, mean_variance, std):
    """The straight-line fit of each angle against its revolution over all blocks, from
    the blocks' sums (angles x = block mean offset d + centred value): the same estimate as
    :func:`core.capture.averaging._drift` over one window."""
    sum_k, sum_kk, sum_kx = sums
    Sk = sum_k.sum(0)
    Skk = sum_kk.sum(0)
    Skx = (sum_kx + d * sum_k).sum(0) - mu * Sk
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


def _gaps(table, rows, gap_revolutions: int) -> list:
    with_gaps = rows[table.has_gaps[rows]]
    found = [gap for row in with_gaps.tolist() for gap in table.averages[row].stats.gaps]
    apart = table.k_first[rows][1:] - table.k_last[rows][:-1] - 1 >= gap_revolutions
    before, after = table.host_last[rows][:-1], table.host_first[rows][1:]
    for i in np.flatnonzero(apart & np.isfinite(before) & np.isfinite(after)).tolist():
        found.append((float(before[i]), float(after[i])))
    return found


def _longest_absence(table, rows, kmin: int, kmax: int) -> np.ndarray:
    """Per receiver, the longest run of the window's revolutions without a report: inside
    a block, or from one block's last report to a later block's first."""
    first = table.first_seen[rows]
    last = table.last_seen[rows]
    seen = first >= table.k_first[rows][:, None]  # the receiver reported in that block
    longest = np.where(seen, table.inner_absence[rows], 0).max(axis=0)
    last_filled = np.where(seen, last, kmin - 1)
    previous = np.maximum.accumulate(last_filled, axis=0)
    before = np.vstack([np.full((1, first.shape[1]), kmin - 1), previous[:-1]])
    across = np.where(seen, first - before - 1, 0).max(axis=0)
    return np.maximum(np.maximum(longest, across), kmax - previous[-1])
