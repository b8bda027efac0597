"""One long operation at a time, on a worker: a progress bar, what it is doing, and Cancel.

The work is a function of ``report(fraction, message)``: core functions take it as their
``progress`` argument. ``report`` raises :class:`app.workers.Cancelled` once the user pressed
Cancel, which abandons the work inside core; the panel is idle again at once, and whatever
the worker still delivers for a cancelled or superseded task is dropped, so a late result
can never overwrite a newer one.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from PySide6.QtCore import Signal
from PySide6.QtWidgets import QHBoxLayout, QLabel, QProgressBar, QPushButton, QWidget

from app.widgets.status import set_status
from app.workers import TaskContext, TaskHandle, TaskRunner

# Progress signals are sent at most this often (the worker may report thousands of times).
_REPORT_INTERVAL_S = 0.05


def throttled(context: TaskContext) -> Callable[[float, str], None]:
    """``report(fraction, message)`` for core: checks for Cancel on every call, forwards to
    the GUI at most every 50 ms (and always the end)."""
    last = [0.0]

    def report(fraction: float, message: str = "") -> None:
        context.check()
        now = time.monotonic()
        if fraction >= 1.0 or now - last[0] >= _REPORT_INTERVAL_S:
            last[0] = now
            context.progress(fraction, message)

    return report


class TaskPanel(QWidget):
    """Progress bar, status line and Cancel button for the tasks of one window."""

    busy_changed = Signal(bool)

    def __init__(self, runner: TaskRunner | None = None, parent=None):
        super().__init__(parent)
        self.runner = runner or TaskRunner(self)
        layout = QHBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.bar = QProgressBar()
        self.bar.setRange(0, 1000)
        self.bar.setFormat("%p %")
        self.bar.setMinimumWidth(160)
        self.status = QLabel("")
        self.status.setWordWrap(True)
        self.cancel_button = QPushButton("Cancel (Esc)")
        self.cancel_button.setObjectName("Danger")
        self.cancel_button.clicked.connect(self.cancel)
        layout.addWidget(self.bar, 2)
        layout.addWidget(self.status, 3)
        layout.addWidget(self.cancel_button)
        self.handle: TaskHandle | None = None
        self._token: object | None = None
        self.description = ""
        self._idle("")

    @property
    def busy(self) -> bool:
        return self.handle is not None

    def start(
        self,
        work: Callable[[Callable[[float, str], None]], Any],
        description: str,
        on_done: Callable[[Any], None],
        on_error: Callable[[BaseException], None],
        *,
        reports_progress: bool = True,
    ) -> TaskHandle:
        """Run ``work(report)`` on the runner; a task already running is cancelled first.
        Without ``reports_progress`` the bar shows that something runs, not how far."""
        if self.handle is not None:
            self.cancel()
        self.description = description
        self.bar.setRange(0, 1000 if reports_progress else 0)
        self.bar.setValue(0)
        self.bar.setVisible(True)
        self.cancel_button.setVisible(True)
        self.cancel_button.setEnabled(True)
        set_status(self.status, "idle", f"{description}…")
        # The slots are connected before the work starts (a quick task could otherwise
        # finish before anyone listens); the token tells this task from a later one.
        token = object()
        self._token = token
        self.handle = self.runner.submit(
            lambda context: work(throttled(context)),
            description=description,
            on_done=lambda result: self._finished(token, result, on_done),
            on_error=lambda error: self._failed(token, error, on_error),
            on_progress=lambda f, m: self._progressed(token, f, m),
            on_cancel=lambda: self._cancelled(token),
        )
        self.busy_changed.emit(True)
        return self.handle

    def cancel(self) -> None:
        """Stop the running task (the worker stops at its next report) and drop its result."""
        handle = self.handle
        if handle is None:
            return
        handle.cancel()
        self.handle = None
        self._token = None
        self._idle(f"{self.description}: cancelled.", "warn")
        self.busy_changed.emit(False)

    def _progressed(self, token, fraction: float, message: str) -> None:
        if token is not self._token:
            return
        if self.bar.maximum() > 0:
            self.bar.setValue(round(fraction * 1000))
        set_status(self.status, "idle", f"{self.description}: {message}" if message else "")

    def _finished(self, token, result, on_done) -> None:
        if token is not self._token:
            return
        self.handle = self._token = None
        self._idle(f"{self.description}: done.", "good")
        self.busy_changed.emit(False)
        on_done(result)

    def _failed(self, token, error: BaseException, on_error) -> None:
        if token is not self._token:
            return
        self.handle = self._token = None
        self._idle(f"{self.description}: stopped.", "bad")
        self.busy_changed.emit(False)
        on_error(error)

    def _cancelled(self, token) -> None:
        if token is self._token:  # cancelled from elsewhere (runner.cancel_all)
            self.handle = self._token = None
            self._idle(f"{self.description}: cancelled.", "warn")
            self.busy_changed.emit(False)

    def _idle(self, text: str, status: str = "idle") -> None:
        self.bar.setRange(0, 1000)
        self.bar.setValue(0)
        self.bar.setVisible(False)
        self.cancel_button.setVisible(False)
        if text:
            set_status(self.status, status, text)
        else:
            self.status.setText("")
