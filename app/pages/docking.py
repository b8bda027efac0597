"""Step 6 — Total-station docking: import control points, match, choose roles, compute."""

from __future__ import annotations

import re

import numpy as np
from PySide6.QtWidgets import (
    QButtonGroup,
    QCheckBox,
    QComboBox,
    QDoubleSpinBox,
    QFileDialog,
    QGridLayout,
    QGroupBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QPushButton,
    QRadioButton,
    QTableWidget,
    QTableWidgetItem,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from app.pages.base import Page
from app.widgets.plots import PlanView
from app.widgets.status import StepState, set_status
from core.docking import identities
from core.docking.checks import DEFAULT_CHECK_K, CheckTolerance, judge_docking
from core.docking.control_points import match
from core.docking.estimate import ARCSEC
from core.units import format_angle, format_length

#: At most this many ID proposals get a button of their own.
PROPOSAL_BUTTONS = 3

ROLES = ("docking", "check", "off")
PARAMETER_LABELS = ("tX", "tY", "tZ", "rX", "rY", "rZ", "scale")


#: The σ per axis of a control point whose file states none: a total station's typical
#: 1 mm at tens of metres (the demo's control points carry that error).
DEFAULT_CONTROL_SIGMA_MM = 1.0


class DockingPage(Page):
    title = "Total-station docking"
    instruction = (
        "Import the total station's coordinates of the control points, choose which points "
        "dock the transmitter and which only check it, and compute the transform."
    )

    def __init__(self, session, parent=None):
        super().__init__(parent)
        self.session = session
        self.role_boxes: dict[str, QComboBox] = {}
        top = QHBoxLayout()
        self.import_button = QPushButton("Import control points…")
        self.import_summary = QLabel("No control points yet (CSV, TXT or Leica GSI).")
        self.import_summary.setWordWrap(True)
        top.addWidget(self.import_button)
        top.addWidget(self.import_summary, 1)
        self.body.addLayout(top)

        self.tabs = QTabWidget()
        self.body.addWidget(self.tabs, 1)

        self.tabs.addTab(self._matching_tab(), "1. Points and roles")
        self.tabs.addTab(self._result_tab(), "2. Transform and residuals")

        self.import_button.clicked.connect(self._import)
        self.compute_button.clicked.connect(self._compute)
        self.accept_button.clicked.connect(self._accept)
        self.current_docking_id: str | None = None

    def _matching_tab(self) -> QWidget:
        """Tab 1: the points of both sets, their roles, and the options."""
        # --- matching and roles
        match_tab = QWidget()
        match_layout = QHBoxLayout(match_tab)
        left = QVBoxLayout()
        match_layout.addLayout(left, 3)
        self.match_table = QTableWidget(0, 5)
        self.match_table.setHorizontalHeaderLabels(
            ["Point", "Measured", "Total station: N, E, Z (m) · line", "Use as", "Note"]
        )
        self.match_table.horizontalHeader().setSectionResizeMode(
            QHeaderView.ResizeMode.ResizeToContents
        )
        self.match_table.horizontalHeader().setStretchLastSection(True)
        self.match_table.verticalHeader().setVisible(False)
        left.addWidget(self.match_table, 1)
        self.issues = QLabel()
        self.issues.setObjectName("InlineWarning")
        self.issues.setWordWrap(True)
        left.addWidget(self.issues)
        match_layout.addWidget(self._options_box(), 1)
        return match_tab

    def _options_box(self) -> QGroupBox:
        """The docking's options: scale, robust estimate, check tolerance, control-point σ."""
        options = QGroupBox("Options")
        grid = QGridLayout(options)
        self.free_scale = QRadioButton("Free scale (7 parameters)")
        self.fixed_scale = QRadioButton("Scale fixed to 1 (6 parameters, rigid)")
        self.free_scale.setChecked(True)
        self.robust = QCheckBox("Robust (IGG weights) — for a suspected blunder")
        self.robust.setText("Robust, for a suspected blunder\n(consensus start, IGG weights)")
        grid.addWidget(self.free_scale, 0, 0)
        grid.addWidget(self.fixed_scale, 1, 0)
        grid.addWidget(self.robust, 2, 0)
        # Check tolerance: a project setting, stored with each docking (DockingSettings).
        self.check_predicted = QRadioButton(
            f"Check tolerance: predicted, {DEFAULT_CHECK_K:g} σ"
        )
        self.check_predicted.setToolTip(
            "A check point passes when its discrepancy lies inside the 99.73 % ellipsoid (the "
            "coverage of 3 σ) of its predicted spread; the tolerance shown is that "
            "ellipsoid's radius in the discrepancy's direction."
        )
        self.check_fixed = QRadioButton("Check tolerance, fixed (mm):")
        self.check_predicted.setChecked(True)
        # Radio buttons in one box are exclusive across the box unless grouped: the scale
        # choice and the tolerance choice are two separate questions.
        self.scale_group = QButtonGroup(self)
        self.scale_group.addButton(self.free_scale)
        self.scale_group.addButton(self.fixed_scale)
        self.check_group = QButtonGroup(self)
        self.check_group.addButton(self.check_predicted)
        self.check_group.addButton(self.check_fixed)
        self.free_scale.setChecked(True)
        self.check_fixed_mm = QDoubleSpinBox()
        self.check_fixed_mm.setRange(0.1, 10000.0)
        self.check_fixed_mm.setDecimals(1)
        self.check_fixed_mm.setValue(10.0)
        self.check_fixed_mm.setSuffix(" mm")
        grid.addWidget(self.check_predicted, 3, 0)
        grid.addWidget(self.check_fixed, 4, 0)
        grid.addWidget(self.check_fixed_mm, 5, 0)
        # A total station is never exact: without its σ the docking would blame the whole of
        # its error on the transmitter's points (and fail its global test on a real day).
        self.control_sigma_label = QLabel("Control points σ (total station), per axis:")
        self.control_sigma_label.setWordWrap(True)
        self.control_sigma_mm = QDoubleSpinBox()
        self.control_sigma_mm.setRange(0.0, 1000.0)
        self.control_sigma_mm.setDecimals(2)
        self.control_sigma_mm.setSingleStep(0.1)
        self.control_sigma_mm.setValue(DEFAULT_CONTROL_SIGMA_MM)
        self.control_sigma_mm.setSuffix(" mm")
        self.control_sigma_mm.setToolTip(
            "The total station's standard deviation of each coordinate, used for control "
            "points whose file states none. Stored with the docking."
        )
        grid.addWidget(self.control_sigma_label, 6, 0)
        grid.addWidget(self.control_sigma_mm, 7, 0)
        self.compute_button = QPushButton("Compute transform")
        self.compute_button.setObjectName("Primary")
        grid.addWidget(self.compute_button, 8, 0)
        grid.setRowStretch(9, 1)
        # The options in one column: the table of points beside them gets the width.
        options.setMaximumWidth(380)
        return options

    def _result_tab(self) -> QWidget:
        """Tab 2: the verdict, ID proposals, parameters, residuals and the plan view."""
        # --- results
        result_tab = QWidget()
        result_layout = QHBoxLayout(result_tab)
        tables = QVBoxLayout()
        result_layout.addLayout(tables, 3)
        self.verdict = QLabel()
        self.verdict.setWordWrap(True)
        tables.addWidget(self.verdict)
        # Wrong IDs the distances between points reveal, each with a one-click fix.
        self.proposal_text = QLabel()
        self.proposal_text.setObjectName("InlineWarning")
        self.proposal_text.setWordWrap(True)
        tables.addWidget(self.proposal_text)
        proposal_row = QHBoxLayout()
        self.proposal_buttons: list[QPushButton] = []
        for k in range(PROPOSAL_BUTTONS):
            button = QPushButton()
            button.setVisible(False)
            button.clicked.connect(lambda _=False, k=k: self._apply_proposal(k))
            proposal_row.addWidget(button)
            self.proposal_buttons.append(button)
        proposal_row.addStretch(1)
        tables.addLayout(proposal_row)
        self.proposals: tuple = ()
        self.parameters = QTableWidget(7, 3)
        self.parameters.setHorizontalHeaderLabels(["Parameter", "Value", "Std. dev."])
        self.parameters.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.Stretch)
        self.parameters.verticalHeader().setVisible(False)
        self.parameters.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
        self.parameters.setMaximumHeight(260)
        tables.addWidget(self.parameters)
        self.residual_table = QTableWidget(0, 7)
        self.residual_table.setHorizontalHeaderLabels(
            ["Point", "Use", "DX (mm)", "DY (mm)", "DZ (mm)", "ΔL (mm)", "Test"]
        )
        header = self.residual_table.horizontalHeader()
        header.setSectionResizeMode(QHeaderView.ResizeMode.Stretch)
        # The test column says PASS/FAIL and why: it takes the width its text needs.
        header.setSectionResizeMode(6, QHeaderView.ResizeMode.ResizeToContents)
        self.residual_table.setWordWrap(False)
        self.residual_table.verticalHeader().setVisible(False)
        self.residual_table.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
        tables.addWidget(self.residual_table, 1)
        # Accepting a failing transform takes a reason, typed on the page (no modal box:
        # a crew with gloves, and a confirmation that stays visible until it is given).
        self.acceptance_prompt = QLabel(
            "This transform FAILED its checks. To accept it anyway, type the reason (it is "
            "stored in the project log and shown in the report):"
        )
        self.acceptance_prompt.setObjectName("InlineWarning")
        self.acceptance_prompt.setWordWrap(True)
        self.acceptance_reason = QLineEdit()
        self.acceptance_reason.setPlaceholderText("Reason for accepting despite FAIL")
        self.acceptance_reason.textChanged.connect(lambda _text: self._update_accept_button())
        tables.addWidget(self.acceptance_prompt)
        tables.addWidget(self.acceptance_reason)
        self.acceptance_prompt.setVisible(False)
        self.acceptance_reason.setVisible(False)
        self.accept_button = QPushButton("Accept this transform")
        self.accept_button.setObjectName("Primary")
        tables.addWidget(self.accept_button)
        self._needs_reason = False
        self._acceptable = False
        self.plan = PlanView("Residuals in plan")
        result_layout.addWidget(self.plan, 2)
        return result_tab

    # ------------------------------------------------------------------ actions
    def _import(self) -> None:
        path, _ = QFileDialog.getOpenFileName(
            self, "Import control points", "", "Total station (*.csv *.txt *.gsi);;All files (*)"
        )
        if path:
            self.session.import_control_points(path)

    def roles(self) -> dict[str, str]:
        return {point_id: box.currentText() for point_id, box in self.role_boxes.items()}

    def _compute(self) -> None:
        scale = bool(self.free_scale.isChecked())
        self.session.dock(
            self.roles(),
            scale=scale,
            robust=self.robust.isChecked(),
            on_done=self._docked,
            control_sigma_mm=float(self.control_sigma_mm.value()),
        )

    def check_tolerance(self) -> CheckTolerance:
        """The check tolerance chosen on the page."""
        if self.check_fixed.isChecked():
            return CheckTolerance("fixed", fixed_mm=float(self.check_fixed_mm.value()))
        return CheckTolerance("predicted", DEFAULT_CHECK_K)

    def _docked(self, record) -> None:
        self.current_docking_id = record.id
        tolerance = self.check_tolerance()
        if record.settings.tolerance() != tolerance and not self.session.read_only:
            self.session.set_check_tolerance(record.id, tolerance)
        self.refresh()
        self.tabs.setCurrentIndex(1)

    def _record(self):
        state = self.session.state
        if state is None or self.current_docking_id not in state.dockings:
            return None
        return state.dockings[self.current_docking_id]

    def _accept(self) -> None:
        record = self._record()
        if record is None or record.estimate is None:
            return
        verdict = judge_docking(record.estimate, record.settings.tolerance())
        if verdict.passed:
            self.session.accept_docking(record.id)
            return
        reason = self.ask_acceptance_reason(verdict.headline())
        if not reason:
            self.acceptance_reason.setFocus()
            return  # no confirmation, no acceptance
        self.acceptance_reason.clear()
        self.session.accept_failing_docking(record.id, reason, verdict.headline())

    def ask_acceptance_reason(self, verdict_text: str) -> str | None:
        """The reason typed for accepting a failing docking; None when there is none."""
        return self.acceptance_reason.text().strip() or None

    def _update_accept_button(self) -> None:
        reason_given = bool(self.acceptance_reason.text().strip())
        self.accept_button.setEnabled(self._acceptable and (not self._needs_reason or reason_given))
        self.accept_button.setText(
            "Accept despite FAIL (reason given above)"
            if self._needs_reason
            else "Accept this transform"
        )

    def _apply_proposal(self, k: int) -> None:
        if k >= len(self.proposals) or self.session.read_only:
            return
        proposal = self.proposals[k]
        state = self.session.state
        by_name = {pt.name: pt.id for pt in state.points.values()}
        renames = [(by_name[old], new) for old, new in proposal.renames if old in by_name]
        if not renames:
            return

        self.session.rename_points(
            renames, proposal.message, "apply ID proposal", on_done=lambda _: self._compute()
        )

    # ------------------------------------------------------------------ showing
    def refresh(self) -> None:
        control = self.session.control_points
        measured = self.session.measured_points()
        if control is not None:
            report = control.points.report
            text = report.summary() if report is not None else f"{len(control.points)} points"
            self.import_summary.setText(f"{control.source_file}: {text}")
            problems = [f"{i.severity}, {i}" for i in (report.issues if report else ())]
            self.issues.setText("\n".join(problems[:8]) + ("\n…" if len(problems) > 8 else ""))
            self.issues.setVisible(bool(problems))
        stated = control is not None and control.points.covariance is not None
        self.control_sigma_mm.setEnabled(not stated)
        self.control_sigma_label.setText(
            "Control points σ: as stated in their file."
            if stated
            else "Control points σ (total station), per axis:"
        )
        self._fill_matches(control, measured)
        state = self.session.state
        dockings = list(state.dockings.values()) if state else []
        record = None
        if self.current_docking_id and state and self.current_docking_id in state.dockings:
            record = state.dockings[self.current_docking_id]
        elif dockings:
            record = dockings[-1]
            self.current_docking_id = record.id
        self._show_result(record)

    def _fill_matches(self, control, measured) -> None:
        previous = self.roles()
        measured_ids = set(measured.ids) if measured is not None else set()
        control_ids = set(control.points.ids) if control is not None else set()
        if control is not None and measured is not None:
            m = match(measured, control.points)
            common = list(m.ids)
        else:
            common = []
        rest = (measured_ids | control_ids) - set(common)
        rows = common + sorted(rest, key=_natural_key)  # 2 before 11, as a crew reads them
        self.match_table.setRowCount(len(rows))
        self.role_boxes = {}
        for r, point_id in enumerate(rows):
            in_measured = point_id in measured_ids
            self.match_table.setItem(r, 0, QTableWidgetItem(point_id))
            self.match_table.setItem(
                r, 1, QTableWidgetItem("✔" if in_measured or point_id in common else "—")
            )
            self.match_table.setItem(r, 2, QTableWidgetItem(_file_entry(control, point_id)))
            if point_id in common:
                box = QComboBox()
                box.addItems(ROLES)
                box.setCurrentText(previous.get(point_id, "docking"))
                self.match_table.setCellWidget(r, 3, box)
                self.role_boxes[point_id] = box
                note = ""
            else:
                self.match_table.setItem(r, 3, QTableWidgetItem("—"))
                note = "measured only" if in_measured else "in the file only"
            self.match_table.setItem(r, 4, QTableWidgetItem(note))
        self.compute_button.setEnabled(len(self.role_boxes) >= 3 and not self.session.read_only)
        if len(self.role_boxes) < 3:
            self.compute_button.setToolTip(
                "At least three points must be both measured and in the file."
            )

    def _show_result(self, record) -> None:
        accepted = self.session.accepted_docking
        self._acceptable = (
            record is not None
            and (accepted is None or accepted.id != record.id)
            and not self.session.read_only
        )
        failing = (
            record is not None
            and record.estimate is not None
            and not judge_docking(record.estimate, record.settings.tolerance()).passed
        )
        self._needs_reason = bool(failing)
        self.acceptance_prompt.setVisible(self._needs_reason and self._acceptable)
        self.acceptance_reason.setVisible(self._needs_reason and self._acceptable)
        self._update_accept_button()
        if record is None or record.estimate is None:
            self.proposals = ()
            self.proposal_text.setVisible(False)
            for button in self.proposal_buttons:
                button.setVisible(False)
            set_status(self.verdict, "idle", "No transform computed yet.")
            self.parameters.clearContents()
            self.residual_table.setRowCount(0)
            self.plan.plot.clear()
            return
        est = record.estimate
        verdict = judge_docking(est, record.settings.tolerance())
        self._show_parameters(est)
        self._show_points(est, verdict.checks)
        self._show_verdict(record, verdict, accepted)
        self._show_proposals()
        # Plan view: site E (x) and N (y) in m; residuals in mm.
        table = est.points
        target = table.target
        self.plan.set_vectors(
            table.ids,
            target[:, 0] / 1000,
            target[:, 1] / 1000,
            table.residuals[:, 0],
            table.residuals[:, 1],
            table.use,
            flagged=[i == est.suspect or i in (est.suspects or ()) for i in table.ids],
        )

    def _show_parameters(self, est) -> None:
        params = est.parameters("position_vector")
        values, stds = params.values, params.std
        rows = []
        for k in range(3):
            rows.append(
                (
                    PARAMETER_LABELS[k],
                    format_length(values[k], "m", 4),
                    format_length(stds[k], "mm", 2),
                )
            )
        # Angles in the project's unit, as on every page and in Review; their σ in ″, the
        # unit a rotation's uncertainty is read in whatever the angle unit.
        unit = self.session.units.angle
        decimals = {"deg": 6, "gon": 6, "arcsec": 2, "rad": 8}.get(unit, 6)
        for k in range(3, 6):
            rows.append(
                (
                    f"{PARAMETER_LABELS[k]} (position vector)",
                    format_angle(values[k], unit, decimals),
                    f"{stds[k] / ARCSEC:.2f}″",
                )
            )
        rows.append(("scale", f"{est.scale:.8f}  ({values[6]:+.1f} ppm)", f"{stds[6]:.1f} ppm"))
        for r, (name, value, std) in enumerate(rows):
            for c, text in enumerate((name, value, std)):
                self.parameters.setItem(r, c, QTableWidgetItem(text))

    def _show_points(self, est, checks) -> None:
        """Residuals per point; the test column says PASS/FAIL for check points."""
        table = est.points
        w = table.w_max
        check_verdicts = dict(zip(checks.ids, checks.point_verdicts(), strict=True))
        suspects = set(getattr(est, "suspects", ()) or ())
        self.residual_table.setRowCount(len(table))
        for r, point_id in enumerate(table.ids):
            d = table.residuals[r]
            test = "—" if not np.isfinite(w[r]) else f"|w| {w[r]:.1f}"
            if point_id in check_verdicts:
                k = checks.ids.index(point_id)
                test = f"{check_verdicts[point_id]} (ΔL ≤ {checks.tolerance_mm[k]:.1f} mm), {test}"
            elif table.use[r] == "docking" and table.weights[r] == 0:
                test = f"rejected, {test}"
            if est.suspect == point_id:
                test = f"⚠ suspect, {test}"
            elif point_id in suspects:
                test = f"⚠ one of {len(suspects)} tied, {test}"
            cells = (
                point_id,
                table.use[r],
                *(format_length(v, "mm", 2, with_unit=False) for v in d),
                format_length(np.linalg.norm(d), "mm", 2, with_unit=False),
                test,
            )
            for c, text in enumerate(cells):
                self.residual_table.setItem(r, c, QTableWidgetItem(text))

    def _show_verdict(self, record, verdict, accepted) -> None:
        """The headline: the verdict in red on FAIL, and what to do."""
        est = record.estimate
        stats = (
            f"σ̂0² = {est.variance_factor:.2f} on {est.redundancy} degrees of freedom "
            f"(global test p = {est.global_test_p:.2g})."
        )
        suspects = tuple(getattr(est, "suspects", ()) or ())
        if len(suspects) > 1:
            advice = (
                f"Points {' or '.join(suspects)} fail the w-test alike: the data cannot tell "
                "which is wrong. Check all of them in the field; do not switch one off."
            )
        else:
            advice = ""
        message = f"{verdict.headline()} {advice} {stats}".replace("  ", " ")
        if len(est.check):
            rms = est.check.rms
            worst = np.max(np.abs(est.check.lengths))
            message += f" Check points: RMS ΔL {rms[3]:.2f} mm, max {worst:.2f} mm."
        if accepted is not None and accepted.id == record.id:
            message = "Accepted. " + message
            if record.acceptance_note:
                message += f" Accepted despite FAIL: {record.acceptance_note}"
        set_status(self.verdict, "good" if verdict.passed else "bad", message)

    def _show_proposals(self) -> None:
        """Wrong IDs the distances reveal (core.docking.identities), with fix buttons."""
        control = self.session.control_points
        measured = self.session.measured_points()
        found = ()
        if control is not None and measured is not None:
            off = tuple(i for i, use in self.roles().items() if use == "off")
            found = identities.propose(measured, control.points, exclude=off).proposals
        self.proposals = tuple(p for p in found if p.renames)
        self.proposal_text.setText("\n".join(p.message for p in found))
        self.proposal_text.setVisible(bool(found))
        for k, button in enumerate(self.proposal_buttons):
            if k < len(self.proposals):
                renames = ", ".join(f"{a} → {b}" for a, b in self.proposals[k].renames)
                button.setText(f"Rename {renames} and compute again")
                button.setEnabled(not self.session.read_only)
            button.setVisible(k < len(self.proposals))

    def step_state(self) -> StepState:
        measured = self.session.measured_points()
        if measured is None or len(measured) < 3:
            return StepState("blocked", "needs ≥ 3 measured points")
        if self.session.control_points is None:
            return StepState("todo", "import the control points")
        if self.session.accepted_docking is not None:
            return StepState("done", "transform accepted")
        return StepState("todo", "compute and accept the transform")


def _file_entry(control, point_id: str) -> str:
    """What the total-station file says of a point, as a preview: its coordinates and line."""
    if control is None or point_id not in control.points:
        return "—"
    points = control.points
    east, north, height = points.point(point_id)
    k = points.index(point_id)
    line = f" · line {points.lines[k]}" if k < len(points.lines) and points.lines[k] else ""
    values = (north, east, height)
    return ", ".join(format_length(v, "m", 4, with_unit=False) for v in values) + line


def _natural_key(point_id: str):
    return [
        (0, int(part), "") if part.isdigit() else (1, 0, part)
        for part in re.split(r"(\d+)", point_id)
    ]
