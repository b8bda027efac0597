"""Step 4 — Probe calibration: the tip rests in a nest; capture ≥ 4 postures; accept."""

from __future__ import annotations

import numpy as np
from PySide6.QtWidgets import (
    QGridLayout,
    QGroupBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QMessageBox,
    QPushButton,
    QTableWidget,
    QTableWidgetItem,
    QTabWidget,
    QVBoxLayout,
)

from app.capture_flow import CapturedPosture, PostureCaptureRunner
from app.pages.base import CapturePage
from app.widgets.capture_panel import CapturePanel
from app.widgets.plots import ARCSEC, ResidualBars
from app.widgets.status import StepState, set_status
from core.errors import FieldCalError
from core.station.advisor import advise_postures
from core.units import format_length

MIN_POSTURES = 4


class ProbePage(CapturePage):
    title = "Probe calibration"
    instruction = (
        "Put the probe tip in the calibration nest and keep it there. Capture at least four "
        "postures, turning and tilting the array between them, then accept the calibration."
    )

    def __init__(self, session, capture: PostureCaptureRunner, station, parent=None):
        super().__init__(capture, parent)
        self.session = session
        self.station = station  # callable → (transmitter channel or None, why not)
        self.advice_text = ""

        top = QHBoxLayout()
        self.body.addLayout(top, 3)
        left = QVBoxLayout()
        top.addLayout(left, 3)
        self.panel = CapturePanel()
        left.addWidget(self.panel)
        self.advice = QLabel()
        self.advice.setWordWrap(True)
        left.addWidget(self.advice)

        right = QVBoxLayout()
        top.addLayout(right, 4)
        result_box = QGroupBox("Calibration")
        grid = QGridLayout(result_box)
        self.offset_label = QLabel("—")
        self.offset_label.setObjectName("BigNumber")
        self.offset_label.setWordWrap(True)
        self.pivot_label = QLabel("—")
        self.fit_label = QLabel("—")
        self.fit_label.setWordWrap(True)
        self.verdict = QLabel()
        self.verdict.setWordWrap(True)
        grid.addWidget(QLabel("Probe tip in the array frame (x, y, z)"), 0, 0)
        grid.addWidget(self.offset_label, 1, 0, 1, 2)
        grid.addWidget(QLabel("Nest point in the transmitter frame"), 2, 0)
        grid.addWidget(self.pivot_label, 2, 1)
        grid.addWidget(self.fit_label, 3, 0, 1, 2)
        grid.addWidget(self.verdict, 4, 0, 1, 2)
        self.accept_button = QPushButton("Accept calibration")
        self.accept_button.setObjectName("Primary")
        grid.addWidget(self.accept_button, 5, 0, 1, 2)
        right.addWidget(result_box)
        self.table = QTableWidget(0, 6)
        self.table.setHorizontalHeaderLabels(
            ["Posture", "Receivers", "Fit (″ RMS)", "Tip miss (mm)", "Test", "Verdict"]
        )
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.ResizeToContents)
        self.table.verticalHeader().setVisible(False)
        self.table.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
        self.table.setSelectionBehavior(QTableWidget.SelectionBehavior.SelectRows)
        # The postures' table and the last posture's residuals share the space under the
        # result; a capture shows its residuals, picking a posture shows the table.
        self.views = QTabWidget()
        self.views.addTab(self.table, "Postures")
        self.residuals = ResidualBars("Last posture: angle residuals per receiver", "″")
        self.views.addTab(self.residuals, "Residuals of the last posture")
        right.addWidget(self.views, 1)
        # Beside the capture they undo: redo a posture (picked in the table) or start over.
        buttons = QHBoxLayout()
        self.remove_button = QPushButton("Redo selected posture")
        self.restart_button = QPushButton("Start over")
        self.restart_button.setObjectName("Danger")
        buttons.addWidget(self.remove_button)
        buttons.addWidget(self.restart_button)
        left.addLayout(buttons)
        left.addStretch(1)

        self._connect_capture()
        self.remove_button.clicked.connect(self._remove)
        self.restart_button.clicked.connect(self._restart)
        self.accept_button.clicked.connect(self.session.accept_calibration)

    # ------------------------------------------------------------------ capturing
    def _capture(self, duration: float) -> None:
        channel, why = self.station()
        tx, array = self.session.transmitter, self.session.array
        if channel is None or tx is None or array is None:
            self.panel.show_outcome("bad", why or "Enter the instruments first.")
            return
        if self.session.probe_calibration is not None:
            self.panel.show_outcome(
                "warn", "The probe is calibrated. Start over to calibrate it again."
            )
            return
        self._start_capture(tx, array, channel, duration)

    def _captured(self, captured: CapturedPosture) -> None:
        if not self._end_capture():
            return
        failed = [g.label for g in captured.gates if not g.passed]
        if captured.resection is None:
            self.panel.show_outcome(
                "bad", f"Posture kept but not solved: {captured.problem}. Redo it."
            )
        elif captured.failed_test:
            self.panel.show_outcome(
                "bad",
                captured.failure_text().replace("of the point", "of the calibration")
                + " Remove it (Remove posture) and capture again.",
            )
        elif failed:
            self.panel.show_outcome(
                "warn",
                "Posture captured, but these checks failed: "
                + ", ".join(failed)
                + ". Consider redoing it.",
            )
        else:
            self.panel.show_outcome("good", "Posture captured. Turn the array for the next one.")
        if captured.resection is not None:
            names = self.session.array.array.names
            self.views.setCurrentWidget(self.residuals)
            self.residuals.set_residuals(
                names, captured.resection.residuals / ARCSEC, captured.resection.gross_errors
            )
        self.session.add_calibration_posture(captured)

    def _remove(self) -> None:
        array = self.session.array
        rows = sorted({i.row() for i in self.table.selectedIndexes()})
        if array is None or not rows:
            self.views.setCurrentWidget(self.table)
            self.panel.show_outcome("warn", "Pick the posture to redo in the Postures table.")
            return
        posture = array.calibration_postures[rows[0]]
        self.session.remove_calibration_posture(posture.id)

    def _restart(self) -> None:
        answer = QMessageBox.question(
            self,
            "Start the probe calibration over?",
            "All calibration postures and the calibration itself are dropped "
            "(Undo brings them back).",
        )
        if answer == QMessageBox.StandardButton.Yes:
            self.session.restart_calibration()

    # ------------------------------------------------------------------ showing
    def refresh(self) -> None:
        array = self.session.array
        accepted = self.session.probe_calibration
        draft = self.session.calibration_draft
        calibration = accepted or draft
        postures = array.calibration_postures if array else ()
        # The calibration's rows are those of the postures it used, in order.
        used_index = {q.id: j for j, q in enumerate(self.session.calibration_postures_used())}
        self.table.setRowCount(len(postures))
        for r, posture in enumerate(postures):
            result = posture.resection
            used = int(result.used.sum()) if result is not None else 0
            fit = f"{result.rms_rad / ARCSEC:.2f}" if result is not None else "—"
            miss = test = verdict = "—"
            status = "idle"
            j = used_index.get(posture.id)
            if result is None:
                verdict, status = "✖ not solved — redo", "bad"
            elif posture.excluded:
                verdict, status = "✖ failed its test — left out; redo", "bad"
            elif calibration is not None and j is not None and j < calibration.posture_count:
                miss = f"{calibration.residual_norms[j]:.2f}"
                statistic = calibration.test_statistics[j]
                test = f"χ² {statistic:.1f} / {calibration.critical_values[j]:.1f}"
                if calibration.suspect == j:
                    verdict, status = "⚠ redo", "warn"
                else:
                    verdict, status = "✔ accept", "good"
            cells = (
                posture.label or f"{r + 1}",
                f"{used} of {len(array.array)}",
                fit,
                miss,
                test,
                verdict,
            )
            for c, text in enumerate(cells):
                item = QTableWidgetItem(text)
                if c == 5:
                    item.setToolTip(_VERDICT_TIPS.get(verdict[:1], "") if status != "good" else "")
                self.table.setItem(r, c, item)
        self._show_calibration(calibration, accepted is not None, len(used_index))
        self.remove_button.setEnabled(bool(postures) and accepted is None)
        self.restart_button.setEnabled(bool(postures) or accepted is not None)
        self.panel.set_instruction(self._instruction(len(used_index), accepted is not None))
        if accepted is not None:
            self.advice.setText("")
        if array is not None and not self._capturing and accepted is None:
            self._advise()

    def _instruction(self, count: int, accepted: bool) -> str:
        if accepted:
            return "✔ The probe is calibrated. Go on to Points."
        if count == 0:
            return (
                "Posture 1: put the probe tip in the nest, hold the array still, and press Capture."
            )
        more = max(0, MIN_POSTURES - count)
        head = f"Posture {count + 1}: keep the tip in the nest; turn or tilt the array."
        if more:
            return head + f" ({more} more needed.)"
        return head + " Or accept the calibration."

    def _advise(self) -> None:
        array, tx = self.session.array, self.session.transmitter
        results = [q.resection for q in self.session.calibration_postures_used()]
        if not results or tx is None:
            self.advice_text = ""
            self.advice.setText("")
            return

        def work(ctx):
            advice = advise_postures(tx.transmitter, array.array, results, target="probe")
            return advice.best.description if advice.best is not None else ""

        def done(text):
            self.advice_text = text
            self.advice.setText(f"Advice for the next posture: {text}" if text else "")

        self.session.runner.submit(
            work, description="posture advice", on_done=done, on_error=lambda e: None
        )

    def _show_calibration(self, calibration, accepted: bool, count: int) -> None:
        self.accept_button.setEnabled(
            calibration is not None and not accepted and not self.session.read_only
        )
        if calibration is None:
            self.offset_label.setText("—")
            self.pivot_label.setText("—")
            self.fit_label.setText(
                f"{count} of at least {MIN_POSTURES} postures captured."
                if count < MIN_POSTURES
                else ""
            )
            set_status(self.verdict, "idle", "No calibration yet.")
            return
        p, s = calibration.offset, calibration.offset_std
        self.offset_label.setText(
            "   ".join(
                # Non-breaking spaces: a narrow window wraps between axes, not inside one.
                f"{axis}\u00a0{format_length(v, 'mm', 2, with_unit=False)}\u00a0±\u00a0{e:.2f}"
                for axis, v, e in zip("xyz", p, s, strict=True)
            )
            + " mm"
        )
        q = calibration.pivot
        self.pivot_label.setText(", ".join(format_length(v, "m", 4) for v in q))
        self.fit_label.setText(
            f"Posture residuals: RMS {calibration.rms_mm:.2f} mm over {calibration.posture_count} "
            f"postures; fit test χ² = {calibration.chi2:.1f} on {calibration.dof} degrees of "
            f"freedom (p = {calibration.p_value:.2f}); rotation spread about the weakest axis "
            f"{calibration.rotation_spread_deg:.0f}°."
        )
        if accepted:
            set_status(
                self.verdict,
                "good",
                "Accepted. The array now has its probe at the origin (000 Table 2 frame).",
            )
        elif calibration.suspect is not None:
            set_status(
                self.verdict,
                "warn",
                f"Posture {calibration.suspect + 1} disagrees with the others: redo it.",
            )
        elif calibration.systematic or not calibration.consistent:
            set_status(
                self.verdict,
                "warn",
                "The postures disagree more than their uncertainties allow, and no single one "
                "explains it: check that the tip stayed in the nest.",
            )
        else:
            set_status(self.verdict, "good", "Good: the postures agree. Accept the calibration.")

    def step_state(self) -> StepState:
        array = self.session.array
        if self.session.transmitter is None or array is None:
            return StepState("blocked", "needs the instruments")
        if self.session.probe_calibration is not None:
            return StepState("done", "probe calibrated")
        n = len(self.session.calibration_postures_used())
        return StepState("todo", f"{n} of ≥ {MIN_POSTURES} usable postures captured")

    def show_error(self, error: FieldCalError) -> None:
        self.panel.show_outcome("bad", str(error))


_VERDICT_TIPS = {
    "⚠": "This posture disagrees with the others; redo it.",
    "✖": "This posture is not used: its resection failed (or failed its global test). "
    "Select it, press Remove posture and capture it again.",
}


def _norm(v) -> float:
    return float(np.linalg.norm(v))
