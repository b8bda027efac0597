"""From sweep events to averaged scan angles (see :mod:`core.capture.events` for the record)."""

from core.capture.events import (
    FLAG_DEVICE_ERROR,
    FLAG_LOW_SIGNAL,
    FLAG_MULTIPATH,
    FLAG_PLANE1_MISSING,
    FLAG_PLANE2_MISSING,
    FLAG_SATURATED,
    MISSING_TICK,
    SWEEP_EVENT_DTYPE,
    EventBlock,
    empty_events,
    events_from_seconds,
    ticks_to_seconds,
)

__all__ = [
    "FLAG_DEVICE_ERROR",
    "FLAG_LOW_SIGNAL",
    "FLAG_MULTIPATH",
    "FLAG_PLANE1_MISSING",
    "FLAG_PLANE2_MISSING",
    "FLAG_SATURATED",
    "MISSING_TICK",
    "SWEEP_EVENT_DTYPE",
    "EventBlock",
    "empty_events",
    "events_from_seconds",
    "ticks_to_seconds",
]
