"""The live posture capture: events buffered as a reader thread delivers them, averaged
incrementally, with the quality gates the crew sees.

:class:`PostureCapture` screens each batch once when it arrives and files its events under
their averaging block (:mod:`core.capture.averaging`, step 2). A result re-averages only the
blocks that received events since the last one — normally the block of the newest
revolutions — and combines every block's sums (:mod:`core.capture.blocks`), so its cost
does not grow with the capture; and it is, digit for digit, what
:func:`~core.capture.averaging.average_sweeps` gives for the same events at once.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence

import numpy as np

from core.capture.averaging import (
    BLOCK_REVOLUTIONS,
    DEFAULT_DURATION_S,
    AveragingOptions,
    Screened,
    anchor_of,
    as_sweep_events,
    average_block,
    block_layout,
    check_gap,
    check_receiver_ids,
    check_tick_hz,
    screen,
)
from core.capture.blocks import BlockAverage, BlockTable, combine_blocks
from core.capture.events import SWEEP_EVENT_DTYPE
from core.capture.gates import (
    DEFAULT_SCATTER_LIMIT_RAD,
    DEFAULT_STILL_LIMIT_RAD,
    QualityGate,
    evaluate_gates,
)
from core.capture.results import AveragedAngles
from core.errors import InputError


class _Block:
    """The screened events of one averaging block, in order of arrival, and its last
    average (None while it has events not yet averaged)."""

    def __init__(self):
        self.parts: list[Screened] = []
        self.average: BlockAverage | None = None

    def add(self, part: Screened) -> None:
        self.parts.append(part)
        self.average = None

    def events(self) -> Screened:
        if len(self.parts) > 1:  # joined once, so that later averages do not join again
            first = self.parts[0]
            joined = {
                name: np.concatenate([p.columns[name] for p in self.parts])
                for name in first.columns
            }
            row = np.concatenate([p.row for p in self.parts])
            self.parts = [Screened(joined, row, first.counts, first.rejected)]
        return self.parts[0]


class PostureCapture:
    """Buffers the events of one posture as they arrive and averages them on request.

    ``add`` may be called from a reader thread while another thread asks for ``gates()`` or
    ``result()``: the buffer is guarded by a lock, and averaging works on what was added
    before it began. Every event added since the capture began (or since the receiver last
    restarted, see :meth:`note_restart`) is kept (``events``), whatever its transmitter or
    quality, so the project file can store the raw data. The capture does not stop by
    itself: the caller stops adding once ``is_complete``.

    Args:
        receiver_ids: the array's receiver IDs in array order.
        tick_hz: ticks per second of the events' clock.
        transmitter_id: the transmitter this posture is measured from.
        duration_s: how long to capture (003 §6: ≥ 1–2 s).
        names: receiver names for the gate messages (default "receiver <id>").
        scatter_limit_rad, still_limit_rad: gate limits (see :func:`evaluate_gates`).
        **options: passed to :func:`~core.capture.averaging.average_sweeps`
            (``min_revolutions``, ...).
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
        self._ids = check_receiver_ids(receiver_ids)
        self.receiver_ids = tuple(int(i) for i in self._ids)
        self.tick_hz = check_tick_hz(tick_hz)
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
        # Unknown or bad options fail here, not at the first result.
        self._averaging = AveragingOptions(**options)
        self._options = dict(options)
        self._lock = threading.Lock()  # the buffer and the blocks
        self._averaging_lock = threading.Lock()  # one average at a time
        self._restarts: list[float] = []
        self._before_restart = np.zeros(0, dtype=SWEEP_EVENT_DTYPE)
        self.reset()

    def reset(self) -> None:
        """Discard everything buffered and start the posture again."""
        with self._lock:
            self._clear()
            self._restarts = []
            self._before_restart = np.zeros(0, dtype=SWEEP_EVENT_DTYPE)

    def _clear(self) -> None:
        # A growing buffer, not a list of chunks: concatenating structured arrays costs
        # more than averaging them. Rows below ``_size`` are never written again, so a
        # snapshot view stays valid while the reader thread appends.
        self._buffer = np.zeros(1024, dtype=SWEEP_EVENT_DTYPE)
        self._size = 0
        self._noted: list[tuple[float, float]] = []
        self._version = 0
        self._cached: tuple[int, AveragedAngles] | None = None
        self._reference: int | None = None  # the first good event's revolution
        self._lowest: int | None = None  # the lowest revolution, as an offset from it
        self._blocks: dict[int, _Block] = {}
        self._table = BlockTable(len(self._ids))  # the blocks' sums, row = block number
        self._screen_counts: dict | None = None
        self._screen_rejected = np.zeros((len(self._ids), 2), dtype=np.int64)

    def add(self, events) -> None:
        """Buffer a chunk of events (any size, any order, any transmitter)."""
        chunk = as_sweep_events(events, self.tick_hz)
        if len(chunk) == 0:
            return
        screened = screen(chunk, self._ids, self.transmitter_id, self._averaging)
        with self._lock:
            end = self._size + len(chunk)
            if end > len(self._buffer):
                grown = np.zeros(max(end, 2 * len(self._buffer)), dtype=SWEEP_EVENT_DTYPE)
                grown[: self._size] = self._buffer[: self._size]
                self._buffer = grown
            self._buffer[self._size : end] = chunk
            self._size = end
            self._version += 1
            self._count(screened)
            self._file(screened)

    def _count(self, screened: Screened) -> None:
        if self._screen_counts is None:
            self._screen_counts = dict(screened.counts)
        else:
            for reason, count in screened.counts.items():
                self._screen_counts[reason] += count
        self._screen_rejected += screened.rejected

    def _file(self, screened: Screened) -> None:
        """Put a screened batch's events in their blocks (lock held)."""
        if not len(screened):
            return
        revolution = screened.columns["revolution"]
        if self._reference is None:
            self._reference = int(revolution[0])
        offsets, lowest = block_layout(revolution, self._reference, self._lowest)
        if self._lowest is not None and lowest < self._lowest:
            # Revolutions below the first block (a late event, or one with a wrong number):
            # the blocks now count from lower down, so file everything again, in order.
            self._lowest = lowest
            self._blocks = {}
            self._table = BlockTable(len(self._ids))
            self._file(
                screen(self._buffer[: self._size], self._ids, self.transmitter_id, self._averaging)
            )
            return
        self._lowest = lowest
        index = (offsets - lowest) // BLOCK_REVOLUTIONS
        if np.all(index == index[0]):  # the usual batch: a few revolutions of one block
            self._blocks.setdefault(int(index[0]), _Block()).add(screened)
            return
        for block in np.unique(index):
            self._blocks.setdefault(int(block), _Block()).add(screened.take(index == block))

    def note_gap(self, start: float, end: float) -> None:
        """Record that the transport lost the port between these host times (s)."""
        gap = check_gap(start, end)
        with self._lock:
            self._noted.append(gap)
            self._version += 1

    def note_restart(self, host_time: float) -> None:
        """The receiver restarted at ``host_time`` (a
        :class:`~core.hardware.transport.DeviceRestarted`): its clock and revolution
        counters began again, so what was buffered before can never be averaged with what
        follows. The capture is split there: it starts again with the events that follow,
        and keeps the earlier ones apart (:attr:`events_before_restart`), never averaged.
        The interval from the last event before to the restart is noted as a data gap, so
        that the "no data gaps" gate tells the crew."""
        host_time = float(host_time)
        if not np.isfinite(host_time):
            raise InputError(f"A restart needs a host time in s; got {host_time!r}.")
        with self._lock:
            self._restarts.append(host_time)
            if self._size == 0:
                return
            before = self._buffer[: self._size]
            last = float(np.nanmax(before["host_time"])) if self._size else host_time
            self._before_restart = np.concatenate([self._before_restart, before])
            self._clear()
            self._noted.append((min(last, host_time), host_time))

    @property
    def restarts(self) -> tuple[float, ...]:
        """Host times of the receiver restarts noted during this capture."""
        with self._lock:
            return tuple(self._restarts)

    @property
    def events_before_restart(self) -> np.ndarray:
        """Events buffered before the last restart: kept for the record, never averaged."""
        with self._lock:
            return self._before_restart.copy()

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
        """Averaged angles over everything buffered so far: the blocks that received
        events since the last result are averaged again, the others reused."""
        with self._averaging_lock:
            with self._lock:
                version = self._version
                cached = self._cached
                if cached is not None and cached[0] == version:
                    return cached[1]
                table = self._table
                pending = [(k, b, b.events()) for k, b in self._blocks.items() if b.average is None]
                counts = dict(self._screen_counts or {})
                rejected = self._screen_rejected.copy()
                noted = list(self._noted)
                anchor = anchor_of(self._reference or 0, self._lowest or 0)
            for row, block, part in pending:  # outside the buffer lock: add() goes on
                average = average_block(
                    part, self._ids, self.transmitter_id, self.tick_hz, self._averaging, anchor
                )
                table.set(row, average)
                with self._lock:
                    if block.parts[-1] is part:  # nothing added to it meanwhile: keep it
                        block.average = average
            averaged = combine_blocks(
                table,
                counts,
                rejected,
                noted,
                self._ids,
                self.transmitter_id,
                self.tick_hz,
                self._averaging,
            )
            with self._lock:
                if self._version == version:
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
