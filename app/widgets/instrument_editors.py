"""Editors for the instruments: transmitter internal parameters and receiver-array geometry.

The transmitter can be entered in any of the three papers' parametrizations; whichever tab
the user edits, the other two show the same instrument converted (or say why it has no such
form). The array is a table with a drawing beside it; every edit is validated at once.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QAbstractItemView,
    QComboBox,
    QFileDialog,
    QGridLayout,
    QHBoxLayout,
    QHeaderView,
    QInputDialog,
    QLabel,
    QPushButton,
    QTableWidget,
    QTableWidgetItem,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from app.widgets.fields import QuantityEdit
from app.widgets.plots import ArrayDrawing
from core.errors import FieldCalError, InputError
from core.instruments.array import ReceiverArray
from core.instruments.files import (
    TransmitterFile,
    array_to_csv,
    read_array_file,
    read_transmitter_file,
    write_transmitter_file,
)
from core.instruments.transmitter import Transmitter
from core.units import format_angle, format_length

EXACT_ROLE = Qt.ItemDataRole.UserRole + 1


def _message_label() -> QLabel:
    label = QLabel()
    label.setObjectName("InlineError")
    label.setWordWrap(True)
    label.setVisible(False)
    return label


class TransmitterEditor(QWidget):
    """Internal parameters in three parametrizations, kept in step with each other."""

    transmitter_changed = Signal(object)  # TransmitterFile

    TABS = ("Plane normals (000)", "Inclinations (001)", "Angles α (003)")

    def __init__(self, angle_unit: str = "deg", parent=None):
        """Builds the transmitter editor in the order the crew reads it, top to bottom. It is long
        because a layout is: splitting it would scatter one screen over many methods."""
        super().__init__(parent)
        self.angle_unit = "deg" if angle_unit == "arcsec" else angle_unit
        self.info: TransmitterFile | None = None
        self.source_kind = "entered"  # "factory file" or "entered", as core.project records it
        self.source_file = ""
        self._updating = False
        layout = QVBoxLayout(self)

        top = QHBoxLayout()
        self.import_button = QPushButton("Import factory file…")
        self.export_button = QPushButton("Save as file…")
        self.source_label = QLabel("No transmitter entered yet.")
        self.source_label.setWordWrap(True)
        top.addWidget(self.import_button)
        top.addWidget(self.export_button)
        top.addWidget(self.source_label, 1)
        layout.addLayout(top)

        rotation_row = QHBoxLayout()
        rotation_row.addWidget(QLabel("Head turns"))
        self.rotation = QComboBox()
        self.rotation.addItems(["counter-clockwise, seen from above", "clockwise, seen from above"])
        rotation_row.addWidget(self.rotation)
        rotation_row.addStretch(1)
        layout.addLayout(rotation_row)

        self.tabs = QTabWidget()
        layout.addWidget(self.tabs)
        self.message = _message_label()
        layout.addWidget(self.message)

        # Normals tab.
        normals = QWidget()
        grid = QGridLayout(normals)
        for col, head in enumerate(("", "a", "b", "c", "d (mm)")):
            grid.addWidget(QLabel(f"<b>{head}</b>"), 0, col)
        self.normal_fields = []
        for row in range(2):
            grid.addWidget(QLabel(f"Plane {row + 1}"), row + 1, 0)
            fields = [QuantityEdit("number", decimals=6) for _ in range(3)]
            fields.append(QuantityEdit("length", "mm", decimals=6))
            for col, field in enumerate(fields):
                grid.addWidget(field, row + 1, col + 1)
                field.value_changed.connect(lambda *_: self._edited(0))
            self.normal_fields.append(fields)
        grid.addWidget(
            QLabel("Unit normals n = (a, b, c) at the strobe; fan j emits along ẑ × n_j."),
            3,
            0,
            1,
            5,
        )
        self.tabs.addTab(normals, self.TABS[0])

        # Inclinations tab (001 eqs 3–4, 17–18).
        inclinations = QWidget()
        form = QGridLayout(inclinations)
        self.phi1 = QuantityEdit("angle", self.angle_unit, decimals=5)
        self.phi2 = QuantityEdit("angle", self.angle_unit, decimals=5)
        self.theta_off = QuantityEdit("angle", self.angle_unit, decimals=5)
        self.delta_z = QuantityEdit("length", "mm", decimals=4)
        for row, (label, field) in enumerate(
            (
                ("φ1 — inclination of plane 1", self.phi1),
                ("φ2 — inclination of plane 2", self.phi2),
                ("θoff — offset between the planes", self.theta_off),
                ("Δz — plane 2 on the axis", self.delta_z),
            )
        ):
            form.addWidget(QLabel(label), row, 0)
            form.addWidget(field, row, 1)
            field.value_changed.connect(lambda *_: self._edited(1))
        self.inclination_note = QLabel()
        self.inclination_note.setWordWrap(True)
        form.addWidget(self.inclination_note, 4, 0, 1, 2)
        self.tabs.addTab(inclinations, self.TABS[1])

        # 003 tab.
        alphas = QWidget()
        form = QGridLayout(alphas)
        self.alpha0 = QuantityEdit("angle", self.angle_unit, decimals=5)
        self.alpha1 = QuantityEdit("angle", self.angle_unit, decimals=5)
        self.alpha2 = QuantityEdit("angle", self.angle_unit, decimals=5)
        for row, (label, field) in enumerate(
            (
                ("α0 — azimuth separation of the fans", self.alpha0),
                ("α1 — inclination of fan 1", self.alpha1),
                ("α2 — inclination of fan 2", self.alpha2),
            )
        ):
            form.addWidget(QLabel(label), row, 0)
            form.addWidget(field, row, 1)
            field.value_changed.connect(lambda *_: self._edited(2))
        self.alpha_note = QLabel()
        self.alpha_note.setWordWrap(True)
        form.addWidget(self.alpha_note, 3, 0, 1, 2)
        self.tabs.addTab(alphas, self.TABS[2])

        self.summary = QLabel()
        self.summary.setWordWrap(True)
        layout.addWidget(self.summary)
        self.conversions = QLabel()
        self.conversions.setWordWrap(True)
        self.conversions.setTextFormat(Qt.TextFormat.RichText)
        layout.addWidget(self.conversions)
        layout.addStretch(1)

        self.rotation.currentIndexChanged.connect(lambda *_: self._edited(self.tabs.currentIndex()))
        self.import_button.clicked.connect(self._import)
        self.export_button.clicked.connect(self._export)
        self.export_button.setEnabled(False)

    # ------------------------------------------------------------------ state
    @property
    def transmitter(self) -> Transmitter | None:
        return self.info.transmitter if self.info else None

    def set_transmitter(self, info: TransmitterFile | None, source: str = "") -> None:
        self.info = info
        self._updating = True
        try:
            if info is not None:
                self.rotation.setCurrentIndex(0 if info.transmitter.rotation_sign > 0 else 1)
            self._show(info.transmitter if info else None, skip=None)
        finally:
            self._updating = False
        self._describe(source)
        self.export_button.setEnabled(info is not None)

    def set_angle_unit(self, unit: str) -> None:
        """Show the angles in the project's unit (arc-seconds read as degrees here: an
        inclination of 231 686″ helps nobody). The values behind the fields stay exact."""
        self.angle_unit = "deg" if unit == "arcsec" else unit
        for field in (self.phi1, self.phi2, self.theta_off, self.alpha0, self.alpha1, self.alpha2):
            field.set_unit(self.angle_unit)
        if self.transmitter is not None:
            self.conversions.setText(self._conversions_text(self.transmitter))

    def _rotation_sign(self) -> int:
        return 1 if self.rotation.currentIndex() == 0 else -1

    def _edited(self, tab: int) -> None:
        if self._updating:
            return
        try:
            tx = self._build(tab)
        except FieldCalError as error:
            self.message.setText(str(error))
            self.message.setVisible(True)
            return
        if tx is None:
            return
        self.message.setVisible(False)
        old = self.info
        self.info = TransmitterFile(
            tx,
            model=old.model if old else "",
            serial=old.serial if old else "",
            parametrization=("normals", "inclinations", "alphas")[tab],
            uncertainty=old.uncertainty if old else {},
            notes=old.notes if old else "",
        )
        self._updating = True
        try:
            self._show(tx, skip=tab)
        finally:
            self._updating = False
        self.source_kind, self.source_file = "entered", ""
        self._describe("Entered by hand")
        self.export_button.setEnabled(True)
        self.transmitter_changed.emit(self.info)

    def _build(self, tab: int) -> Transmitter | None:
        sign = self._rotation_sign()
        name = self.info.serial if self.info else ""
        if tab == 0:
            values = [[f.value for f in row] for row in self.normal_fields]
            if any(v is None for row in values for v in row):
                return None
            n = np.array([row[:3] for row in values])
            norms = np.linalg.norm(n, axis=1)
            if np.any(np.abs(norms - 1.0) > 1e-4):
                raise InputError(
                    f"The normals must be unit vectors; their lengths are {norms[0]:.6f} and "
                    f"{norms[1]:.6f}.",
                    "Check a, b, c of each plane.",
                )
            n = n / norms[:, None]
            return Transmitter.from_normals(
                n[0], n[1], values[0][3], values[1][3], rotation_sign=sign, name=name
            )
        if tab == 1:
            values = [f.value for f in (self.phi1, self.phi2, self.theta_off, self.delta_z)]
            if any(v is None for v in values):
                return None
            return Transmitter.from_inclinations(*values, rotation_sign=sign, name=name)
        values = [f.value for f in (self.alpha0, self.alpha1, self.alpha2)]
        if any(v is None for v in values):
            return None
        return Transmitter.from_alphas(*values, rotation_sign=sign, name=name)

    def _show(self, tx: Transmitter | None, skip: int | None) -> None:
        if skip != 0:
            for row in range(2):
                for col in range(3):
                    self.normal_fields[row][col].set_value(
                        None if tx is None else tx.normals[row, col]
                    )
                self.normal_fields[row][3].set_value(None if tx is None else tx.offsets[row])
        if skip != 1:
            fields = (self.phi1, self.phi2, self.theta_off, self.delta_z)
            try:
                inc = tx.to_inclinations() if tx is not None else None
                self.inclination_note.setText("")
            except FieldCalError as error:
                inc = None
                self.inclination_note.setText(f"No 001 form: {error.message}")
            for field, value in zip(fields, inc or (None,) * 4, strict=True):
                field.set_value(value)
        if skip != 2:
            try:
                al = tx.to_alphas() if tx is not None else None
                self.alpha_note.setText("")
            except FieldCalError as error:
                al = None
                self.alpha_note.setText(f"No 003 form: {error.message}")
            for field, value in zip(
                (self.alpha0, self.alpha1, self.alpha2), al or (None,) * 3, strict=True
            ):
                field.set_value(value)
        if tx is None:
            self.summary.setText("")
            self.conversions.setText("")
            return
        self.conversions.setText(self._conversions_text(tx))
        limits = tx.elevation_limits()
        z2 = -tx.offsets[1] / tx.normals[1, 2]
        self.summary.setText(
            f"Fans reach elevations within ±{format_angle(limits[0], 'deg', 2)} (fan 1) and "
            f"±{format_angle(limits[1], 'deg', 2)} (fan 2). Plane 2 meets the axis at "
            f"z = {format_length(z2, 'mm', 4)}."
        )

    def _conversions_text(self, tx: Transmitter) -> str:
        """The same instrument in all three forms, for the record and for checking a sheet."""
        u = self.angle_unit

        def ang(v):
            return format_angle(v, u, 5)

        rows = [
            "<b>The same instrument in each form</b>",
            "000 normals: n1 = ({}), d1 = {}; n2 = ({}), d2 = {}".format(
                ", ".join(f"{v:.6f}" for v in tx.normals[0]),
                format_length(tx.offsets[0], "mm", 6),
                ", ".join(f"{v:.6f}" for v in tx.normals[1]),
                format_length(tx.offsets[1], "mm", 6),
            ),
        ]
        try:
            inc = tx.to_inclinations()
            rows.append(
                f"001 inclinations: φ1 = {ang(inc.phi1)}, φ2 = {ang(inc.phi2)}, "
                f"θoff = {ang(inc.theta_off)}, Δz = {format_length(inc.delta_z, 'mm', 4)}"
            )
        except FieldCalError as error:
            rows.append(f"001 inclinations: none — {error.message}")
        try:
            al = tx.to_alphas()
            rows.append(
                f"003 angles: α0 = {ang(al.alpha0)}, α1 = {ang(al.alpha1)}, α2 = {ang(al.alpha2)}"
            )
        except FieldCalError as error:
            rows.append(f"003 angles: none — {error.message}")
        return "<br>".join(rows)

    def _describe(self, source: str) -> None:
        info = self.info
        if info is None:
            self.source_label.setText("No transmitter entered yet.")
            return
        parts = [source or "Entered by hand"]
        if info.model:
            parts.append(info.model)
        if info.serial:
            parts.append(f"serial {info.serial}")
        self.source_label.setText(" — ".join(parts))

    # ------------------------------------------------------------------ files
    def _import(self) -> None:
        path, _ = QFileDialog.getOpenFileName(
            self,
            "Import transmitter factory file",
            "",
            "FieldCal transmitter (*.json);;All files (*)",
        )
        if path:
            self.import_file(path)

    def import_file(self, path: str) -> bool:
        try:
            info = read_transmitter_file(path)
        except FieldCalError as error:
            self.message.setText(str(error))
            self.message.setVisible(True)
            return False
        self.message.setVisible(False)
        self.source_kind, self.source_file = "factory file", Path(path).name
        self.set_transmitter(info, f"Factory file {Path(path).name}")
        self.tabs.setCurrentIndex(("normals", "inclinations", "alphas").index(info.parametrization))
        self.transmitter_changed.emit(info)
        return True

    def _export(self) -> None:
        if self.info is None:
            return
        path, _ = QFileDialog.getSaveFileName(
            self, "Save transmitter file", "transmitter.fctx.json", "FieldCal transmitter (*.json)"
        )
        if path:
            write_transmitter_file(path, self.info)


class ArrayEditor(QWidget):
    """Receiver positions in a table, a drawing, and the validation of ``ReceiverArray``."""

    array_changed = Signal(object)  # ReceiverArray; the channels are in ``receiver_ids``

    COLUMNS = ("Receiver", "Channel", "x (mm)", "y (mm)", "z (mm)")

    def __init__(self, parent=None):
        super().__init__(parent)
        self.array: ReceiverArray | None = None
        self.receiver_ids: tuple[int, ...] = ()
        self._updating = False
        layout = QHBoxLayout(self)
        left = QVBoxLayout()
        layout.addLayout(left, 4)
        self.table = QTableWidget(0, len(self.COLUMNS))
        self.table.setHorizontalHeaderLabels(list(self.COLUMNS))
        self.table.horizontalHeaderItem(1).setToolTip(
            "The receiver ID this receiver has in the event stream (its photodiode channel)."
        )
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.Stretch)
        self.table.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.table.verticalHeader().setVisible(False)
        left.addWidget(self.table)
        buttons = QHBoxLayout()
        self.add_button = QPushButton("Add receiver")
        self.remove_button = QPushButton("Remove selected")
        self.import_button = QPushButton("Import file…")
        self.export_button = QPushButton("Export CSV…")
        self.frame_button = QPushButton("Table 2 frame…")
        self.frame_button.setToolTip(
            "Re-express the positions in the frame of 000 Table 2: origin at the probe, z from a "
            "chosen receiver (P0) through the probe, x through another (P1)."
        )
        for b in (
            self.add_button,
            self.remove_button,
            self.import_button,
            self.export_button,
            self.frame_button,
        ):
            buttons.addWidget(b)
        left.addLayout(buttons)
        sigma_row = QHBoxLayout()
        sigma_row.addWidget(QLabel("Calibration uncertainty of the positions (σ per axis)"))
        self.sigma = QuantityEdit("length", "mm", decimals=3)
        self.sigma.set_value(0.0)
        sigma_row.addWidget(self.sigma)
        sigma_row.addStretch(1)
        left.addLayout(sigma_row)
        self.message = _message_label()
        left.addWidget(self.message)
        self.warning = QLabel()
        self.warning.setObjectName("InlineWarning")
        self.warning.setWordWrap(True)
        self.warning.setVisible(False)
        left.addWidget(self.warning)
        self.drawing = ArrayDrawing()
        layout.addWidget(self.drawing, 3)

        self.table.itemChanged.connect(lambda *_: self._rebuild())
        self.sigma.value_changed.connect(lambda *_: self._rebuild())
        self.add_button.clicked.connect(self._add_row)
        self.remove_button.clicked.connect(self._remove_rows)
        self.import_button.clicked.connect(self._import)
        self.export_button.clicked.connect(self._export)
        self.frame_button.clicked.connect(self._reframe)
        self.removed_rows: list[list[tuple[int, list[str]]]] = []  # for undo

    def set_array(self, array: ReceiverArray | None, receiver_ids=None) -> None:
        self._updating = True
        try:
            self.table.setRowCount(0)
            if array is not None:
                ids = list(receiver_ids) if receiver_ids is not None else list(range(len(array)))
                for name, channel, p in zip(array.names, ids, array.positions, strict=True):
                    self._append(
                        [
                            name,
                            str(channel),
                            *(format_length(v, "mm", 3, with_unit=False) for v in p),
                        ]
                    )
                    # The exact coordinates behind the rounded text: a cell nobody edited
                    # gives back the stored value, not its rounding.
                    for c, v in enumerate(p, start=2):
                        self.table.item(self.table.rowCount() - 1, c).setData(EXACT_ROLE, float(v))
                self.sigma.set_value(array.position_sigma)
        finally:
            self._updating = False
        self._rebuild(emit=False)

    def rows(self) -> list[list[str]]:
        return [
            [
                (self.table.item(r, c).text() if self.table.item(r, c) else "")
                for c in range(len(self.COLUMNS))
            ]
            for r in range(self.table.rowCount())
        ]

    def _append(self, cells: list[str], row: int | None = None) -> None:
        row = self.table.rowCount() if row is None else row
        self.table.insertRow(row)
        for c, text in enumerate(cells):
            item = QTableWidgetItem(text)
            if c > 0:
                item.setTextAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
            self.table.setItem(row, c, item)

    def _add_row(self) -> None:
        used = {int(c) for _, c, *_ in self.rows() if c.strip().isdigit()}
        channel = next(k for k in range(len(used) + 1) if k not in used)
        self._append([f"P{self.table.rowCount()}", str(channel), "0.000", "0.000", "0.000"])
        self.table.setCurrentCell(self.table.rowCount() - 1, 2)

    def _remove_rows(self) -> None:
        rows = sorted({i.row() for i in self.table.selectedIndexes()}, reverse=True)
        if not rows:
            return
        saved = [(r, self.rows()[r]) for r in rows]
        self.removed_rows.append(saved)
        self._updating = True
        for r in rows:
            self.table.removeRow(r)
        self._updating = False
        self._rebuild()

    def undo_remove(self) -> bool:
        """Put back the receivers removed last (the editor's own undo for that action)."""
        if not self.removed_rows:
            return False
        saved = self.removed_rows.pop()
        self._updating = True
        for r, cells in sorted(saved):
            self._append(cells, r)
        self._updating = False
        self._rebuild()
        return True

    def _rebuild(self, emit: bool = True) -> None:
        if self._updating:
            return
        names, xyz, channels, problems = [], [], [], []
        for r, (name, channel, *coords) in enumerate(self.rows(), start=1):
            label = f"row {r} ({name or 'unnamed'})"
            try:
                values = [self._coordinate(r - 1, c, text) for c, text in enumerate(coords, 2)]
                if not all(math.isfinite(v) for v in values):
                    raise ValueError
            except ValueError:
                problems.append(f"{label}: x, y, z must be numbers in mm")
                continue
            if not channel.strip().isdigit() or int(channel) > 65535:
                problems.append(f"{label}: the channel must be a whole number from 0 to 65535")
                continue
            names.append(name.strip() or f"P{r - 1}")
            channels.append(int(channel))
            xyz.append(values)
        if len(set(channels)) != len(channels):
            problems.append("two receivers have the same channel; each needs its own")
        self.warning.setVisible(False)
        if problems:
            self._fail("; ".join(problems) + ".")
            return
        try:
            array = ReceiverArray(
                np.array(xyz).reshape(-1, 3), tuple(names), self.sigma.value or 0.0
            )
        except FieldCalError as error:
            self._fail(str(error))
            self.drawing.set_array(np.array(xyz).reshape(-1, 3), names)
            return
        self.message.setVisible(False)
        if array.warnings:
            self.warning.setText("⚠ " + " ".join(array.warnings))
            self.warning.setVisible(True)
        self.array = array
        self.receiver_ids = tuple(channels)
        self.drawing.set_array(array.positions, array.names)
        if emit:
            self.array_changed.emit(array)

    def _coordinate(self, row: int, column: int, text: str) -> float:
        item = self.table.item(row, column)
        exact = item.data(EXACT_ROLE) if item is not None else None
        if exact is not None and text == format_length(exact, "mm", 3, with_unit=False):
            return float(exact)
        return float(text.replace(",", ".").replace("−", "-"))

    def _fail(self, text: str) -> None:
        self.array = None
        self.receiver_ids = ()
        self.message.setText("✖ " + text)
        self.message.setVisible(True)

    def _import(self) -> None:
        path, _ = QFileDialog.getOpenFileName(
            self, "Import receiver array", "", "Array files (*.csv *.txt *.json);;All files (*)"
        )
        if path:
            self.import_file(path)

    def import_file(self, path: str) -> bool:
        try:
            array = read_array_file(path)
        except FieldCalError as error:
            self._fail(str(error))
            return False
        self.set_array(array)
        self.array_changed.emit(array)
        return True

    def _export(self) -> None:
        if self.array is None:
            return
        path, _ = QFileDialog.getSaveFileName(
            self, "Export receiver array", "array.csv", "CSV (*.csv)"
        )
        if path:
            with open(path, "w", encoding="utf-8") as f:
                f.write(array_to_csv(self.array))

    def _reframe(self) -> None:
        if self.array is None:
            return
        names = list(self.array.names)
        z_name, ok = QInputDialog.getItem(
            self, "Table 2 frame", "z axis from receiver (P0):", names, 0, False
        )
        if not ok:
            return
        x_name, ok = QInputDialog.getItem(
            self,
            "Table 2 frame",
            "x axis through receiver (P1):",
            [n for n in names if n != z_name],
            0,
            False,
        )
        if ok:
            self.reframe(names.index(z_name), names.index(x_name))

    def reframe(self, z_from: int, x_through: int) -> None:
        try:
            array = self.array.in_table2_frame(z_from, x_through)
        except FieldCalError as error:
            self._fail(str(error))
            return
        self.set_array(array, self.receiver_ids)
        self.array_changed.emit(array)
