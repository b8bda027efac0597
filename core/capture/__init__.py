"""From sweep events to averaged scan angles: :mod:`core.capture.events` (the record),
:mod:`core.capture.results` (what a capture yields), :mod:`core.capture.clock` (the head's
revolution clock), :mod:`core.capture.averaging` and :mod:`core.capture.blocks` (averaging,
block by block), :mod:`core.capture.live` (the live posture capture) and
:mod:`core.capture.gates` (the quality gates the crew sees)."""

from core.capture.averaging import (
    DEFAULT_DURATION_S,
    DEFAULT_REJECT_FLAGS,
    as_sweep_events,
    average_sweeps,
)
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
from core.capture.gates import (
    DEFAULT_SCATTER_LIMIT_RAD,
    DEFAULT_STILL_LIMIT_RAD,
    QualityGate,
    evaluate_gates,
)
from core.capture.live import PostureCapture
from core.capture.results import REJECTION_REASONS, AveragedAngles

__all__ = [
    "DEFAULT_DURATION_S",
    "DEFAULT_REJECT_FLAGS",
    "DEFAULT_SCATTER_LIMIT_RAD",
    "DEFAULT_STILL_LIMIT_RAD",
    "FLAG_DEVICE_ERROR",
    "FLAG_LOW_SIGNAL",
    "FLAG_MULTIPATH",
    "FLAG_PLANE1_MISSING",
    "FLAG_PLANE2_MISSING",
    "FLAG_SATURATED",
    "MISSING_TICK",
    "REJECTION_REASONS",
    "SWEEP_EVENT_DTYPE",
    "AveragedAngles",
    "EventBlock",
    "PostureCapture",
    "QualityGate",
    "as_sweep_events",
    "average_sweeps",
    "empty_events",
    "evaluate_gates",
    "events_from_seconds",
    "ticks_to_seconds",
]
