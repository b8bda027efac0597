"""Averaging a posture's sweep events into scan angles with their scatter.

One posture of the array is held still for a capture of about 2 s (003 §6: the uncertainty
falls quickly up to ~0.5 s and little beyond ~2 s). Every revolution of the head gives each
receiver one sweep event; :func:`average_sweeps` turns the events of one transmitter into,
per receiver and fan, the mean scan angle, the scatter of one revolution, the standard error
of the mean, and how many revolutions were used, rejected or missing — and says why.

The steps, in order (each rejection is counted under its reason, see
:data:`~core.capture.results.REJECTION_REASONS`):

1. Events of other transmitters are ignored; events of receivers not in the array, without a
   strobe, with negative times, or flagged by the front end are rejected (:func:`screen`,
   event by event).
2. **Blocks.** The capture is cut into blocks of :data:`BLOCK_REVOLUTIONS` revolutions,
   counted from its lowest revolution (the 32-bit counter read as offsets from the first
   good event's, so the wrap at 2³² does no harm); steps 3–8 run on each block alone and
   :mod:`core.capture.blocks` combines the blocks' sums into the capture's result. A
   capture shorter than one block (every ordinary posture: 256 revolutions are 5 s at
   50 Hz) is one block, and its result is that block's. Blocks are what lets a live capture
   average incrementally (:mod:`core.capture.live`): a new batch changes only its own
   block, and averaging the whole capture at once gives exactly the same result.
3. **The head's revolution clock** (:mod:`core.capture.clock`): strobe times fitted robustly
   against the revolution counter, ``t0(k) = c0 + c1 k + c2 k²``, plus one latency per
   receiver channel. Events whose strobe does not fit are rejected.
4. Duplicated revolutions (the same receiver and revolution twice) keep the copy whose strobe
   fits best; the order of arrival does not matter.
5. **The period of each revolution** comes from consecutive strobes (000 eq 4,
   ``T = t0' − t0``): the event's own ``t0_next``, else the receiver's next revolution's
   strobe, else the fitted clock. A revolution whose own period disagrees with the head's
   (a missed strobe, a glitch) is rejected as a period jump. ``period_source="fit"`` uses the
   fitted clock throughout, for front ends whose per-receiver strobe times are unreliable
   (with good strobes it is noisier: interpolating between the strobes on either side of the
   crossings cancels part of their jitter).
6. Scan angles ``θ_j = 2π (t_j − t0) / T``
   (:func:`core.instruments.transmitter.scan_angle`); a crossing outside its revolution is
   rejected, a missing fan is counted.
7. Per receiver and fan, angles are taken relative to their circular mean (so the wrap at 2π
   does no harm) and revolutions farther than ``outlier_threshold`` robust standard
   deviations (1.4826 × MAD) from the median are rejected; the rest are averaged.
8. A fan with fewer than ``max(min_revolutions, min_coverage × revolutions)`` good
   revolutions gets no angle (NaN) and its receiver is marked unusable, never silently
   averaged.

All times are integer ticks of the front end's clock; arithmetic on them is done on
differences so that no precision is lost on long-running clocks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from core.capture.blocks import BlockAverage, BlockStatistics, combine_blocks
from core.capture.clock import (
    TICK_FLOOR,
    StrobeClock,
    fit_strobe_clock,
    median,
    nan_median,
    robust_sigma,
    unwrap_revolutions,
)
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
from core.capture.results import AveragedAngles, freeze, merge_intervals
from core.errors import InputError
from core.instruments.transmitter import TWO_PI, scan_angle, wrap_angle
from core.stats.robust import MAD_TO_SIGMA

#: Default capture per posture, s (003 §6: at least 1 s, preferably 2 s).
DEFAULT_DURATION_S = 2.0

#: Front-end flags that make a revolution unusable. Low signal is kept: it is noisier, and the
#: robust rejection and the scatter show that.
DEFAULT_REJECT_FLAGS = FLAG_DEVICE_ERROR | FLAG_SATURATED | FLAG_MULTIPATH

#: Revolutions per averaging block (step 2 of the module docstring): long enough that the
#: robust statistics of a block are sound and every ordinary posture is one block, short
#: enough that re-averaging the block a live batch falls in costs a few milliseconds.
BLOCK_REVOLUTIONS = 256

COLUMNS = ("revolution", "t0", "t1", "t2", "t0_next", "flags", "host_time")
_SCREEN_REASONS = ("unknown_receiver", "missing_strobe", "negative_time", "flagged")
_BLOCK_REASONS = (
    "strobe_outlier",
    "duplicate",
    "period_jump",
    "plane_missing",
    "outside_revolution",
    "outlier",
)


@dataclass(frozen=True)
class AveragingOptions:
    """The settings of :func:`average_sweeps` (see there), checked once."""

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


def check_tick_hz(tick_hz) -> float:
    try:
        value = float(tick_hz)
    except (TypeError, ValueError):
        value = float("nan")
    if not np.isfinite(value) or value <= 0:
        raise InputError(f"The tick rate must be a positive frequency in Hz; got {tick_hz!r}.")
    return value


def check_receiver_ids(receiver_ids) -> np.ndarray:
    ids = np.asarray(receiver_ids)
    if ids.ndim != 1 or len(ids) == 0:
        raise InputError("receiver_ids must list the array's receiver IDs, in array order.")
    if not np.issubdtype(ids.dtype, np.integer):
        raise InputError(f"Receiver IDs must be integers; got {ids.dtype}.")
    if len(np.unique(ids)) != len(ids):
        raise InputError("Receiver IDs must be unique.", "Check the array definition.")
    return ids.astype(np.int64)


def check_gap(start, end) -> tuple[float, float]:
    try:
        a, b = float(start), float(end)
    except (TypeError, ValueError):
        a = b = float("nan")
    if not (np.isfinite(a) and np.isfinite(b)) or b < a:
        raise InputError(
            f"A data gap must run from one host time to a later one; got ({start!r}, {end!r})."
        )
    return a, b


# ---------------------------------------------------------------------------- step 1
@dataclass(frozen=True, eq=False)
class Screened:
    """The events of one transmitter after the event-by-event checks of step 1.

    ``columns`` holds the :data:`COLUMNS` of the events that passed, ``row`` their receiver
    rows; ``counts`` and ``rejected`` (N, 2) count the events that did not.
    """

    columns: dict
    row: np.ndarray
    counts: dict
    rejected: np.ndarray

    def __len__(self) -> int:
        return len(self.row)

    def take(self, index) -> Screened:
        return Screened(
            {name: column[index] for name, column in self.columns.items()},
            self.row[index],
            dict.fromkeys(_SCREEN_REASONS, 0),
            np.zeros_like(self.rejected),
        )


def screen(
    events: np.ndarray, ids: np.ndarray, transmitter_id: int, options: AveragingOptions
) -> Screened:
    """Step 1 of the module docstring, for any number of events; it looks at each event
    alone, so screening batch by batch gives what screening them all at once gives."""
    n = len(ids)
    mine = events["transmitter"] == transmitter_id
    receiver = events["receiver"][mine]
    order = np.argsort(ids)
    slot = np.minimum(np.searchsorted(ids[order], receiver), n - 1)
    known = ids[order][slot] == receiver
    counts = dict.fromkeys(_SCREEN_REASONS, 0)
    counts["unknown_receiver"] = int((~known).sum())
    mine[mine] = known
    # Plain columns: indexing a structured array field by field is what costs here.
    ev = {name: events[name][mine] for name in COLUMNS}
    row = order[slot[known]]
    t0, t1, t2, tn = (ev[name] for name in ("t0", "t1", "t2", "t0_next"))
    good = np.ones(len(t0), dtype=bool)
    rejected = np.zeros((n, 2), dtype=np.int64)
    for reason, mask in (
        ("missing_strobe", t0 == MISSING_TICK),
        (
            "negative_time",
            ((t0 != MISSING_TICK) & (t0 < 0))
            | ((t1 != MISSING_TICK) & (t1 < 0))
            | ((t2 != MISSING_TICK) & (t2 < 0))
            | ((tn != MISSING_TICK) & (tn < 0)),
        ),
        ("flagged", (ev["flags"] & options.reject_flags) != 0),
    ):
        bad = mask & good
        counts[reason] += int(bad.sum())
        rejected += np.bincount(row[bad], minlength=n)[:, None]
        good &= ~bad
    return Screened(
        {name: column[good] for name, column in ev.items()}, row[good], counts, rejected
    )


def revolutions_from(revolution: np.ndarray, anchor: int) -> np.ndarray:
    """The 32-bit revolution counter as signed offsets from ``anchor`` (int64)."""
    return (revolution.astype(np.int64) - anchor + 2**31) % 2**32 - 2**31


def block_layout(revolution: np.ndarray, reference: int, lowest: int | None = None):
    """Step 2: ``(offsets, lowest)``, each event's revolution as an offset from the first
    good event's (``reference``) and the lowest offset of the capture (``lowest``, if
    already known and no lower). Blocks count from the lowest:
    ``(offsets − lowest) // BLOCK_REVOLUTIONS``, and its revolution is the anchor that
    :func:`average_block` counts from (:func:`anchor_of`)."""
    offsets = revolutions_from(revolution, reference)
    low = int(offsets.min())
    return offsets, low if lowest is None else min(low, lowest)


def anchor_of(reference: int, lowest: int) -> int:
    return (reference + lowest) % 2**32


# ---------------------------------------------------------------------------- the whole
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

    Never raises for bad event contents: every bad event is counted in ``rejections``.

    Parameters
    ----------
    events : structured array of SWEEP_EVENT_DTYPE, or EventBlock
        In any order, possibly with other transmitters' events, duplicates and junk.
    tick_hz : float
        Ticks per second of the events' clock.
    receiver_ids : sequence of int
        The array's receiver IDs in array order (row k ↔ ``receiver_ids[k]``).
    transmitter_id : int
        Which transmitter's events to average.
    min_revolutions, min_coverage : int, float
        A fan needs at least ``max(min_revolutions, min_coverage × revolutions)`` good
        revolutions.
    outlier_threshold : float
        Rejection limit in robust standard deviations (MAD-based), for the strobe clock,
        the periods and the angles.
    period_source : {"strobes", "fit"}
        Consecutive strobes (000 eq 4) or the fitted clock.
    reject_flags : int
        Front-end flag bits that reject a revolution.
    gap_revolutions : int
        A run of at least this many revolutions without any event is a gap.
    noted_gaps : sequence of (float, float)
        Host times at which the transport lost the link.

    Returns
    -------
    AveragedAngles
        Scan angles (N, 2) with their scatter and standard errors, what was used, rejected
        or missing, and the gaps.

    Examples
    --------
    100 revolutions of the seed-000 array in 000 Table 3's first posture:

    >>> import numpy as np
    >>> from core.scenes.seed000 import (
    ...     seed000_array, seed000_postures, seed000_transmitter, simulate_sweep_events)
    >>> tx, array, pose = seed000_transmitter(), seed000_array(), seed000_postures()[0]
    >>> points = pose.apply(array.positions)
    >>> events = simulate_sweep_events(tx, points, np.random.default_rng(0), revolutions=100)
    >>> averaged = average_sweeps(events, 100e6, range(len(array)))
    >>> averaged.angles.shape, bool(averaged.usable.all())
    ((6, 2), True)
    >>> bool(np.abs(averaged.angles - tx.predict_angles(points)).max() < 5e-6)  # rad
    True
    """
    options = AveragingOptions(
        min_revolutions,
        min_coverage,
        outlier_threshold,
        period_source,
        reject_flags,
        gap_revolutions,
    )
    tick_hz = check_tick_hz(tick_hz)
    ids = check_receiver_ids(receiver_ids)
    events = as_sweep_events(events, tick_hz)
    noted = [check_gap(a, b) for a, b in noted_gaps]
    transmitter_id = int(transmitter_id)
    screened = screen(events, ids, transmitter_id, options)
    blocks = {}
    if len(screened):
        reference = int(screened.columns["revolution"][0])
        offsets, lowest = block_layout(screened.columns["revolution"], reference)
        anchor = anchor_of(reference, lowest)
        index = (offsets - lowest) // BLOCK_REVOLUTIONS
        for block in np.unique(index):
            part = screened.take(index == block)
            blocks[int(block)] = average_block(part, ids, transmitter_id, tick_hz, options, anchor)
    return combine_blocks(
        blocks, screened.counts, screened.rejected, noted, ids, transmitter_id, tick_hz, options
    )


