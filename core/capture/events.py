"""The sweep event: one revolution of one transmitter seen by one receiver.

This record is defined once. The hardware link produces it, the capture averages it, and
the project file stores it verbatim (a compound HDF5 dataset of this dtype), so that every
result can be re-solved from the raw events.

Times are integer ticks of the front end's clock, whose rate (``tick_hz``) travels with the
events in an :class:`EventBlock`; :func:`events_from_seconds` converts times in seconds.
Ticks are 64-bit and never wrap (a front end with a narrower counter must unwrap it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.errors import InputError

#: A time that was not measured (plane not seen, next strobe not yet known).
MISSING_TICK = np.iinfo(np.int64).min

# Flag bits, set by the front end or by the capture.
FLAG_PLANE1_MISSING = 1 << 0  # fan 1 did not reach the receiver this revolution
FLAG_PLANE2_MISSING = 1 << 1
FLAG_LOW_SIGNAL = 1 << 2  # pulse amplitude below the front end's threshold
FLAG_SATURATED = 1 << 3  # pulse clipped (too close / reflection)
FLAG_MULTIPATH = 1 << 4  # more than one pulse per fan: a reflection is likely
FLAG_DEVICE_ERROR = 1 << 7

SWEEP_EVENT_DTYPE = np.dtype(
    [
        ("transmitter", "u1"),  # transmitter ID on the shared optical channel
        ("receiver", "u2"),  # receiver (photodiode channel) ID
        ("revolution", "u4"),  # head revolution counter of that transmitter (wraps at 2³²)
        ("t0", "i8"),  # strobe, ticks
        ("t1", "i8"),  # fan 1 crossing, ticks, or MISSING_TICK
        ("t2", "i8"),  # fan 2 crossing, ticks, or MISSING_TICK
        ("t0_next", "i8"),  # next strobe, ticks, or MISSING_TICK when not known yet
        ("quality", "u1"),  # signal quality 0–255 (255 best, 0 unknown)
        ("flags", "u1"),  # FLAG_* bits
        ("host_time", "f8"),  # host clock when received, s (UNIX time); for gap accounting
    ]
)


def empty_events(count: int = 0) -> np.ndarray:
    """An array of ``count`` events with every time missing."""
    events = np.zeros(count, dtype=SWEEP_EVENT_DTYPE)
    for name in ("t1", "t2", "t0_next"):
        events[name] = MISSING_TICK
    return events


@dataclass(frozen=True, eq=False)
class EventBlock:
    """Sweep events with the clock they are timed in.

    Attributes:
        events: structured array of :data:`SWEEP_EVENT_DTYPE`.
        tick_hz: ticks per second of the front end's clock.
        source: where the events came from (port URL, file, "simulator").
    """

    events: np.ndarray
    tick_hz: float
    source: str = ""
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.events.dtype != SWEEP_EVENT_DTYPE:
            raise InputError("Events must use SWEEP_EVENT_DTYPE.")
        if not np.isfinite(self.tick_hz) or self.tick_hz <= 0:
            raise InputError(f"The tick rate must be a positive frequency; got {self.tick_hz}.")

    def __len__(self) -> int:
        return len(self.events)

    def seconds(self, name: str) -> np.ndarray:
        """A time column in seconds, NaN where missing."""
        return ticks_to_seconds(self.events[name], self.tick_hz)


def ticks_to_seconds(ticks: np.ndarray, tick_hz: float) -> np.ndarray:
    ticks = np.asarray(ticks)
    return np.where(ticks == MISSING_TICK, np.nan, ticks.astype(float) / tick_hz)


def events_from_seconds(
    transmitter,
    receiver,
    revolution,
    t0,
    t1,
    t2,
    t0_next=None,
    *,
    tick_hz: float,
    quality=0,
    flags=0,
    host_time=0.0,
) -> np.ndarray:
    """Build events from times in seconds (NaN: missing), rounding to the clock's ticks.

    Negative or non-finite times other than NaN-for-missing are kept as they are converted
    (a negative time stays negative), so the capture can count them as bad rather than have
    them disappear here.
    """
    t0 = np.atleast_1d(np.asarray(t0, dtype=float))
    n = len(t0)
    events = empty_events(n)
    events["transmitter"] = transmitter
    events["receiver"] = receiver
    events["revolution"] = revolution
    events["quality"] = quality
    events["flags"] = flags
    events["host_time"] = host_time
    columns = {"t0": t0, "t1": t1, "t2": t2, "t0_next": np.nan if t0_next is None else t0_next}
    for name, value in columns.items():
        seconds = np.broadcast_to(np.asarray(value, dtype=float), (n,))
        ticks = np.full(n, MISSING_TICK, dtype=np.int64)
        finite = np.isfinite(seconds)
        ticks[finite] = np.round(seconds[finite] * tick_hz).astype(np.int64)
        events[name] = ticks
    missing1 = events["t1"] == MISSING_TICK
    missing2 = events["t2"] == MISSING_TICK
    events["flags"] |= np.where(missing1, FLAG_PLANE1_MISSING, 0).astype(np.uint8)
    events["flags"] |= np.where(missing2, FLAG_PLANE2_MISSING, 0).astype(np.uint8)
    return events
