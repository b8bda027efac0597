"""The live pose trace: every epoch of every transmitter resected as the events stream in.

A receiver thread hands batches of sweep events to :meth:`LivePoses.add` (cheap: it only
queues them); another thread calls :meth:`LivePoses.process` every 100–250 ms, which groups
what arrived into epochs (:mod:`core.capture.epochs`) and resects each transmitter's new
epochs with one :func:`~core.station.resection.resect_batch` call, warm-started from that
transmitter's last pose. :meth:`LivePoses.state` is an immutable snapshot for a display:
per transmitter the poses of the last ``window_s`` seconds, their scatter (σ, mm), and
every epoch that could not be resected, counted by reason — none is dropped silently.

The poses are the probe point (array origin) ``tx_from_array.T`` in the transmitter's frame,
in mm. A transmitter without an instrument definition is not resected: its epochs are
counted as such, never solved with another transmitter's parameters.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from core.capture.epochs import EpochAssembler, Epochs
from core.errors import FieldCalError
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import Transmitter
from core.station.resection import DEFAULT_SIGMA, resect_batch

#: A receiver must see both fans; resection needs three such (core.station.resection).
MIN_RECEIVERS = 3
#: A transmitter's last pose warm-starts its next batch if it is no older than this (s of
#: the front end's clock); after a longer gap the batch starts from its own median angles.
WARM_START_S = 1.0

FAILURE_WORDS = {
    "too_few_receivers": "too few receivers",
    "not_solved": "no pose found",
    "no_instrument": "no transmitter definition",
}


@dataclass(frozen=True)
class LiveInstrument:
    """The transmitter a channel's epochs are resected with, and where it came from in the
    crew's words ("project's transmitter", "simulator's model")."""

    transmitter: Transmitter
    source: str


@dataclass(frozen=True, eq=False)
class TransmitterTrace:
    """One transmitter's live poses (a snapshot).

    Attributes:
        transmitter_id: the channel.
        source: where its instrument came from ("" when it has none and is not resected).
        time_s: (K,) epoch times of the poses of the last window, s (front end's clock).
        positions: (K, 3) probe points in the tx frame, mm.
        epochs: epochs seen since the start.
        solved: epochs resected.
        failures: epochs not resected, by reason (keys of :data:`FAILURE_WORDS`).
        variance_factor: median σ̂0² of the window's poses (≈ 1 when the angle σ is right).
    """

    transmitter_id: int
    source: str
    time_s: np.ndarray
    positions: np.ndarray
    epochs: int
    solved: int
    failures: Mapping[str, int]
    variance_factor: float

    @property
    def failed(self) -> int:
        return int(sum(self.failures.values()))

    @property
    def mean(self) -> np.ndarray:
        """(3,) mean probe point over the window, mm (NaN without poses)."""
        if len(self.positions) == 0:
            return np.full(3, np.nan)
        return self.positions.mean(axis=0)

    @property
    def deviations(self) -> np.ndarray:
        """(K, 3) poses minus their mean over the window, mm."""
        return self.positions - self.mean

    @property
    def sigma_mm(self) -> np.ndarray:
        """(3,) standard deviation of X, Y, Z over the window, mm (NaN below 2 poses)."""
        if len(self.positions) < 2:
            return np.full(3, np.nan)
        return self.positions.std(axis=0, ddof=1)

    @property
    def sigma_3d_mm(self) -> float:
        """√(σX² + σY² + σZ²), mm: the scatter of the probe point in space."""
        return float(np.sqrt(np.sum(self.sigma_mm**2)))


@dataclass(frozen=True, eq=False)
class LivePoseState:
    """Every transmitter's trace, and how the pipeline keeps up."""

    traces: tuple[TransmitterTrace, ...]
    window_s: float
    version: int
    batches: int
    batch_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))  # recent batches

    def trace(self, transmitter_id: int) -> TransmitterTrace | None:
        return next((t for t in self.traces if t.transmitter_id == transmitter_id), None)


class _Trace:
    """Mutable per-transmitter state (under the pipeline's lock)."""

    def __init__(self, transmitter_id: int, instrument: LiveInstrument | None, capacity: int):
        self.transmitter_id = transmitter_id
        self.instrument = instrument
        self.time_s = np.zeros(0)
        self.positions = np.zeros((0, 3))
        self.variance = np.zeros(0)
        self.capacity = capacity
        self.epochs = 0
        self.solved = 0
        self.failures = dict.fromkeys(FAILURE_WORDS, 0)
        self.last: tuple[float, np.ndarray, np.ndarray] | None = None  # time, R, T

    def keep(self, time_s, positions, variance, window_s: float) -> None:
        t = np.concatenate([self.time_s, time_s])
        p = np.concatenate([self.positions, positions])
        v = np.concatenate([self.variance, variance])
        keep = t >= t[-1] - window_s if len(t) else np.zeros(0, bool)
        keep[: max(0, len(t) - self.capacity)] = False
        self.time_s, self.positions, self.variance = t[keep], p[keep], v[keep]

    def snapshot(self) -> TransmitterTrace:
        return TransmitterTrace(
            self.transmitter_id,
            self.instrument.source if self.instrument else "",
            self.time_s,
            self.positions,
            self.epochs,
            self.solved,
            dict(self.failures),
            float(np.median(self.variance)) if len(self.variance) else float("nan"),
        )


