"""Step 7 — Report: the certified report of the saved project, previewed and exported.

The table shows the measured points in the site frame as they are now (unsaved changes
included). The report and every export are made from the saved file, read-only — the file
the report names by its SHA-256 — so the page asks to save first when there are changes.
Reading and rendering run off the GUI thread (the session's I/O thread and task runner).
"""

from __future__ import annotations

from PySide6.QtCore import QUrl
from PySide6.QtGui import QDesktopServices
from PySide6.QtWidgets import (
    QFileDialog,
    QGridLayout,
    QHeaderView,
    QLabel,
    QPushButton,
    QTableWidget,
    QTableWidgetItem,
    QTextBrowser,
)

from app.pages.base import Page
from app.widgets.status import StepState, set_status
from core.report.html import render_html
from core.units import format_length

#: Export kinds with their button text, file filter and default suffix.
EXPORTS = (
    ("pdf", "Report (PDF)…", "PDF (*.pdf)", ".pdf"),
    ("html", "Report (HTML)…", "HTML (*.html)", ".html"),
    ("csv", "Points (CSV)…", "CSV (*.csv)", ".csv"),
    ("json", "Transform (JSON)…", "JSON (*.json)", ".json"),
    ("proj", "Transform (PROJ)…", "PROJ string (*.proj *.txt)", ".proj"),
    ("gsi", "Stake-out (GSI-16)…", "Leica GSI (*.gsi)", ".gsi"),
    ("landxml", "LandXML 1.2…", "LandXML (*.xml)", ".xml"),
)
BUTTON_HEIGHT = 50


