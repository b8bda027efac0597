"""From a live stream of sweep events to epochs: one revolution of one transmitter, the
scan angles of every receiver of the array in that revolution.

The live pose trace (:mod:`core.station.live_poses`) resects every epoch; this module only
groups and converts, vectorized, so that a 4 × 8 × 50 Hz stream costs a few array
operations per batch, whatever its size.

An epoch is *closed* — handed on — once a later revolution of the same transmitter has
arrived: a front end may split one revolution's events over two blocks, and the newest
revolution is held back until the next batch shows it is complete. :meth:`flush` closes
everything (the end of a stream).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from core.capture.averaging import as_sweep_events, check_receiver_ids, check_tick_hz
from core.capture.events import MISSING_TICK, SWEEP_EVENT_DTYPE
from core.instruments.transmitter import TWO_PI


def event_scan_angles(events: np.ndarray) -> np.ndarray:
    """Scan angles (K, 2) in rad of single events, θ_j = 2π (t_j − t0) / (t0_next − t0),
    NaN where a fan was missed or the next strobe is not known. One revolution's angles:
    for display and for live poses, not for a calibration (a capture averages them)."""
    t0 = events["t0"]
    t0_next = events["t0_next"]
    period = np.where(t0_next != MISSING_TICK, t0_next - t0, 0).astype(float)
    ok_period = period > 0
    theta = np.full((len(events), 2), np.nan)
    for j, name in enumerate(("t1", "t2")):
        t = events[name]
        ok = (t != MISSING_TICK) & ok_period
        theta[ok, j] = np.mod(TWO_PI * (t[ok] - t0[ok]) / period[ok], TWO_PI)
    return theta


@dataclass(frozen=True, eq=False)
class Epochs:
    """Closed epochs of one transmitter, in order of revolution.

    Attributes:
        transmitter_id: the events' transmitter ID.
        revolutions: (E,) head revolution counter of each epoch.
        time_s: (E,) the epoch's strobe time on the front end's clock, s.
        angles: (E, N, 2) scan angles in rad per receiver of the array (array order), NaN
            where a receiver did not see a fan (or sent nothing).
    """

    transmitter_id: int
    revolutions: np.ndarray
    time_s: np.ndarray
    angles: np.ndarray

    def __len__(self) -> int:
        return len(self.revolutions)

    def receivers_seen(self) -> np.ndarray:
        """(E,) receivers that saw both fans in each epoch."""
        return np.count_nonzero(np.isfinite(self.angles).all(axis=2), axis=1)


class EpochAssembler:
    """Groups sweep events, batch by batch, into :class:`Epochs` per transmitter.

    Args:
        receiver_ids: the events' receiver ID of each receiver of the array, in array order
            (events of other receivers are ignored).
        tick_hz: ticks per second of the events' clock.
    """

    def __init__(self, receiver_ids: Sequence[int], tick_hz: float):
        ids = check_receiver_ids(receiver_ids)
        self.receiver_ids = tuple(int(i) for i in ids)
        self.tick_hz = check_tick_hz(tick_hz)
        self._order = np.argsort(ids, kind="stable")
        self._sorted = ids[self._order]
        self._held = np.zeros(0, dtype=SWEEP_EVENT_DTYPE)

    def add(self, events) -> list[Epochs]:
        """Take a batch of events (any transmitters, in order of arrival); return the epochs
        it closes, one :class:`Epochs` per transmitter that has any."""
        chunk = as_sweep_events(events)
        if len(self._held):
            chunk = np.concatenate([self._held, chunk])
        if len(chunk) == 0:
            return []
        chunk = chunk[self._ours(chunk)]
        transmitter = chunk["transmitter"]
        revolution = chunk["revolution"]
        # The newest revolution of each transmitter (by arrival: the last event's) is held.
        held = np.zeros(len(chunk), dtype=bool)
        for tx in np.unique(transmitter):
            last = np.flatnonzero(transmitter == tx)[-1]
            held |= (transmitter == tx) & (revolution == revolution[last])
        self._held = chunk[held]
        return self._group(chunk[~held])

    def flush(self) -> list[Epochs]:
        """Close every epoch held back (the stream ended)."""
        held, self._held = self._held, np.zeros(0, dtype=SWEEP_EVENT_DTYPE)
        return self._group(held)

    def reset(self) -> None:
        """Forget what is held (the receiver restarted: its counters begin again)."""
        self._held = np.zeros(0, dtype=SWEEP_EVENT_DTYPE)

    def _ours(self, events: np.ndarray) -> np.ndarray:
        where = np.searchsorted(self._sorted, events["receiver"])
        where = np.minimum(where, len(self._sorted) - 1)
        return self._sorted[where] == events["receiver"]

    def _group(self, events: np.ndarray) -> list[Epochs]:
        if len(events) == 0:
            return []
        receiver = self._order[np.searchsorted(self._sorted, events["receiver"])]
        theta = event_scan_angles(events)
        n = len(self.receiver_ids)
        out = []
        transmitter = events["transmitter"]
        for tx in np.unique(transmitter):
            mine = transmitter == tx
            revolutions, epoch = np.unique(events["revolution"][mine], return_inverse=True)
            angles = np.full((len(revolutions), n, 2), np.nan)
            angles[epoch, receiver[mine]] = theta[mine]
            strobe = np.full(len(revolutions), np.iinfo(np.int64).max)
            np.minimum.at(strobe, epoch, events["t0"][mine])
            out.append(Epochs(int(tx), revolutions.astype(np.int64), strobe / self.tick_hz, angles))
        return out