class LivePoses:
    """Resects every epoch of a live stream, batch by batch (see the module's notes).

    Args:
        array: the receiver array (positions in the array frame, mm).
        receiver_ids: the events' receiver ID of each receiver, array order.
        tick_hz: the events' clock.
        instruments: transmitter ID → :class:`LiveInstrument`; epochs of other transmitters
            are counted (``no_instrument``), not resected.
        sigma: a-priori σ of one epoch's scan angle, rad.
        window_s: how many seconds of poses the snapshot keeps (the σ is over these).
        max_iterations, tolerance: of each batch's Levenberg–Marquardt (``resect_batch``).
            A warm-started epoch reaches ``resect``'s pose to ~1e-6 mm in 3 iterations at
            ``tolerance`` 1e-6, where the default 1e-10 takes 4–13 (an epoch then costs
            twice as much, bench/bench_live_poses.py) for no digit a display shows.
    """

    def __init__(
        self,
        array: ReceiverArray,
        receiver_ids: Sequence[int],
        tick_hz: float,
        instruments: Mapping[int, LiveInstrument],
        *,
        sigma: float = DEFAULT_SIGMA,
        window_s: float = 10.0,
        max_iterations: int = 30,
        tolerance: float = 1e-6,
    ):
        self.array = array
        self.assembler = EpochAssembler(receiver_ids, tick_hz)
        if len(self.assembler.receiver_ids) != len(array):
            raise ValueError("one receiver ID per receiver of the array")
        self.instruments = dict(instruments)
        self.sigma = float(sigma)
        self.window_s = float(window_s)
        self.max_iterations = int(max_iterations)
        self.tolerance = float(tolerance)
        self._capacity = int(self.window_s * 250) + 1  # poses kept per transmitter
        self._pending: list[np.ndarray] = []
        self._pending_lock = threading.Lock()
        self._process_lock = threading.Lock()  # one process() at a time
        self._lock = threading.Lock()  # the traces
        self._traces: dict[int, _Trace] = {}
        self._version = 0
        self._batches = 0
        self._batch_ms: list[float] = []

    # ------------------------------------------------------------------ input
    def add(self, events: np.ndarray) -> None:
        """Queue a batch of sweep events (any thread; it only appends)."""
        with self._pending_lock:
            self._pending.append(events)

    def reset(self) -> None:
        """Forget the traces and what is queued (a new stream, or the receiver restarted)."""
        with self._process_lock:
            with self._pending_lock:
                self._pending = []
            self.assembler.reset()
            with self._lock:
                self._traces = {}
                self._version += 1

    # ------------------------------------------------------------------ work
    def process(self, *, flush: bool = False) -> int:
        """Resect the epochs closed by what was queued since the last call; returns how many
        epochs were handled (resected or counted as failed). ``flush`` closes every epoch,
        the newest too (the end of a stream)."""
        with self._process_lock:
            with self._pending_lock:
                pending, self._pending = self._pending, []
            if not pending and not flush:
                return 0
            started = time.perf_counter()
            groups = []
            if pending:
                events = pending[0] if len(pending) == 1 else np.concatenate(pending)
                groups = self.assembler.add(events)
            if flush:
                groups += self.assembler.flush()
            handled = 0
            for epochs in groups:
                handled += self._resect(epochs)
            with self._lock:
                self._version += 1
                self._batches += 1
                self._batch_ms = [*self._batch_ms[-199:], 1e3 * (time.perf_counter() - started)]
            return handled

    def _trace(self, transmitter_id: int) -> _Trace:
        trace = self._traces.get(transmitter_id)
        if trace is None:
            trace = _Trace(transmitter_id, self.instruments.get(transmitter_id), self._capacity)
            with self._lock:
                self._traces[transmitter_id] = trace
        return trace

    def _resect(self, epochs: Epochs) -> int:
        trace = self._trace(epochs.transmitter_id)
        count = len(epochs)
        if trace.instrument is None:
            with self._lock:
                trace.epochs += count
                trace.failures["no_instrument"] += count
            return count
        usable = epochs.receivers_seen() >= MIN_RECEIVERS
        times = epochs.time_s[usable]
        positions = np.zeros((0, 3))
        variance = np.zeros(0)
        not_solved = 0
        if usable.any():
            initial = None
            if trace.last is not None and 0 <= times[0] - trace.last[0] <= WARM_START_S:
                initial = (trace.last[1], trace.last[2])
            try:
                result = resect_batch(
                    trace.instrument.transmitter,
                    self.array,
                    epochs.angles[usable],
                    self.sigma,
                    initial=initial,
                    max_iterations=self.max_iterations,
                    tolerance=self.tolerance,
                )
            except FieldCalError:  # the batch's median start failed: no epoch is solved
                not_solved = int(usable.sum())
                times = times[:0]
            else:
                ok = result.converged
                not_solved = int(np.count_nonzero(~ok))
                times = times[ok]
                positions = result.translations[ok]
                variance = result.variance_factors[ok]
                if ok.any():
                    last = np.flatnonzero(ok)[-1]
                    trace.last = (times[-1], result.rotations[last], result.translations[last])
        with self._lock:
            trace.epochs += count
            trace.solved += len(times)
            trace.failures["too_few_receivers"] += int(np.count_nonzero(~usable))
            trace.failures["not_solved"] += not_solved
            if len(times):
                trace.keep(times, positions, variance, self.window_s)
        return count

    # ------------------------------------------------------------------ output
    def state(self) -> LivePoseState:
        """An immutable snapshot of every transmitter's trace (any thread)."""
        with self._lock:
            traces = tuple(self._traces[k].snapshot() for k in sorted(self._traces))
            return LivePoseState(
                traces, self.window_s, self._version, self._batches, np.asarray(self._batch_ms)
            )

    @property
    def version(self) -> int:
        """Changes whenever :meth:`state` would (cheap to poll)."""
        with self._lock:
            return self._version