# ---------------------------------------------------------------------------- one block
def average_block(
    part: Screened,
    ids: np.ndarray,
    transmitter_id: int,
    tick_hz: float,
    options: AveragingOptions,
    anchor: int,
) -> BlockAverage:
    """Steps 3–8 for the screened events of one block (see :class:`_BlockAverager`)."""
    return _BlockAverager(ids, transmitter_id, tick_hz, options, anchor).run(part)


class _BlockAverager:
    """Steps 3–8 of the module docstring for the events of one block: the clock fit, the
    duplicates, the periods, the angles and their statistics. ``run`` returns the block's
    own :class:`AveragedAngles` (what a one-block capture reports) and the sums that
    :func:`core.capture.blocks.combine_blocks` adds up across blocks."""

    def __init__(self, ids, transmitter_id: int, tick_hz: float, options, anchor: int):
        self.ids = ids
        self.n = len(ids)
        self.transmitter_id = transmitter_id
        self.tick_hz = tick_hz
        self.options = options
        self.anchor = anchor
        self.counts = dict.fromkeys(_BLOCK_REASONS, 0)
        self.rejected = np.zeros((self.n, 2), dtype=np.int64)

    def _reject_events(self, rows: np.ndarray, reason: str) -> None:
        self.counts[reason] += len(rows)
        self.rejected += np.bincount(rows, minlength=self.n)[:, None]

    def run(self, part: Screened) -> BlockAverage:
        ev, row = part.columns, part.row
        t0, tn = ev["t0"], ev["t0_next"]
        everything = np.ones(len(t0), dtype=bool)
        k = unwrap_revolutions(ev["revolution"], everything)
        origin = int(median(t0))
        t_rel = (t0 - origin).astype(float)
        own_period = np.where(tn != MISSING_TICK, (tn - t0).astype(float), np.nan)
        clock, fits, latency = fit_strobe_clock(
            k, t_rel, own_period, row, self.n, self.options.outlier_threshold
        )
        self.events_per_row = np.bincount(row, minlength=self.n)
        if clock is None:
            self._reject_events(row, "strobe_outlier")
            return BlockAverage(None, None, self.counts, self.rejected, self.events_per_row)
        self._reject_events(row[~fits], "strobe_outlier")
        idx = np.flatnonzero(fits)
        # Duplicates: keep the copy whose strobe fits the clock best.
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
        # Where this block's revolution numbers lie from the capture's anchor.
        shift = int(revolutions_from(ev["revolution"][:1], self.anchor)[0] - k[0])
        kept = {name: column[idx] for name, column in ev.items()}
        grid = _Grid(self.n, row[idx], col, revolutions, kept, origin, clock, shift)
        return self._average(grid)

    # -- steps 5–8
    def _average(self, g: _Grid) -> BlockAverage:
        period, present = self._periods(g)
        theta = self._angles(g, present, period)
        period_ticks = float(g.clock.period(np.array(g.kmin + (g.K - 1) / 2.0)))
        quantum = TWO_PI / period_ticks  # one tick, as a scan angle
        valid, offset, reference = self._reject_outliers(theta, quantum)
        moments = _moments(valid, offset, g.adjacent, quantum)
        stats = BlockStatistics.of(
            g, valid, moments, reference, period_ticks, self.tick_hz, self.options.gap_revolutions
        )
        return BlockAverage(
            self._assemble(g, moments, reference, period_ticks),
            stats,
            self.counts,
            self.rejected,
            self.events_per_row,
        )

    def _periods(self, g: _Grid):
        """Step 5: the period of every (receiver, revolution) and which are kept."""
        opts, n, C = self.options, self.n, g.C
        fitted = np.broadcast_to(g.clock.period(g.ks.astype(float)), (n, C))
        present = g.reported.copy()
        if opts.period_source != "strobes":
            return fitted.copy(), present
        following = np.full((n, C), np.nan)
        following[:, :-1] = np.where(g.adjacent, g.t0[:, 1:] - g.t0[:, :-1], np.nan)
        period = np.where(np.isfinite(g.own_period), g.own_period, following)
        from_strobes = np.isfinite(period) & present
        deviation = period[from_strobes] - fitted[from_strobes]
        sigma = robust_sigma(deviation) if deviation.size else 0.0
        tolerance = max(opts.outlier_threshold * sigma, TICK_FLOOR * math.sqrt(2))
        jump = np.zeros((n, C), dtype=bool)
        jump[from_strobes] = np.abs(deviation) > tolerance
        self._reject_events(np.nonzero(jump)[0], "period_jump")
        present &= ~jump
        return np.where(from_strobes, period, fitted), present

    def _angles(self, g: _Grid, present, period) -> np.ndarray:
        """Step 6: (N, 2, C) scan angles, NaN where missing or outside the revolution."""
        theta = np.full((self.n, 2, g.C), np.nan)
        for j, delta in enumerate(g.crossings):
            reported = present & np.isfinite(delta)
            self.counts["plane_missing"] += int((present & ~reported).sum())
            outside = reported & ((delta < 0) | (delta >= period))
            self.counts["outside_revolution"] += int(outside.sum())
            self.rejected[:, j] += outside.sum(axis=1)
            ok = reported & ~outside
            theta[:, j][ok] = scan_angle(delta[ok], 0.0, period[ok])
        return theta

    def _reject_outliers(self, theta, quantum: float):
        """Step 7: angles relative to their circular mean, robust outliers removed."""
        valid = np.isfinite(theta)
        # Circular mean as the reference, so that angles near 0 and 2π average correctly.
        reference = np.arctan2(
            np.where(valid, np.sin(theta), 0.0).sum(-1), np.where(valid, np.cos(theta), 0.0).sum(-1)
        )
        offset = wrap_angle(theta - reference[..., None])
        middle = nan_median(offset)
        spread = np.abs(offset - middle[..., None])
        robust = np.maximum(MAD_TO_SIGMA * nan_median(spread), quantum)
        outlier = valid & (spread > self.options.outlier_threshold * robust[..., None])
        self.counts["outlier"] += int(outlier.sum())
        self.rejected += outlier.sum(axis=-1)
        return valid & ~outlier, offset, reference

    def _assemble(self, g: _Grid, m: _Moments, reference, period_ticks) -> AveragedAngles:
        """Step 8 and the drift, for this block taken as a whole capture."""
        opts = self.options
        needed = max(opts.min_revolutions, math.ceil(opts.min_coverage * g.K))
        fan_ok = m.used >= needed
        angles = np.where(fan_ok, np.mod(reference + m.mean, TWO_PI), np.nan)
        period_s = period_ticks / self.tick_hz
        duration_s = g.K * period_s
        drift, drift_se = _drift(g, m, period_s, duration_s)
        gaps = g.gaps(opts.gap_revolutions)
        return AveragedAngles(
            receiver_ids=tuple(int(i) for i in self.ids),
            transmitter_id=self.transmitter_id,
            tick_hz=self.tick_hz,
            angles=freeze(angles),
            std=freeze(m.std),
            standard_errors=freeze(m.standard_errors),
            used=freeze(m.used),
            rejected=freeze(self.rejected.copy()),
            missing=freeze(g.K - g.seen_fan.sum(axis=-1)),
            usable=freeze(fan_ok.all(axis=1)),
            rejections=dict(self.counts),
            gaps=merge_intervals(gaps),
            period_s=period_s,
            drift_ppm_per_s=float(2.0 * g.clock.c2 / period_ticks**2 * self.tick_hz * 1e6),
            drift=freeze(drift),
            drift_standard_errors=freeze(drift_se),
            longest_blocked_s=freeze(_longest_absence(g.reported, g.ks) * period_s),
            revolutions=g.K,
            missing_revolutions=g.K - g.C,
            start_s=(g.origin + g.clock.strobe(np.array(float(g.kmin)))) / self.tick_hz,
            duration_s=duration_s,
            period_source=opts.period_source,
        )


