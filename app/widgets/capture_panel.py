"""The capture controls shared by probe calibration and point measurement.

A big instruction for the crew, a Capture button (Space or F5), a countdown bar, the live
quality gates, and a line saying what happened last.
"""

from __future__ import annotations

from PySide6.QtCore import Signal
from PySide6.QtWidgets import (
    QDoubleSpinBox,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QProgressBar,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

from app.widgets.status import Gate, QualityGatesPanel, set_status


def gates_for_people(gates) -> list[Gate]:
    """core.capture.gates.QualityGate → the panel's rows."""
    return [
        Gate(g.label, g.value_text, g.threshold_text, "good" if g.passed else "bad", g.message)
        for g in gates
    ]


class CapturePanel(QWidget):
    """Space and F5 are the main window's (they work from anywhere on the page and call
    :meth:`press_capture`), so that no focused button or field swallows them."""

    capture_requested = Signal(float)  # duration in seconds
    cancel_requested = Signal()
    keep_requested = Signal()  # keep an interrupted capture's events as a posture

    def __init__(self, parent=None):
        super().__init__(parent)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.instruction = QLabel()
        self.instruction.setObjectName("Instruction")
        self.instruction.setWordWrap(True)
        layout.addWidget(self.instruction)
        row = QHBoxLayout()
        self.capture_button = QPushButton("Capture posture  [Space]")
        self.capture_button.setObjectName("Primary")
        self.capture_button.setMinimumHeight(56)
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setEnabled(False)
        row.addWidget(self.capture_button, 2)
        row.addWidget(self.cancel_button, 1)
        layout.addLayout(row)
        row = QHBoxLayout()
        row.addWidget(QLabel("Hold for"))
        self.duration = QDoubleSpinBox()
        self.duration.setRange(0.5, 30.0)
        self.duration.setSingleStep(0.5)
        self.duration.setValue(2.0)
        self.duration.setSuffix(" s")
        self.duration.setToolTip("003 §6: average at least 1–2 s for the angles to settle.")
        row.addWidget(self.duration)
        row.addStretch(1)
        layout.addLayout(row)
        # The countdown on a row of its own: its words ("Hold still — 1.2 s to go") must
        # never be cut off, whatever the page's width.
        self.progress = QProgressBar()
        self.progress.setRange(0, 1000)
        self.progress.setFormat("ready")
        self.progress.setValue(0)
        self.progress.setMinimumHeight(30)
        layout.addWidget(self.progress)
        gates_box = QGroupBox("Live checks")
        gates_layout = QVBoxLayout(gates_box)
        self.gates = QualityGatesPanel()
        gates_layout.addWidget(self.gates)
        layout.addWidget(gates_box)
        self.outcome = QLabel()
        self.outcome.setWordWrap(True)
        layout.addWidget(self.outcome)
        # Why capturing is not possible now, on the page (gloves cannot hover a tooltip).
        self.why_not = QLabel()
        self.why_not.setWordWrap(True)
        self.why_not.setVisible(False)
        layout.addWidget(self.why_not)
        self.keep_button = QPushButton("Keep the interrupted capture as a posture")
        self.keep_button.setVisible(False)
        layout.addWidget(self.keep_button)
        self.capture_button.clicked.connect(
            lambda: self.capture_requested.emit(self.duration.value())
        )
        self.cancel_button.clicked.connect(self.cancel_requested.emit)
        self.keep_button.clicked.connect(self.keep_requested.emit)

    def press_capture(self) -> bool:
        """Space or F5: capture, as the button would (False when it cannot now)."""
        if self.capture_button.isEnabled() and self.capture_button.isVisible():
            self.capture_button.click()
            return True
        return False

    def set_instruction(self, text: str) -> None:
        self.instruction.setText(text)

    def offer_keep(self, offer: bool) -> None:
        self.keep_button.setVisible(offer)

    def set_capturing(self, capturing: bool) -> None:
        self.capture_button.setEnabled(not capturing)
        self.cancel_button.setEnabled(capturing)
        if capturing:
            self.keep_button.setVisible(False)
        if capturing:
            self.progress.setValue(0)
            # The last posture's outcome would read as this one's.
            set_status(
                self.outcome, "idle", "Capturing — keep the array still until the bar is full."
            )
            self.progress.setFormat("waiting for data…")

    def set_ready(self, ready: bool, why: str = "") -> None:
        self.capture_button.setEnabled(ready)
        self.capture_button.setToolTip(why)
        # Said on the page, and cleared the moment it no longer holds.
        if not ready and why:
            set_status(self.why_not, "warn", why)
        self.why_not.setVisible(not ready and bool(why))

    def show_progress(self, elapsed: float, duration: float, gates) -> None:
        fraction = 0.0 if duration <= 0 else min(1.0, elapsed / duration)
        self.progress.setValue(int(fraction * 1000))
        remaining = max(0.0, duration - elapsed)
        self.progress.setFormat(
            f"Hold still — {remaining:.1f} s to go" if fraction < 1 else "solving…"
        )
        self.gates.set_gates(gates_for_people(gates))

    def show_outcome(self, status: str, text: str) -> None:
        self.progress.setFormat("ready")
        self.progress.setValue(0)
        set_status(self.outcome, status, text)
