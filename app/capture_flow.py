"""One posture capture, start to finish: buffer events, watch the gates, average, resect.

Used by the probe-calibration and point-measurement pages. The events flow from the device
pump thread straight into a :class:`core.capture.PostureCapture`; this object polls it a
few times a second for the countdown and the live quality gates, and when the duration is
reached solves the posture on a worker thread.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from PySide6.QtCore import QObject, QTimer, Signal

from app.device import DeviceController
from app.workers import TaskRunner
from core.capture import AveragedAngles, EventBlock, PostureCapture
from core.capture.gates import QualityGate
from core.errors import FieldCalError, TooFewObservationsError
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import Transmitter
from core.project.records import SolveSettings
from core.project.solve import resect_averaged
from core.station.resection import ResectionResult


@dataclass(frozen=True)
class CapturedPosture:
    """What one capture produced. ``resection`` is None when it could not be solved, and
    ``problem`` then says why (the raw events are kept either way). ``settings`` are the
    ones it was solved with — what the project stores, so a re-solve gives the same
    numbers. A resection that fails its global test is kept, marked by :attr:`failed_test`:
    the page shows why, leaves it out of its point by default, and offers a re-capture."""

    events: EventBlock
    averaged: AveragedAngles
    resection: ResectionResult | None
    problem: FieldCalError | None
    gates: tuple[QualityGate, ...]
    captured_utc: str
    settings: SolveSettings = field(default_factory=SolveSettings)

    @property
    def sigma_floor(self) -> float:
        return self.settings.sigma_floor

    @property
    def failed_test(self) -> bool:
        """True when the posture was solved but its resection fails its global test."""
        return self.resection is not None and not self.resection.global_test_passed

    def failure_text(self) -> str:
        """Why the posture failed its global test, and what to do (empty when it passed)."""
        if not self.failed_test:
            return ""
        r = self.resection
        if r.redundancy <= 0:
            why = "too few angles to test it (exactly determined)"
        else:
            why = (
                f"its residuals are {r.variance_factor:.1f} times what the capture's noise "
                f"allows (p = {r.global_test_p:.2g})"
            )
        return (
            f"Posture failed its global test: {why}. It is left out of the point; hold the "
            "array still with more receivers facing the transmitter and capture it again."
        )


def capture_settings(averaged: AveragedAngles, **resect_options) -> SolveSettings:
    """The settings a live capture is solved and stored with: the defaults, the gaps the
    transport noted, and any resection options the page asked for."""
    gaps = tuple(tuple(map(float, g)) for g in averaged.gaps)
    return SolveSettings(averaging={"noted_gaps": gaps} if gaps else {}, **resect_options)


class PostureCaptureRunner(QObject):
    """Runs one capture at a time; the pages show its countdown, gates and result."""

    progressed = Signal(float, float, object)  # elapsed s, duration s, gates (tuple)
    finished = Signal(object)  # CapturedPosture
    failed = Signal(object)  # FieldCalError
    # A capture started (True) or ended in any way (False): the status bar shows it on every
    # page and offers Cancel.
    active_changed = Signal(bool)

    def __init__(self, device: DeviceController, runner: TaskRunner, parent=None):
        super().__init__(parent)
        self.device = device
        self.runner = runner
        self.capture: PostureCapture | None = None
        self.timer = QTimer(self)
        self.timer.timeout.connect(self._poll)
        self._context = None
        self._started = 0.0
        self._last_growth = 0.0
        self._last_count = 0
        # The capture a lost link interrupted, kept (raw events in memory) until the crew
        # keeps it as a posture, captures again, or it is replaced by the next one.
        self.interrupted: tuple[PostureCapture, tuple, str] | None = None
        device.link_lost.connect(self.link_lost)

    @property
    def active(self) -> bool:
        return self.capture is not None

    def start(
        self,
        tx: Transmitter,
        array: ReceiverArray,
        receiver_ids,
        transmitter_id: int,
        *,
        duration_s: float = 2.0,
        resect_options: dict | None = None,
        no_data_timeout_s: float = 5.0,
    ) -> None:
        if self.capture is not None:
            return
        if not self.device.connected or not self.device.tick_hz:
            self.failed.emit(
                FieldCalError(
                    "The receiver is not connected, so nothing can be captured.",
                    "Connect it on the Receiver connection page (or start the simulator).",
                )
            )
            return
        self.capture = PostureCapture(
            tuple(receiver_ids),
            self.device.tick_hz,
            transmitter_id=transmitter_id,
            duration_s=duration_s,
        )
        self._context = (tx, array, dict(resect_options or {}), no_data_timeout_s)
        self._started = self._last_growth = time.monotonic()
        self._last_count = 0
        self.interrupted = None
        self.device.start_capture(self.capture)
        self.timer.start(200)
        self.active_changed.emit(True)

    def cancel(self) -> None:
        if self.capture is not None:
            self.device.stop_capture()
            self.capture = None
            self.timer.stop()
            self.active_changed.emit(False)

    def link_lost(self, reason: str) -> None:
        """The link stopped delivering: stop the running capture at once and say why. What
        was captured is kept aside (:attr:`interrupted`), not made into a posture."""
        capture = self.capture
        if capture is None:
            return
        self.cancel()
        count = capture.count
        if count:
            self.interrupted = (capture, self._context, reason)
        kept = (
            f"The {count} events captured so far are kept aside, not as a posture: keep "
            "them as a posture only if you are sure the array did not move."
            if count
            else "Nothing had been captured yet."
        )
        self.failed.emit(
            FieldCalError(
                f"The capture stopped: {reason}. {kept}",
                "Reconnect on the Receivers page, then capture this posture again.",
            )
        )

    def keep_interrupted(self) -> bool:
        """Solve the interrupted capture's events as a posture after all (the crew chose
        to); ``finished`` (or ``failed``) follows. False when there is none."""
        if self.interrupted is None:
            return False
        capture, (tx, array, options, _), _reason = self.interrupted
        self.interrupted = None
        self.runner.submit(
            lambda ctx, c=capture: self._solve(c, tx, array, options),
            description="solve interrupted posture",
            on_done=self.finished.emit,
            on_error=self.failed.emit,
        )
        return True

    def _poll(self) -> None:
        capture = self.capture
        if capture is None:
            return
        count = capture.count  # not len(events): that copies every event, ten times a second
        now = time.monotonic()
        if count > self._last_count:
            self._last_count = count
            self._last_growth = now
        timeout = self._context[3]
        if not self.device.connected:
            self.link_lost("the receiver is no longer connected")
            return
        if now - self._last_growth > timeout:
            self.cancel()
            self.failed.emit(
                TooFewObservationsError(
                    f"The receiver is connected, but no events came from this transmitter for "
                    f"{timeout:.0f} s; the capture stopped and nothing was kept.",
                    "Check that the transmitter is running and the array faces it, then "
                    "capture again.",
                )
            )
            return
        gates = capture.gates() if count else ()
        self.progressed.emit(capture.elapsed_s, capture.duration_s, gates)
        if capture.is_complete:
            self.timer.stop()
            self.device.stop_capture()
            self.capture = None
            self.active_changed.emit(False)
            tx, array, options, _ = self._context
            self.runner.submit(
                lambda ctx, c=capture: self._solve(c, tx, array, options),
                description="solve posture",
                on_done=self.finished.emit,
                on_error=self.failed.emit,
            )

    @staticmethod
    def _solve(capture: PostureCapture, tx, array, options) -> CapturedPosture:
        averaged = capture.result()
        gates = tuple(capture.gates())
        events = EventBlock(capture.events_view(), capture.tick_hz, source="capture")
        settings = capture_settings(averaged, **options)
        try:
            # The one solving path: every re-solve of the stored posture calls the same.
            result = resect_averaged(tx, array, averaged, settings)
            problem = None
        except FieldCalError as error:
            result, problem = None, error
        stamp = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        return CapturedPosture(events, averaged, result, problem, gates, stamp, settings)
