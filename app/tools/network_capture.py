"""Capturing the calibration frame live: every transmitter's sweeps of the frame's receivers.

The frame stands still; the receiver connection delivers the sweep events of all
transmitters mixed. A recorder on the :class:`app.device.DeviceController`'s pump thread
sorts each batch by transmitter into one :class:`core.capture.PostureCapture` per
transmitter; a timer on the GUI thread shows each transmitter's progress and receivers, and
when every transmitter seen has its full duration the captures are averaged
(:func:`core.capture.average_sweeps`) on a worker.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np
from PySide6.QtCore import QObject, QTimer, Signal

from app.device import DeviceController
from app.workers import TaskRunner
from core.capture import AveragedAngles, EventBlock, PostureCapture
from core.errors import FieldCalError, TooFewObservationsError


@dataclass(frozen=True)
class TransmitterProgress:
    """One transmitter's share of a running capture, for the progress table."""

    transmitter_id: int
    elapsed_s: float
    duration_s: float
    receivers_usable: int
    receivers_total: int
    events: int

    @property
    def complete(self) -> bool:
        return self.elapsed_s >= self.duration_s


@dataclass(frozen=True, eq=False)
class FrameCaptureResult:
    """The averaged angles of the frame from each transmitter, and every raw event."""

    transmitter_ids: tuple[int, ...]
    receiver_ids: tuple[int, ...]
    receiver_names: tuple[str, ...]
    averaged: tuple[AveragedAngles, ...]
    events: EventBlock
    captured_utc: str
    duration_s: float


class FrameCapture(QObject):
    """Runs one capture of the frame at a time (see the module docstring)."""

    progressed = Signal(object)  # tuple[TransmitterProgress, ...]
    finished = Signal(object)  # FrameCaptureResult
    failed = Signal(object)  # FieldCalError

    def __init__(self, device: DeviceController | None, runner: TaskRunner, parent=None):
        super().__init__(parent)
        self.device = device
        self.runner = runner
        self._lock = threading.Lock()
        self._captures: dict[int, PostureCapture] = {}
        self._since: int | None = None
        self._setup: tuple | None = None
        self._started = 0.0
        self._last_growth = 0.0
        self._last_count = 0
        self.timer = QTimer(self)
        self.timer.timeout.connect(self._poll)

    @property
    def active(self) -> bool:
        return self._setup is not None

    def unavailable_reason(self) -> str:
        """Why a capture cannot start now ('' when it can)."""
        if self.device is None:
            return (
                "This window was opened without a receiver connection; open it from the main "
                "window to capture live, or load a simulated scene."
            )
        if not self.device.connected or not self.device.tick_hz:
            return (
                "The receiver is not connected. Connect it on the Receiver connection page, or "
                "start the built-in simulator there with two or more transmitters."
            )
        return ""

    def start(
        self,
        receiver_ids,
        receiver_names,
        *,
        duration_s: float = 2.0,
        no_data_timeout_s: float = 5.0,
    ) -> None:
        if self.active:
            return
        reason = self.unavailable_reason()
        if reason:
            self.failed.emit(FieldCalError("Nothing can be captured now.", reason))
            return
        receiver_ids = tuple(int(r) for r in receiver_ids)
        if len(receiver_ids) < 2:
            self.failed.emit(
                FieldCalError(
                    "The calibration frame has fewer than two receivers.",
                    "Enter the frame's receivers and their channels first.",
                )
            )
            return
        with self._lock:
            self._captures = {}
            # With the built-in simulator the events after "now" are known exactly; a real
            # front end's first batch after pressing Capture is taken as it comes.
            simulator = self.device.simulator
            self._since = simulator.now_ticks() if simulator is not None else None
        self._setup = (
            receiver_ids,
            tuple(receiver_names),
            float(duration_s),
            float(no_data_timeout_s),
            float(self.device.tick_hz),
        )
        self._started = self._last_growth = time.monotonic()
        self._last_count = 0
        self.device.add_recorder(self._record)
        self.timer.start(250)

    def cancel(self) -> None:
        if not self.active:
            return
        self._stop()

    def _stop(self) -> None:
        self.timer.stop()
        if self.device is not None:
            self.device.remove_recorder(self._record)
        self._setup = None

    # ---------------------------------------------------------------- pump thread
    def _record(self, events: np.ndarray) -> None:
        setup = self._setup
        if setup is None:
            return
        receiver_ids, names, duration, _, tick_hz = setup
        with self._lock:
            if self._since is not None:
                events = events[events["t0"] >= self._since]
            for tx in np.unique(events["transmitter"]):
                capture = self._captures.get(int(tx))
                if capture is None:
                    capture = PostureCapture(receiver_ids, tick_hz, int(tx), duration, names=names)
                    self._captures[int(tx)] = capture
                capture.add(events[events["transmitter"] == tx])

    # ---------------------------------------------------------------- GUI thread
    def _poll(self) -> None:
        setup = self._setup
        if setup is None:
            return
        receiver_ids, names, duration, timeout, tick_hz = setup
        with self._lock:
            captures = dict(sorted(self._captures.items()))
        count = sum(len(c.events) for c in captures.values()) if captures else 0
        now = time.monotonic()
        if count > self._last_count:
            self._last_count, self._last_growth = count, now
        if now - self._last_growth > timeout:
            self._stop()
            self.failed.emit(
                TooFewObservationsError(
                    f"No sweep events arrived for {timeout:.0f} s; the capture stopped and "
                    "nothing was kept.",
                    "Check that the transmitters run and the frame's receivers face them, then "
                    "capture again.",
                )
            )
            return
        rows = []
        for tx, capture in captures.items():
            averaged = capture.result()
            rows.append(
                TransmitterProgress(
                    tx,
                    min(averaged.duration_s, duration),
                    duration,
                    averaged.usable_count,
                    len(receiver_ids),
                    len(capture.events),
                )
            )
        self.progressed.emit(tuple(rows))
        if captures and all(c.is_complete for c in captures.values()):
            self._stop()
            self.runner.submit(
                lambda ctx: self._average(captures, receiver_ids, names, duration, tick_hz),
                description="average the frame capture",
                on_done=self.finished.emit,
                on_error=self.failed.emit,
            )

    @staticmethod
    def _average(captures, receiver_ids, names, duration, tick_hz) -> FrameCaptureResult:
        ids = tuple(captures)
        averaged = tuple(captures[tx].result() for tx in ids)
        events = np.concatenate([captures[tx].events for tx in ids])
        return FrameCaptureResult(
            ids,
            receiver_ids,
            names,
            averaged,
            EventBlock(events, tick_hz, source="network frame capture"),
            time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            duration,
        )