class _Grid:
    """One block's kept events laid out as (receiver row, revolution column) grids."""

    def __init__(self, n, row, col, ks, ev, origin: int, clock: StrobeClock, shift: int):
        self.n, self.ks, self.origin, self.clock = n, ks, origin, clock
        self.C = len(ks)  # columns: the distinct revolutions, ascending
        self.K = int(ks[-1] - ks[0]) + 1  # revolutions spanned by the block
        self.kmin = int(ks[0])
        self.shift = shift  # ks + shift: revolutions from the capture's anchor
        self.step = np.diff(ks)
        self.adjacent = self.step == 1  # column c + 1 is the revolution after column c
        self._row, self._col = row, col
        t0 = ev["t0"]
        self.t0 = self._dense((t0 - origin).astype(float))
        self.host = self._dense(np.where(np.isfinite(ev["host_time"]), ev["host_time"], np.nan))
        self.crossings = []
        for name, flag in (("t1", FLAG_PLANE1_MISSING), ("t2", FLAG_PLANE2_MISSING)):
            t = ev[name]
            seen = (t != MISSING_TICK) & ((ev["flags"] & flag) == 0)
            self.crossings.append(self._dense(np.where(seen, (t - t0).astype(float), np.nan)))
        own = ev["t0_next"]
        self.own_period = self._dense(
            np.where(own != MISSING_TICK, (own - t0).astype(float), np.nan)
        )
        self.reported = np.isfinite(self.t0)
        self.seen_fan = np.stack([self.reported & np.isfinite(c) for c in self.crossings], axis=1)

    def _dense(self, values) -> np.ndarray:
        out = np.full((self.n, self.C), np.nan)
        out[self._row, self._col] = values
        return out

    def gaps(self, gap_revolutions: int) -> list:
        """Runs of at least ``gap_revolutions`` revolutions in which no receiver reported."""
        found = []
        for c in np.flatnonzero(self.step - 1 >= gap_revolutions):
            before, after = self.host[:, c], self.host[:, c + 1]
            if np.isfinite(before).any() and np.isfinite(after).any():
                found.append((np.nanmax(before), np.nanmin(after)))
        return found