class ReportPage(Page):
    title = "Report"
    instruction = (
        "Check the report below, then export it. The report is made from the saved project "
        "file and names it by its SHA-256, so save first. Site coordinates: 1σ per "
        "coordinate, and the radius of the sphere that holds the point with 95 %."
    )

    def __init__(self, session, parent=None):
        super().__init__(parent)
        self.session = session
        self.report = None
        self.report_key = None
        self.last_export = ""
        self.open_written_pdf = True  # open the PDF in the system viewer when written
        self.status = QLabel()
        self.status.setWordWrap(True)
        self.body.addWidget(self.status)
        self.table = QTableWidget(0, 9)
        self.table.setHorizontalHeaderLabels(
            [
                "Point",
                "N (m)",
                "E (m)",
                "Z (m)",
                "σN (mm)",
                "σE (mm)",
                "σZ (mm)",
                "95 % (mm)",
                "Postures",
            ]
        )
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.Stretch)
        self.table.verticalHeader().setVisible(False)
        self.table.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
        self.table.setMaximumHeight(150)
        self.body.addWidget(self.table)
        self.preview = QTextBrowser()
        self.preview.setOpenLinks(False)
        self.preview.setMinimumHeight(100)
        self.body.addWidget(self.preview, 1)
        # Two rows of buttons at most, so that the page fits 1366 × 768 with the preview.
        grid = QGridLayout()
        self.make_button = QPushButton("Save and make the report")
        self.make_button.setObjectName("Primary")
        self.make_button.setMinimumHeight(BUTTON_HEIGHT)
        grid.addWidget(self.make_button, 0, 0)
        self.export_buttons: dict[str, QPushButton] = {}
        for k, (kind, text, _, _) in enumerate(EXPORTS, start=1):
            button = QPushButton(text)
            button.setMinimumHeight(BUTTON_HEIGHT)
            button.clicked.connect(lambda _=False, kind=kind: self.choose_export(kind))
            grid.addWidget(button, k // 4, k % 4)
            self.export_buttons[kind] = button
        self.export_buttons["pdf"].setObjectName("Primary")
        self.body.addLayout(grid)
        self.make_button.clicked.connect(self.make_report)

    # ------------------------------------------------------------ the report
    def _key(self):
        """What the report was made from: the file and the revision saved in it."""
        project = self.session.project
        return (str(self.session.path), project.saved_revision if project else None)

    def make_report(self) -> None:
        """Save when there are changes, then read the saved file and build the report."""
        session = self.session
        if session.project is None:
            return
        if session.project.dirty and not session.read_only:
            if session.document is None:
                set_status(
                    self.status, "warn", "Save the project (File ▸ Save As) to make its report."
                )
                return
            session.save(on_done=lambda *_: self._build())
            return
        self._build()

    def _build(self) -> None:
        set_status(self.status, "idle", "Reading the saved project and making the report…")
        self.report_key = self._key()
        self.session.make_report(self._show_report, self._failed)

    def _show_report(self, report) -> None:
        self.report = report
        self.preview.setHtml(render_html(report, figures=False))
        v = report.verdict
        kind = "good" if v.accepted and v.check_verdict == "PASS" else "bad"
        if v.accepted and v.check_verdict != "FAIL" and v.check_verdict != "PASS":
            kind = "warn"
        set_status(
            self.status,
            kind,
            f"{v.headline}. {len(report.warnings)} warning(s). Report of "
            f"{report.header.file_name} (SHA-256 {report.header.file_sha256[:12]}…).",
        )
        self._enable()

    def _failed(self, error) -> None:
        self.report = None
        set_status(self.status, "bad", str(error))
        self._enable()

    def _enable(self) -> None:
        current = self.report is not None and self.report_key == self._key()
        for kind, button in self.export_buttons.items():
            needs_docking = kind not in ("pdf", "html")
            button.setEnabled(current and (self.report.accepted or not needs_docking))

    # ------------------------------------------------------------ exports
    def choose_export(self, kind: str) -> None:
        if self.report is None:
            return
        _, text, filter_, suffix = next(e for e in EXPORTS if e[0] == kind)
        name = self.session.state.metadata.project_name if self.session.state else ""
        path, _ = QFileDialog.getSaveFileName(
            self, text.rstrip("…"), f"{name or 'report'}{suffix}", filter_
        )
        if path:
            self.export(kind, path)

    def export(self, kind: str, path: str) -> None:
        """Write one export of the current report, off the GUI thread."""
        if self.report is None:
            set_status(self.status, "warn", "Make the report first.")
            return

        def done(written) -> None:
            self.last_export = str(written)
            set_status(self.status, "good", f"Wrote {written}.")
            if kind == "pdf" and self.open_written_pdf:
                QDesktopServices.openUrl(QUrl.fromLocalFile(str(written)))

        self.session.export_report(self.report, kind, path, done, self._export_failed)

    def _export_failed(self, error) -> None:
        set_status(self.status, "bad", str(error))

    # ------------------------------------------------------------ the live table
    def refresh(self) -> None:
        result = self.session.site_points()
        state = self.session.state
        if self.report is not None and self.report_key != self._key():
            self.preview.setHtml(
                "<p><b>The project file changed since this report was made.</b> Press "
                "“Save and make the report” to make it again.</p>"
            )
            self.report = None
        self._enable()
        self.make_button.setEnabled(state is not None)
        if self.report is not None and self.session.project.dirty:
            set_status(
                self.status,
                "warn",
                "The project has unsaved changes, which this report does not show. Press "
                "“Save and make the report” to include them.",
            )
        if result is None:
            self.table.setRowCount(0)
            if self.report is None:
                set_status(
                    self.status,
                    "idle",
                    "Accept a docking first: the site frame comes from it. The report can be "
                    "made without one, but it is not certified.",
                )
            return
        self.table.setRowCount(len(result))
        for r, p in enumerate(result):
            east, north, height = p.site
            std = p.site_std
            cells = (
                p.name,
                format_length(north, "m", 4, with_unit=False),
                format_length(east, "m", 4, with_unit=False),
                format_length(height, "m", 4, with_unit=False),
                f"{std[1]:.2f}",
                f"{std[0]:.2f}",
                f"{std[2]:.2f}",
                f"{p.radius95:.2f}",
                str(p.postures),
            )
            for c, text in enumerate(cells):
                self.table.setItem(r, c, QTableWidgetItem(text))
        if self.report is None:
            docking = self.session.accepted_docking
            set_status(
                self.status,
                "idle",
                f"{len(result)} points in the site frame (docking {docking.id}). Press “Save and "
                "make the report” to preview and export the report.",
            )

    def step_state(self) -> StepState:
        if self.session.accepted_docking is None:
            return StepState("blocked", "needs an accepted docking")
        if self.last_export:
            return StepState("done", "report exported")
        return StepState("todo", "make and export the report")
