"""Running core work off the GUI thread.

* :class:`TaskRunner` — CPU work (solving, simulation, Monte Carlo) on a thread pool, with
  progress and cancellation. The function receives a :class:`TaskContext`.
* :class:`IOThread` — every HDF5 operation on ONE dedicated thread (h5py is not safe to use
  from several threads at once), in submission order.

Results and errors come back to the GUI thread through queued signals; the GUI never blocks
on a worker.
"""

from __future__ import annotations

import itertools
import logging
import queue
import threading
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from PySide6.QtCore import QObject, QRunnable, QThreadPool, Signal, Slot

log = logging.getLogger(__name__)


class Cancelled(Exception):
    """Raised inside a task when the user pressed Cancel."""


@dataclass
class TaskContext:
    """Handed to a task: report progress, check for cancellation."""

    _cancel: threading.Event = field(default_factory=threading.Event)
    _progress: Callable[[float, str], None] | None = None

    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    def check(self) -> None:
        """Raise :class:`Cancelled` if the user asked to stop; call it between steps."""
        if self._cancel.is_set():
            raise Cancelled()

    def progress(self, fraction: float, message: str = "") -> None:
        self.check()
        if self._progress is not None:
            self._progress(max(0.0, min(1.0, float(fraction))), message)


class TaskHandle(QObject):
    """Signals of one submitted task (emitted on the GUI thread)."""

    progressed = Signal(float, str)
    finished = Signal(object)
    failed = Signal(object)  # the exception
    cancelled = Signal()

    def __init__(self, description: str, context: TaskContext):
        super().__init__()
        self.description = description
        self.context = context
        self.done = False

    def cancel(self) -> None:
        self.context._cancel.set()


class _Runnable(QRunnable):
    def __init__(self, fn, handle: TaskHandle):
        super().__init__()
        self.fn = fn
        self.handle = handle
        self.setAutoDelete(True)

    def run(self) -> None:
        handle = self.handle
        try:
            result = self.fn(handle.context)
        except Cancelled:
            handle.cancelled.emit()
        except Exception as error:
            log.error("Task %r failed:\n%s", handle.description, traceback.format_exc())
            handle.failed.emit(error)
        else:
            handle.finished.emit(result)
        finally:
            handle.done = True


class TaskRunner(QObject):
    """Submit CPU-bound work; keeps handles alive until they finish."""

    def __init__(self, parent: QObject | None = None, max_threads: int | None = None):
        super().__init__(parent)
        self.pool = QThreadPool(self)
        if max_threads:
            self.pool.setMaxThreadCount(max_threads)
        self._live: set[TaskHandle] = set()

    def submit(
        self,
        fn: Callable[[TaskContext], Any],
        *,
        description: str = "",
        on_done: Callable[[Any], None] | None = None,
        on_error: Callable[[BaseException], None] | None = None,
        on_progress: Callable[[float, str], None] | None = None,
        on_cancel: Callable[[], None] | None = None,
    ) -> TaskHandle:
        context = TaskContext()
        handle = TaskHandle(description, context)
        context._progress = handle.progressed.emit
        for signal, slot in (
            (handle.finished, on_done),
            (handle.failed, on_error),
            (handle.progressed, on_progress),
            (handle.cancelled, on_cancel),
        ):
            if slot is not None:
                signal.connect(slot)
        for signal in (handle.finished, handle.failed, handle.cancelled):
            signal.connect(lambda *_, h=handle: self._live.discard(h))
        self._live.add(handle)
        self.pool.start(_Runnable(fn, handle))
        return handle

    def wait(self, msecs: int = -1) -> bool:
        return self.pool.waitForDone(msecs)

    def cancel_all(self) -> None:
        for handle in list(self._live):
            handle.cancel()


class _IOSignals(QObject):
    finished = Signal(int, object)
    failed = Signal(int, object)


class IOThread(QObject):
    """A single thread that runs file operations one after another, in order."""

    def __init__(self, parent: QObject | None = None):
        super().__init__(parent)
        self._queue: queue.Queue = queue.Queue()
        self._signals = _IOSignals()
        self._callbacks: dict[int, tuple] = {}
        self._ids = itertools.count()
        self._signals.finished.connect(self._on_finished)
        self._signals.failed.connect(self._on_failed)
        self.thread_ident: int | None = None
        self._thread = threading.Thread(target=self._loop, name="fieldcal-io", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        self.thread_ident = threading.get_ident()
        while True:
            item = self._queue.get()
            if item is None:
                return
            job_id, fn = item
            try:
                result = fn()
            except Exception as error:
                log.error("File operation failed:\n%s", traceback.format_exc())
                self._signals.failed.emit(job_id, error)
            else:
                self._signals.finished.emit(job_id, result)

    def submit(self, fn: Callable[[], Any], on_done=None, on_error=None) -> int:
        job_id = next(self._ids)
        self._callbacks[job_id] = (on_done, on_error)
        self._queue.put((job_id, fn))
        return job_id

    @Slot(int, object)
    def _on_finished(self, job_id: int, result) -> None:
        on_done, _ = self._callbacks.pop(job_id, (None, None))
        if on_done is not None:
            on_done(result)

    @Slot(int, object)
    def _on_failed(self, job_id: int, error) -> None:
        _, on_error = self._callbacks.pop(job_id, (None, None))
        if on_error is not None:
            on_error(error)

    @property
    def pending(self) -> int:
        return len(self._callbacks)

    def shutdown(self, wait_ms: int = 30000) -> None:
        """Finish queued operations (a save in flight must complete), then stop."""
        self._queue.put(None)
        self._thread.join(wait_ms / 1000.0)
