"""Step 7 — Report: the measured points in the site frame, exported as CSV.

The full control-point report is a later issue; this page shows and exports what it will
rest on: every measured point transformed by the accepted docking, with its uncertainty.
"""

from __future__ import annotations

import numpy as np
from PySide6.QtWidgets import (
    QFileDialog,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QPushButton,
    QTableWidget,
    QTableWidgetItem,
)

from app.pages.base import Page
from app.widgets.status import StepState, set_status
from core.errors import FieldCalError
from core.uncertainty.coverage import radial_quantile
from core.units import format_length


class ReportPage(Page):
    title = "Report"
    instruction = (
        "The measured points in the site frame, with their uncertainty (1σ per coordinate, and "
        "the radius of the sphere that holds the point with 95 %, docking included). "
        "Export them as CSV (point, N, E, Z in metres) for the office or stake-out."
    )

    def __init__(self, session, parent=None):
        super().__init__(parent)
        self.session = session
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
        self.body.addWidget(self.table, 1)
        row = QHBoxLayout()
        self.export_button = QPushButton("Export site coordinates (CSV)…")
        self.export_button.setObjectName("Primary")
        row.addWidget(self.export_button)
        row.addStretch(1)
        self.body.addLayout(row)
        self.export_button.clicked.connect(self._export)
        self.last_export = ""

    def _export(self) -> None:
        name = (
            (self.session.state.metadata.project_name or "site") if self.session.state else "site"
        )
        path, _ = QFileDialog.getSaveFileName(
            self, "Export site coordinates", f"{name}-site.csv", "CSV (*.csv)"
        )
        if path:
            self.export(path)

    def export(self, path: str) -> None:
        try:
            count = self.session.export_site_csv(path)
        except FieldCalError as error:
            set_status(self.status, "bad", str(error))
            return
        self.last_export = path
        set_status(self.status, "good", f"Exported {count} points to {path}.")

    def refresh(self) -> None:
        result = self.session.site_points()
        state = self.session.state
        if result is None:
            self.table.setRowCount(0)
            self.export_button.setEnabled(False)
            set_status(self.status, "idle", "Accept a docking first: the site frame comes from it.")
            return
        ids, coords, cov = result
        postures = {p.name: len(p.postures) for p in state.points.values()}
        self.table.setRowCount(len(ids))
        radius = radial_quantile(cov)  # the sphere that holds the true point with 95 %
        for r, point_id in enumerate(ids):
            east, north, height = coords[r]
            std = np.sqrt(np.diag(cov[r]))
            cells = (
                point_id,
                format_length(north, "m", 4, with_unit=False),
                format_length(east, "m", 4, with_unit=False),
                format_length(height, "m", 4, with_unit=False),
                f"{std[1]:.2f}",
                f"{std[0]:.2f}",
                f"{std[2]:.2f}",
                f"{radius[r]:.2f}",
                str(postures.get(point_id, "")),
            )
            for c, text in enumerate(cells):
                self.table.setItem(r, c, QTableWidgetItem(text))
        self.export_button.setEnabled(True)
        docking = self.session.accepted_docking
        set_status(
            self.status,
            "good",
            f"{len(ids)} points in the site frame of {self.session.control_points.source_file} "
            f"(docking {docking.id}).",
        )

    def step_state(self) -> StepState:
        if self.session.accepted_docking is None:
            return StepState("blocked", "needs an accepted docking")
        if self.last_export:
            return StepState("done", "site coordinates exported")
        return StepState("todo", "export the site coordinates")
