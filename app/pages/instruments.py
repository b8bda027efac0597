"""Step 2 — Instruments: the transmitter's internal parameters and the receiver array."""

from __future__ import annotations

from PySide6.QtCore import Signal
from PySide6.QtWidgets import QHBoxLayout, QLabel, QPushButton, QTabWidget

from app.pages.base import Page
from app.widgets.instrument_editors import ArrayEditor, TransmitterEditor
from app.widgets.status import StepState


class InstrumentsPage(Page):
    title = "Instruments"
    instruction = (
        "Enter the transmitter's internal parameters (from its factory file or its calibration "
        "sheet, in any of the three forms) and the receiver array's geometry. Both are checked "
        "as you type."
    )

    transmitter_changed = Signal(object)  # core.instruments.files.TransmitterFile
    array_changed = Signal(object)  # core.instruments.array.ReceiverArray
    resolve_requested = Signal()  # re-solve what old instrument versions gave

    def __init__(self, angle_unit: str = "deg", parent=None):
        super().__init__(parent)
        # Which version is current and what a change does, said on the page.
        versions = QHBoxLayout()
        self.versions_label = QLabel()
        self.versions_label.setWordWrap(True)
        versions.addWidget(self.versions_label, 1)
        self.resolve_button = QPushButton("Re-solve with the new instruments")
        self.resolve_button.setObjectName("Primary")
        self.resolve_button.setVisible(False)
        versions.addWidget(self.resolve_button)
        self.body.addLayout(versions)
        self.resolve_button.clicked.connect(self.resolve_requested.emit)
        self.lock_label = QLabel()
        self.lock_label.setWordWrap(True)
        self.lock_label.setVisible(False)
        self.body.addWidget(self.lock_label)
        self.tabs = QTabWidget()
        self.body.addWidget(self.tabs, 1)
        self.transmitter_editor = TransmitterEditor(angle_unit)
        self.array_editor = ArrayEditor()
        self.tabs.addTab(self.transmitter_editor, "")
        self.tabs.addTab(self.array_editor, "")
        self.transmitter_editor.transmitter_changed.connect(self.transmitter_changed.emit)
        self.array_editor.array_changed.connect(self.array_changed.emit)
        self.transmitter_changed.connect(lambda *_: self._retitle())
        self.array_changed.connect(lambda *_: self._retitle())
        self.array_editor.table.itemChanged.connect(lambda *_: self._retitle())
        self._retitle()

    def show_versions(self, text: str, outdated: str) -> None:
        """``text``: the instruments' versions and what a change does; ``outdated``: what
        old versions gave ("" when nothing)."""
        from app.widgets.status import set_status

        if outdated:
            set_status(self.versions_label, "warn", f"{text} Outdated: {outdated}.")
        else:
            set_status(self.versions_label, "idle", text)
        self.versions_label.setVisible(bool(text or outdated))
        self.resolve_button.setVisible(bool(outdated))

    def show_lock(self, text: str) -> None:
        from app.widgets.status import set_status

        if text:
            set_status(self.lock_label, "warn", text)
        self.lock_label.setVisible(bool(text))

    def _retitle(self) -> None:
        tx_ok = self.transmitter_editor.transmitter is not None
        array_ok = self.array_editor.array is not None
        self.tabs.setTabText(0, f"{'✔' if tx_ok else '○'} Transmitter")
        n = len(self.array_editor.array) if array_ok else 0
        self.tabs.setTabText(
            1, f"{'✔' if array_ok else '○'} Receiver array" + (f" ({n})" if n else "")
        )

    def step_state(self) -> StepState:
        has_tx = self.transmitter_editor.transmitter is not None
        has_array = self.array_editor.array is not None
        if has_tx and has_array:
            n = len(self.array_editor.array)
            return StepState("done", f"transmitter and {n}-receiver array set")
        missing = [w for w, ok in (("transmitter", has_tx), ("array", has_array)) if not ok]
        return StepState("todo", "enter the " + " and the ".join(missing))
