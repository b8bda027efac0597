"""Step 1 — Project: new / open / recent, site metadata, display units, crash recovery."""

from __future__ import annotations

import pathlib

from PySide6.QtCore import Signal
from PySide6.QtWidgets import (
    QComboBox,
    QFormLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QListWidget,
    QListWidgetItem,
    QPlainTextEdit,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

from app.pages.base import Page
from app.widgets.status import StepState
from core.units import ANGLE_NAMES, DisplayUnits

METADATA_FIELDS = (
    ("project_name", "Project"),
    ("site", "Site"),
    ("operator", "Operator"),
    ("transmitter_serial", "Transmitter serial no."),
    ("array_serial", "Receiver array serial no."),
    ("total_station", "Total station"),
)


class ProjectPage(Page):
    title = "Project"
    instruction = "Start a new project or open one; describe the site; choose the units to work in."

    new_requested = Signal()
    open_requested = Signal(str)  # path; empty string: ask with a file dialog
    review_requested = Signal(str)
    recover_requested = Signal(str)
    discard_recovery_requested = Signal(str)
    metadata_changed = Signal(dict)
    units_changed = Signal(object)  # DisplayUnits

    def __init__(self, parent=None):
        """Builds the Project page in the order the crew reads it, top to bottom. It is long
        because a layout is: splitting it would scatter one screen over many methods."""
        super().__init__(parent, scroll=True)
        self.has_project = False
        self.recovery_box = QGroupBox("Unsaved work was found")
        recovery_layout = QVBoxLayout(self.recovery_box)
        self.recovery_label = QLabel()
        self.recovery_label.setWordWrap(True)
        recovery_layout.addWidget(self.recovery_label)
        buttons = QHBoxLayout()
        self.recover_button = QPushButton("Recover it")
        self.recover_button.setObjectName("Primary")
        self.discard_button = QPushButton("Discard it")
        self.discard_button.setObjectName("Danger")
        buttons.addWidget(self.recover_button)
        buttons.addWidget(self.discard_button)
        buttons.addStretch(1)
        recovery_layout.addLayout(buttons)
        self.recovery_box.setVisible(False)
        self.body.addWidget(self.recovery_box)
        self._recovery_path = ""

        row = QHBoxLayout()
        self.new_button = QPushButton("New project")
        self.new_button.setObjectName("Primary")
        self.open_button = QPushButton("Open…")
        self.review_button = QPushButton("Open for review (read-only)…")
        for b in (self.new_button, self.open_button, self.review_button):
            row.addWidget(b)
        row.addStretch(1)
        self.body.addLayout(row)

        columns = QHBoxLayout()
        self.body.addLayout(columns, 1)
        meta_box = QGroupBox("Site and instruments")
        form = QFormLayout(meta_box)
        self.fields: dict[str, QLineEdit] = {}
        for key, label in METADATA_FIELDS:
            edit = QLineEdit()
            edit.editingFinished.connect(self._emit_metadata)
            self.fields[key] = edit
            form.addRow(label, edit)
        self.notes = QPlainTextEdit()
        self.notes.setFixedHeight(90)
        self.notes.textChanged.connect(self._emit_metadata)
        form.addRow("Notes", self.notes)
        self.path_label = QLabel("Not saved yet.")
        self.path_label.setWordWrap(True)
        form.addRow("File", self.path_label)
        columns.addWidget(meta_box, 3)

        side = QVBoxLayout()
        units_box = QGroupBox("Units shown")
        units_form = QFormLayout(units_box)
        self.length_unit = QComboBox()
        self.length_unit.addItem("millimetres (mm)", "mm")
        self.length_unit.addItem("metres (m)", "m")
        self.angle_unit = QComboBox()
        for key in ("deg", "gon", "arcsec"):
            self.angle_unit.addItem(ANGLE_NAMES[key], key)
        units_form.addRow("Lengths", self.length_unit)
        units_form.addRow("Angles", self.angle_unit)
        side.addWidget(units_box)
        recent_box = QGroupBox("Recent projects")
        recent_layout = QVBoxLayout(recent_box)
        self.recent = QListWidget()
        recent_layout.addWidget(self.recent)
        side.addWidget(recent_box, 1)
        holder = QWidget()
        holder.setLayout(side)
        columns.addWidget(holder, 2)

        self.new_button.clicked.connect(self.new_requested.emit)
        self.open_button.clicked.connect(lambda: self.open_requested.emit(""))
        self.review_button.clicked.connect(lambda: self.review_requested.emit(""))
        self.recent.itemActivated.connect(lambda item: self.open_requested.emit(item.data(256)))
        self.recover_button.clicked.connect(
            lambda: self.recover_requested.emit(self._recovery_path)
        )
        self.discard_button.clicked.connect(
            lambda: self.discard_recovery_requested.emit(self._recovery_path)
        )
        self.length_unit.currentIndexChanged.connect(self._emit_units)
        self.angle_unit.currentIndexChanged.connect(self._emit_units)
        self._loading = False

    # ------------------------------------------------------------------ showing state
    def show_project(self, metadata: dict, units: DisplayUnits, path: str | None) -> None:
        self._loading = True
        try:
            self.has_project = True
            for key, edit in self.fields.items():
                edit.setText(str(metadata.get(key, "")))
            self.notes.setPlainText(str(metadata.get("notes", "")))
            self.length_unit.setCurrentIndex(max(0, self.length_unit.findData(units.length)))
            self.angle_unit.setCurrentIndex(max(0, self.angle_unit.findData(units.angle)))
            self.path_label.setText(path or "Not saved yet.")
        finally:
            self._loading = False

    def set_recent(self, paths: list[str]) -> None:
        self.recent.clear()
        for path in paths:
            item = QListWidgetItem(f"{pathlib.Path(path).name}\n   {pathlib.Path(path).parent}")
            item.setData(256, path)
            item.setToolTip(path)
            self.recent.addItem(item)

    def offer_recovery(self, path: str, description: str) -> None:
        self._recovery_path = path
        self.recovery_label.setText(description)
        self.recovery_box.setVisible(bool(path))

    def metadata(self) -> dict:
        data = {key: edit.text().strip() for key, edit in self.fields.items()}
        data["notes"] = self.notes.toPlainText()
        return data

    def units(self) -> DisplayUnits:
        return DisplayUnits(self.length_unit.currentData(), self.angle_unit.currentData())

    def _emit_metadata(self) -> None:
        if not self._loading:
            self.metadata_changed.emit(self.metadata())

    def _emit_units(self) -> None:
        if not self._loading:
            self.units_changed.emit(self.units())

    def step_state(self) -> StepState:
        if not self.has_project:
            return StepState("todo", "start or open a project")
        name = self.fields["project_name"].text().strip()
        return StepState("done", name or "untitled project")
