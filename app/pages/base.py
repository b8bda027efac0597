"""What every page of the guided workflow has: a title, an instruction line, a body."""

from __future__ import annotations

from PySide6.QtWidgets import QLabel, QScrollArea, QVBoxLayout, QWidget

from app.widgets.status import StepState


class Page(QWidget):
    """A page: big title, one line saying what to do now, then the page's own content.

    Subclasses fill ``self.body`` and override :meth:`step_state` so that the navigator can
    show whether the step is done, what is next, or what blocks it.
    """

    title = ""
    instruction = ""

    def __init__(self, parent=None, scroll: bool = False):
        super().__init__(parent)
        outer = QVBoxLayout(self)
        outer.setContentsMargins(16, 12, 16, 12)
        self.title_label = QLabel(self.title)
        self.title_label.setObjectName("PageTitle")
        self.hint_label = QLabel(self.instruction)
        self.hint_label.setObjectName("PageHint")
        self.hint_label.setWordWrap(True)
        outer.addWidget(self.title_label)
        outer.addWidget(self.hint_label)
        # Results of this step solved with a replaced instrument version (set by the main
        # window for every page, so that no page can show old numbers as current).
        self.outdated_label = QLabel()
        self.outdated_label.setObjectName("Instruction")
        self.outdated_label.setWordWrap(True)
        self.outdated_label.setVisible(False)
        outer.addWidget(self.outdated_label)
        self.body_widget = QWidget()
        self.body = QVBoxLayout(self.body_widget)
        self.body.setContentsMargins(0, 8, 0, 0)
        if scroll:
            area = QScrollArea()
            area.setWidgetResizable(True)
            area.setWidget(self.body_widget)
            outer.addWidget(area, 1)
        else:
            outer.addWidget(self.body_widget, 1)

    def set_instruction(self, text: str) -> None:
        self.hint_label.setText(text)

    def show_outdated(self, text: str) -> None:
        """``text``: what on this page is outdated, or "" when nothing is."""
        from app.widgets.status import set_status

        if text:
            set_status(self.outdated_label, "warn", text)
        self.outdated_label.setVisible(bool(text))

    def step_state(self) -> StepState:
        return StepState("todo", "")


class CapturePage(Page):
    """A page that captures postures through the shared capture runner and its panel
    (``self.panel``, a :class:`app.widgets.capture_panel.CapturePanel`, made by the
    subclass). The runner serves every such page; each acts only on the captures it
    started. Subclasses implement ``_capture(duration)`` and ``_captured(captured)``."""

    def __init__(self, capture, parent=None):
        super().__init__(parent)
        self.capture = capture
        self._capturing = False

    def _connect_capture(self) -> None:
        self.panel.capture_requested.connect(self._capture)
        self.panel.cancel_requested.connect(self._cancel)
        self.panel.keep_requested.connect(self._keep_interrupted)
        self.capture.progressed.connect(self._progress)
        self.capture.finished.connect(self._captured)
        self.capture.failed.connect(self._failed)

    def _start_capture(self, tx, array, channel, duration: float) -> None:
        self._capturing = True
        self.panel.set_capturing(True)
        self.capture.start(
            tx.transmitter, array.array, array.receiver_ids, channel, duration_s=duration
        )

    def _end_capture(self) -> bool:
        """Whether the capture that ended was this page's (and the panel is reset)."""
        if not self._capturing:
            return False
        self._capturing = False
        self.panel.set_capturing(False)
        return True

    def _cancel(self) -> None:
        self.capture.cancel()
        self._end_capture()
        self.panel.show_outcome("idle", "Capture cancelled; nothing was kept.")

    def _progress(self, elapsed, duration, gates) -> None:
        if self._capturing:
            self.panel.show_progress(elapsed, duration, gates)

    def _failed(self, error) -> None:
        if self._end_capture():
            self.panel.show_outcome("bad", str(error))
            self.panel.offer_keep(self.capture.interrupted is not None)

    def _keep_interrupted(self) -> None:
        """The crew chose to keep an interrupted capture's events as a posture."""
        self.panel.offer_keep(False)
        if self.capture.interrupted is None:
            return
        self._capturing = True
        self.panel.set_capturing(True)
        self.capture.keep_interrupted()