@dataclass(frozen=True)
class _Moments:
    """Per (receiver, fan): the kept angles' count, mean, scatter and their lag-1 sums."""

    valid: np.ndarray  # (N, 2, C)
    centred: np.ndarray  # (N, 2, C) offsets from the mean, 0 where not valid
    used: np.ndarray
    safe_used: np.ndarray
    mean: np.ndarray  # relative to the reference
    std: np.ndarray
    mean_variance: np.ndarray
    standard_errors: np.ndarray
    lag1: np.ndarray
    pair_count: np.ndarray


def _moments(valid, offset, adjacent, quantum: float) -> _Moments:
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
    return _Moments(
        valid,
        centred,
        used,
        safe_used,
        mean,
        std,
        mean_variance,
        np.sqrt(mean_variance),
        lag1,
        pair_count,
    )


def _drift(g: _Grid, m: _Moments, period_s: float, duration_s: float):
    """Straight-line fit of each angle against time: its change across the block."""
    times = np.where(m.valid, (g.ks - (g.ks[0] + g.ks[-1]) / 2.0) * period_s, 0.0)
    t_mean = times.sum(-1) / m.safe_used
    dt = np.where(m.valid, times - t_mean[..., None], 0.0)
    sxx = (dt**2).sum(-1)
    sxy = (dt * m.centred).sum(-1)
    fit_ok = (m.used >= 3) & (sxx > 0)
    slope = np.where(fit_ok, sxy / np.where(fit_ok, sxx, 1.0), np.nan)
    resid = (m.centred**2).sum(-1) - np.where(fit_ok, slope**2 * sxx, 0.0)
    slope_var = np.maximum(resid, 0.0) / np.maximum(m.used - 2, 1) / np.where(fit_ok, sxx, 1.0)
    # The lag-1 correlation that widens the mean's uncertainty widens the slope's alike.
    slope_var *= np.where(m.used >= 2, m.mean_variance * m.safe_used / m.std**2, 1.0)
    drift = slope * duration_s
    drift_se = np.where(fit_ok, np.sqrt(slope_var) * duration_s, np.nan)
    return np.where(fit_ok, drift, np.nan), drift_se


def _longest_absence(present: np.ndarray, revolutions: np.ndarray) -> np.ndarray:
    """Per row of ``present`` (N, C) over columns at ``revolutions`` (C,), ascending: the
    longest run of the window's revolutions in which that row reported nothing."""
    first, last = revolutions[0] - 1, revolutions[-1]
    seen = np.where(present, revolutions, first)
    last_seen = np.maximum.accumulate(seen, axis=1)
    before = np.concatenate([np.full((len(present), 1), first), last_seen[:, :-1]], axis=1)
    inner = np.where(present, revolutions - before - 1, 0).max(axis=1, initial=0)
    return np.maximum(inner, last - last_seen[:, -1])
