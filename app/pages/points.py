"""Step 5 — Point measurement: name a point, capture postures, see it with its uncertainty."""

from __future__ import annotations

import numpy as np
from PySide6.QtWidgets import (
    QComboBox,
    QGroupBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QPushButton,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
)

from app.capture_flow import CapturedPosture, PostureCaptureRunner
from app.pages.base import CapturePage
from app.widgets.capture_panel import CapturePanel
from app.widgets.status import StepState, set_status
from core.station.advisor import advise_postures
from core.station.postures import PostureSet
from core.units import format_length, format_length_with_sigma

MIN_POINTS_FOR_DOCKING = 3


NAME_FIRST = "Name the point first (or choose one under Point)."


def _left_out_because(posture, included: bool) -> str:
    """The Table 4 row's last cell for a posture the estimate does not (yet) show."""
    if included:
        return "solving…"
    if posture.resection is None:
        return "not solved"
    if not posture.resection.global_test_passed:
        return "✖ failed its test, excluded"
    return "excluded"


class PointsPage(CapturePage):
    title = "Point measurement"
    instruction = (
        "Name the point, put the probe tip on it and capture. Capture two or more postures "
        "(turn the array between them): the table shows how well they agree."
    )

    def __init__(self, session, capture: PostureCaptureRunner, station, parent=None):
        super().__init__(capture, parent)
        self.session = session
        self.station = station
        self.selected_id: str | None = None
        # The point: pick one measured today or name a new one — one row, so that the
        # capture, the result and the Table 4 check share the rest of a laptop screen.
        chooser = QHBoxLayout()
        self.body.addLayout(chooser)
        chooser.addWidget(QLabel("Point"))
        self.points = QComboBox()
        self.points.setMinimumContentsLength(24)
        self.points.setPlaceholderText("no point yet")
        chooser.addWidget(self.points, 2)
        self.remove_point_button = QPushButton("Remove point")
        self.remove_point_button.setObjectName("Danger")
        chooser.addWidget(self.remove_point_button)
        chooser.addSpacing(24)
        self.name = QLineEdit()
        self.name.setPlaceholderText("new point name, e.g. CP101")
        chooser.addWidget(self.name, 1)
        self.add_button = QPushButton("New point")
        chooser.addWidget(self.add_button)
        self.name_message = QLabel()
        self.name_message.setObjectName("InlineError")
        self.name_message.setVisible(False)
        self.body.addWidget(self.name_message)

        row = QHBoxLayout()
        self.body.addLayout(row, 1)
        left = QVBoxLayout()
        row.addLayout(left, 4)
        self.panel = CapturePanel()
        left.addWidget(self.panel)
        self.advice = QLabel()
        self.advice.setWordWrap(True)
        left.addWidget(self.advice)
        left.addStretch(1)

        right = QVBoxLayout()
        row.addLayout(right, 5)  # the Table 4 check needs its nine columns
        estimate_box = QGroupBox("The point in the transmitter frame")
        estimate_layout = QVBoxLayout(estimate_box)
        self.estimate = QLabel("—")
        self.estimate.setObjectName("BigNumber")
        self.estimate.setWordWrap(True)
        self.consistency = QLabel()
        self.consistency.setWordWrap(True)
        estimate_layout.addWidget(self.estimate)
        estimate_layout.addWidget(self.consistency)
        right.addWidget(estimate_box)
        table_box = QGroupBox("Self-verification (000 Table 4): X, Y, Z in m; Δ in mm")
        self.table_box = table_box
        table_layout = QVBoxLayout(table_box)
        self.table = QTableWidget(0, 9)
        self.table.setHorizontalHeaderLabels(
            ["Posture", "X", "Y", "Z", "ΔX", "ΔY", "ΔZ", "ΔL", "Test"]
        )
        # Columns as wide as their numbers; a narrow window scrolls the table, not the page.
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.ResizeToContents)
        self.table.verticalHeader().setVisible(False)
        self.table.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
        self.table.setSelectionBehavior(QTableWidget.SelectionBehavior.SelectRows)
        table_layout.addWidget(self.table)
        posture_buttons = QHBoxLayout()
        self.exclude_button = QPushButton("Exclude / include")
        self.remove_posture_button = QPushButton("Remove posture")
        posture_buttons.addWidget(self.exclude_button)
        posture_buttons.addWidget(self.remove_posture_button)
        table_layout.addLayout(posture_buttons)
        right.addWidget(table_box, 1)

        self.add_button.clicked.connect(self._add_point)
        self.name.returnPressed.connect(self._add_point)
        self.points.currentIndexChanged.connect(self._select)
        self.remove_point_button.clicked.connect(self._remove_point)
        self.exclude_button.clicked.connect(self._toggle_excluded)
        self.remove_posture_button.clicked.connect(self._remove_posture)
        self._connect_capture()

    # ------------------------------------------------------------------ points
    def _add_point(self) -> None:
        name = self.name.text().strip()
        state = self.session.state
        if not name:
            self._name_error("Type a name for the point.")
            return
        if state and any(p.name == name for p in state.points.values()):
            self._name_error(f"There is already a point named {name}; choose it under Point.")
            return
        self.name_message.setVisible(False)
        self.name.clear()
        self.session.add_point(name, on_done=lambda point: self._select_id(point.id))

    def _name_error(self, text: str) -> None:
        self.name_message.setText("✖ " + text)
        self.name_message.setVisible(True)

    def _select_id(self, point_id: str) -> None:
        self.selected_id = point_id
        self.refresh()

    def _select(self, index: int) -> None:
        if index >= 0:
            self.selected_id = self.points.itemData(index)
            self._show_point()

    def _remove_point(self) -> None:
        if self.selected_id:
            self.session.remove_point(self.selected_id)
            self.selected_id = None

    def _selected_posture(self):
        point = self._point()
        rows = sorted({i.row() for i in self.table.selectedIndexes()})
        if point is None or not rows or rows[0] >= len(point.postures):
            return None, None  # nothing, or the Average / Combined rows
        return point, point.postures[rows[0]]

    def _toggle_excluded(self) -> None:
        point, posture = self._selected_posture()
        if posture is not None:
            self.session.set_posture_excluded(point.id, posture.id, not posture.excluded)

    def _remove_posture(self) -> None:
        point, posture = self._selected_posture()
        if posture is not None:
            self.session.remove_posture(point.id, posture.id)

    def _point(self):
        state = self.session.state
        return state.points.get(self.selected_id) if state and self.selected_id else None

    # ------------------------------------------------------------------ capturing
    def _capture(self, duration: float) -> None:
        channel, why = self.station()
        tx, array = self.session.transmitter, self.session.array
        point = self._point()
        if point is None:
            self.panel.show_outcome("warn", NAME_FIRST)
            return
        if channel is None or tx is None or array is None:
            self.panel.show_outcome("bad", why or "Enter the instruments first.")
            return
        self._capturing_point = point.id
        self._start_capture(tx, array, channel, duration)

    def _captured(self, captured: CapturedPosture) -> None:
        if not self._end_capture():
            return
        failed = [g.label for g in captured.gates if not g.passed]
        if captured.resection is None:
            self.panel.show_outcome("bad", f"Posture kept but not solved: {captured.problem}")
        elif captured.failed_test:
            self.panel.show_outcome("bad", captured.failure_text())
        elif failed:
            self.panel.show_outcome(
                "warn", "Captured, but these checks failed: " + ", ".join(failed) + "."
            )
        else:
            self.panel.show_outcome("good", "Posture captured.")
        # A posture that failed its global test is added excluded, in the same step (and
        # the same undo) as its capture; the crew can include it again.
        self.session.add_point_posture(self._capturing_point, captured)

    # ------------------------------------------------------------------ showing
    def refresh(self) -> None:
        state = self.session.state
        self.points.blockSignals(True)
        self.points.clear()
        current_row = -1
        for k, point in enumerate(state.points.values() if state else ()):
            estimate = point.estimate if isinstance(point.estimate, PostureSet) else None
            n = len(point.postures)
            if estimate is None:
                text, mark = f"{point.name} — {n} posture(s)", "○"
            else:
                sigma = float(np.sqrt(np.trace(estimate.covariance)))
                mark = "✔" if estimate.consistent else "⚠"
                text = f"{point.name} — {n} posture(s), ±{sigma:.2f} mm"
            self.points.addItem(f"{mark} {text}", point.id)
            if point.id == self.selected_id:
                current_row = k
        self.points.setCurrentIndex(current_row)
        self.points.blockSignals(False)
        self._show_point()

    def _show_point(self) -> None:
        point = self._point()
        units = self.session.units
        if point is not None and self.panel.outcome.text().endswith(NAME_FIRST):
            # The point exists now: the warning no longer holds.
            self.panel.show_outcome("idle", f"{point.name} chosen: put the tip on it, capture.")
        unit = "m" if units.length == "m" else "mm"
        # The units once, in the box's title: nine columns must fit beside the capture.
        self.table_box.setTitle(f"Self-verification (000 Table 4): X, Y, Z in {unit}; Δ in mm")
        self.panel.capture_button.setText(
            f"Capture posture of {point.name}  [Space]" if point else "Capture posture  [Space]"
        )
        if point is None:
            self.estimate.setText("—")
            self.consistency.setText("")
            self.table.setRowCount(0)
            self.panel.set_instruction("Type a point name and press New point.")
            self.advice.setText("")
            return
        estimate = point.estimate if isinstance(point.estimate, PostureSet) else None
        n = len(point.postures)
        self.panel.set_instruction(
            f"{point.name}: put the probe tip on the point and press Capture."
            if n == 0
            else f"{point.name}: turn the array (tip on the point) and capture posture {n + 1}."
        )
        if estimate is None:
            self.estimate.setText("—")
            self.consistency.setText("No solved posture yet.")
            self.table.setRowCount(0)
            self.advice.setText("")
            return
        digits = 1 if units.length == "mm" else 4
        axes = ("X", "Y", "Z")
        self.estimate.setText(
            "\n".join(
                f"{a} {format_length_with_sigma(v, s, units.length, digits)}"
                for a, v, s in zip(axes, estimate.point, estimate.std, strict=True)
            )
        )
        self._show_consistency(estimate, n)
        self._fill_verification_table(point, estimate, digits)
        self._advise(point, estimate)

    def _show_consistency(self, estimate: PostureSet, postures: int) -> None:
        """Whether the point's postures agree, with the test that says so."""
        if postures < 2:
            set_status(self.consistency, "warn", "One posture: capture another to check it.")
        elif estimate.consistent:
            set_status(
                self.consistency,
                "good",
                f"The postures agree (χ² = {estimate.chi2:.1f} on {estimate.dof}, "
                f"p = {estimate.p_value:.2f}).",
            )
        elif estimate.suspect is not None:
            set_status(
                self.consistency,
                "bad",
                f"Posture {estimate.suspect + 1} disagrees with the others — exclude or redo it.",
            )
        else:
            set_status(
                self.consistency,
                "bad",
                "The postures disagree; check that the tip stayed on the point.",
            )

    def _fill_verification_table(self, point, estimate: PostureSet, digits: int) -> None:
        """000 Table 4 for the point: a row per posture (why it is not in the estimate,
        when it is not), then the average and the combined estimate in bold."""
        units = self.session.units
        table = estimate.verification_table()
        included = [q for q in point.postures if q.resection is not None and not q.excluded]
        self.table_postures = list(point.postures)
        self.table.setRowCount(len(point.postures) + 2)

        def table_cells(label, row, test):
            """A Table 4 row: coordinates in the display unit, deviations in mm."""
            coordinates = (
                format_length(v, units.length, digits, with_unit=False)
                for v in (row.x, row.y, row.z)
            )
            deviations = (
                format_length(v, "mm", 2, with_unit=False) for v in (row.dx, row.dy, row.dz, row.dl)
            )
            return [label, *coordinates, *deviations, test]

        # The estimate may still be solving for a posture that just arrived.
        current = len(table.rows) == len(included)
        for r, posture in enumerate(point.postures):
            if posture in included and current:
                row = table.rows[included.index(posture)]
                cells = table_cells(posture.label, row, "⚠ off" if row.flagged else "✔")
            else:
                why = _left_out_because(posture, posture in included)
                cells = [posture.label, "", "", "", "", "", "", "", why]
            for c, text in enumerate(cells):
                self.table.setItem(r, c, QTableWidgetItem(text))
        for r, row in enumerate((table.average, table.combined), start=len(point.postures)):
            cells = table_cells(row.label, row, "")
            for c, text in enumerate(cells):
                item = QTableWidgetItem(text)
                font = item.font()
                font.setBold(True)
                item.setFont(font)
                self.table.setItem(r, c, item)

    def _advise(self, point, estimate) -> None:
        tx, array = self.session.transmitter, self.session.array
        results = [
            q.resection for q in point.postures if q.resection is not None and not q.excluded
        ]
        if tx is None or array is None or not results:
            return

        def work(ctx):
            return advise_postures(tx.transmitter, array.array, results, target="point").summary()

        self.session.runner.submit(
            work, description="posture advice", on_done=self.advice.setText, on_error=lambda e: None
        )

    def step_state(self) -> StepState:
        if self.session.probe_calibration is None:
            return StepState("blocked", "needs the probe calibration")
        state = self.session.state
        solved = [p for p in state.points.values() if isinstance(p.estimate, PostureSet)]
        if len(solved) >= MIN_POINTS_FOR_DOCKING:
            return StepState("done", f"{len(solved)} points measured")
        return StepState("todo", f"{len(solved)} of ≥ {MIN_POINTS_FOR_DOCKING} points measured")
