"""The network calibration's inputs: the transmitters (internal parameters, what to estimate)
and the frame's scale and datum (known distances, known points), each validated as typed."""

from __future__ import annotations

from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QColor
from PySide6.QtWidgets import (
    QAbstractItemView,
    QCheckBox,
    QFileDialog,
    QGridLayout,
    QGroupBox,
    QHBoxLayout,
    QHeaderView,
    QInputDialog,
    QLabel,
    QPushButton,
    QSplitter,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from app.theme import current_theme
from app.tools.network_sources import KnownDistanceRow, KnownPointRow
from app.widgets.instrument_editors import TransmitterEditor
from core.docking.control_points import read_control_points
from core.errors import FieldCalError
from core.instruments.files import TransmitterFile
from core.network.frames import distances_from_geometry, read_known_distances
from core.network.model import INTERNAL_NAMES, DistanceConstraint, KnownPoint
from core.units import parse_length

INTERNAL_LABELS = {"phi1": "φ1", "phi2": "φ2", "theta_off": "θoff", "delta_z": "Δz"}
_BAD_CELL = QColor("#ffd6d6")


def message_label(kind: str = "InlineError") -> QLabel:
    label = QLabel()
    label.setObjectName(kind)
    label.setWordWrap(True)
    label.setVisible(False)
    return label


def show_message(label: QLabel, text: str, symbol: str = "✖") -> None:
    label.setText(f"{symbol} {text}" if text else "")
    label.setVisible(bool(text))


# ---------------------------------------------------------------------------- transmitters
class TransmittersPanel(QWidget):
    """One row per transmitter: its parameters and which of them to estimate; the selected
    transmitter's parameters in a :class:`TransmitterEditor` beside the list."""

    changed = Signal()

    COLUMNS = ("Name", "Entered", *INTERNAL_LABELS.values())

    def __init__(self, angle_unit: str = "deg", parent=None):
        super().__init__(parent)
        self.names: list[str] = []
        self.files: list[TransmitterFile | None] = []
        self._updating = False
        layout = QHBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        splitter = QSplitter(Qt.Orientation.Horizontal)
        layout.addWidget(splitter)

        left = QWidget()
        column = QVBoxLayout(left)
        column.setContentsMargins(0, 0, 0, 0)
        hint = QLabel(
            "Select a transmitter to enter or import its internal parameters. Tick the "
            "parameters the calibration should estimate; the others stay as entered."
        )
        hint.setWordWrap(True)
        column.addWidget(hint)
        self.table = QTableWidget(0, len(self.COLUMNS))
        self.table.setHorizontalHeaderLabels(list(self.COLUMNS))
        for c in range(2, len(self.COLUMNS)):
            self.table.horizontalHeaderItem(c).setToolTip(
                f"Estimate {self.COLUMNS[c]} of this transmitter in the calibration"
            )
        header = self.table.horizontalHeader()
        header.setSectionResizeMode(QHeaderView.ResizeMode.ResizeToContents)
        header.setSectionResizeMode(1, QHeaderView.ResizeMode.Stretch)
        self.table.verticalHeader().setVisible(False)
        self.table.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.table.setSelectionMode(QAbstractItemView.SelectionMode.SingleSelection)
        self.table.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        column.addWidget(self.table, 1)
        buttons = QGridLayout()
        self.none_button = QPushButton("Estimate none")
        self.all_button = QPushButton("Estimate all")
        self.copy_button = QPushButton("Same parameters for all")
        self.copy_button.setToolTip("Give every transmitter the selected one's parameters")
        buttons.addWidget(self.none_button, 0, 0)
        buttons.addWidget(self.all_button, 0, 1)
        buttons.addWidget(self.copy_button, 1, 0, 1, 2)
        column.addLayout(buttons)
        self.message = message_label("InlineWarning")
        column.addWidget(self.message)
        splitter.addWidget(left)

        self.editor = TransmitterEditor(angle_unit)
        splitter.addWidget(self.editor)
        splitter.setSizes([340, 660])

        self.table.currentCellChanged.connect(lambda row, *_: self._show(row))
        self.table.itemChanged.connect(self._item_changed)
        self.editor.transmitter_changed.connect(self._edited)
        self.none_button.clicked.connect(lambda: self.set_estimated(()))
        self.all_button.clicked.connect(lambda: self.set_estimated(INTERNAL_NAMES))
        self.copy_button.clicked.connect(self._copy_to_all)

    # ---------------------------------------------------------------- state
    def set_transmitters(self, names, files, estimated=()) -> None:
        """Show these transmitters with their known parameters (None: still to enter)."""
        self._updating = True
        try:
            self.names = list(names)
            self.files = list(files)
            self.table.setRowCount(len(self.names))
            for r, name in enumerate(self.names):
                self.table.setItem(r, 0, QTableWidgetItem(name))
                self.table.setItem(r, 1, QTableWidgetItem())
                for c, key in enumerate(INTERNAL_NAMES, start=2):
                    item = QTableWidgetItem()
                    item.setFlags(Qt.ItemFlag.ItemIsUserCheckable | Qt.ItemFlag.ItemIsEnabled)
                    item.setCheckState(
                        Qt.CheckState.Checked if key in estimated else Qt.CheckState.Unchecked
                    )
                    item.setTextAlignment(Qt.AlignmentFlag.AlignCenter)
                    self.table.setItem(r, c, item)
                self._describe_row(r)
        finally:
            self._updating = False
        if self.names:
            self.table.setCurrentCell(0, 0)
            self._show(0)
        else:
            self.editor.set_transmitter(None)
        self._update_message()
        self.changed.emit()

    def set_estimated(self, names) -> None:
        self._updating = True
        try:
            for r in range(self.table.rowCount()):
                for c, key in enumerate(INTERNAL_NAMES, start=2):
                    self.table.item(r, c).setCheckState(
                        Qt.CheckState.Checked if key in names else Qt.CheckState.Unchecked
                    )
        finally:
            self._updating = False
        self.changed.emit()

    def transmitters(self):
        return [f.transmitter if f is not None else None for f in self.files]

    def missing(self) -> list[str]:
        return [n for n, f in zip(self.names, self.files, strict=True) if f is None]

    def internal_selection(self) -> tuple[tuple[str, ...], ...]:
        return tuple(
            tuple(
                key
                for c, key in enumerate(INTERNAL_NAMES, start=2)
                if self.table.item(r, c).checkState() == Qt.CheckState.Checked
            )
            for r in range(self.table.rowCount())
        )

    # ---------------------------------------------------------------- editing
    def _show(self, row: int) -> None:
        if not 0 <= row < len(self.files):
            return
        self.editor.set_transmitter(self.files[row], f"Parameters of {self.names[row]}")

    def _edited(self, info: TransmitterFile) -> None:
        row = self.table.currentRow()
        if not 0 <= row < len(self.files):
            return
        self.files[row] = info
        self._describe_row(row)
        self._update_message()
        self.changed.emit()

    def _copy_to_all(self) -> None:
        row = self.table.currentRow()
        if not 0 <= row < len(self.files) or self.files[row] is None:
            show_message(self.message, "Select a transmitter whose parameters are entered.", "⚠")
            return
        for r in range(len(self.files)):
            self.files[r] = self.files[row]
            self._describe_row(r)
        self._update_message()
        self.changed.emit()

    def _item_changed(self, item: QTableWidgetItem) -> None:
        if not self._updating and item.column() >= 2:
            self.changed.emit()

    def _describe_row(self, row: int) -> None:
        info = self.files[row]
        item = self.table.item(row, 1)
        if info is None:
            item.setText("✖ no")
            item.setForeground(QColor(current_theme().bad))
            return
        item.setText("✔ yes")
        item.setForeground(QColor(current_theme().good))
        item.setToolTip(" ".join(p for p in (info.model, info.serial) if p) or "entered by hand")

    def _update_message(self) -> None:
        missing = self.missing()
        show_message(
            self.message,
            (
                "Enter or import the internal parameters of " + ", ".join(missing) + "."
                if missing
                else ""
            ),
            "⚠",
        )


# ---------------------------------------------------------------------------- constraints
def _number(value: float) -> str:
    """A typed-in quantity as short as it is exact to 0.1 µm (no trailing zeros)."""
    text = f"{value:.4f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def _number_item(text: str) -> QTableWidgetItem:
    item = QTableWidgetItem(text)
    item.setTextAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
    return item


class _RowsTable(QGroupBox):
    """A table of rows the user types, imports or fills from the frame, with undo of removal
    and per-row validation shown inline."""

    changed = Signal()
    columns: tuple[str, ...] = ()
    numeric_from = 1

    def __init__(self, title: str, use_text: str, parent=None):
        super().__init__(title, parent)
        layout = QVBoxLayout(self)
        self.use = QCheckBox(use_text)
        self.use.setChecked(True)
        layout.addWidget(self.use)
        self.table = QTableWidget(0, len(self.columns))
        self.table.setHorizontalHeaderLabels(list(self.columns))
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.Stretch)
        self.table.verticalHeader().setVisible(True)
        self.table.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        layout.addWidget(self.table, 1)
        row = QGridLayout()
        self.add_button = QPushButton("Add")
        self.remove_button = QPushButton("Remove")
        self.undo_button = QPushButton("Undo")
        self.undo_button.setToolTip("Put back the rows removed last")
        self.import_button = QPushButton("Import file…")
        self.frame_button = QPushButton("From the frame")
        for k, b in enumerate((self.add_button, self.remove_button, self.undo_button)):
            row.addWidget(b, 0, 2 * k, 1, 2)
        row.addWidget(self.import_button, 1, 0, 1, 3)
        row.addWidget(self.frame_button, 1, 3, 1, 3)
        layout.addLayout(row)
        self.summary = QLabel()
        self.summary.setWordWrap(True)
        layout.addWidget(self.summary)
        self.message = message_label()
        layout.addWidget(self.message)
        self.receivers: list[str] = []
        self.frame = None
        self.frame_sigma = 0.0
        self._removed: list[list[tuple[int, list[str]]]] = []
        self._updating = False
        self.undo_button.setEnabled(False)
        self.table.itemChanged.connect(lambda *_: self._edited())
        self.use.toggled.connect(lambda *_: self._edited())
        self.add_button.clicked.connect(self._add)
        self.remove_button.clicked.connect(self._remove)
        self.undo_button.clicked.connect(self.undo_remove)
        self.import_button.clicked.connect(self._import)
        self.frame_button.clicked.connect(self.fill_from_frame)

    def set_receivers(self, names, frame=None, frame_sigma: float = 0.0) -> None:
        self.receivers = list(names)
        self.frame = frame
        self.frame_sigma = frame_sigma
        self.frame_button.setEnabled(frame is not None)
        self.frame_button.setToolTip(
            "Fill from the frame's measured coordinates"
            if frame is not None
            else "The frame's coordinates are not known for this source"
        )
        self._edited()

    def rows(self) -> list[list[str]]:
        return [
            [
                self.table.item(r, c).text() if self.table.item(r, c) else ""
                for c in range(len(self.columns))
            ]
            for r in range(self.table.rowCount())
        ]

    def set_rows(self, rows: list[list[str]]) -> None:
        self._updating = True
        try:
            self.table.setRowCount(0)
            for cells in rows:
                self._append(cells)
        finally:
            self._updating = False
        self._edited()

    def _append(self, cells, row: int | None = None) -> None:
        row = self.table.rowCount() if row is None else row
        self.table.insertRow(row)
        for c, text in enumerate(cells):
            item = _number_item(text) if c >= self.numeric_from else QTableWidgetItem(text)
            self.table.setItem(row, c, item)

    def _add(self) -> None:
        self._append(self.blank_row())
        self.table.setCurrentCell(self.table.rowCount() - 1, 0)
        self.table.editItem(self.table.currentItem())

    def _remove(self) -> None:
        rows = sorted({i.row() for i in self.table.selectedIndexes()}, reverse=True)
        if not rows:
            return
        everything = self.rows()
        self._removed.append([(r, everything[r]) for r in rows])
        self._updating = True
        for r in rows:
            self.table.removeRow(r)
        self._updating = False
        self.undo_button.setEnabled(True)
        self._edited()

    def undo_remove(self) -> bool:
        if not self._removed:
            return False
        self._updating = True
        for r, cells in sorted(self._removed.pop()):
            self._append(cells, r)
        self._updating = False
        self.undo_button.setEnabled(bool(self._removed))
        self._edited()
        return True

    def _edited(self) -> None:
        if self._updating:
            return
        _, problems = self.parsed()
        self._mark(problems)
        self.changed.emit()

    def _mark(self, problems: dict[int, str]) -> None:
        self._updating = True
        try:
            for r in range(self.table.rowCount()):
                for c in range(self.table.columnCount()):
                    item = self.table.item(r, c)
                    if item is None:
                        continue
                    bad = r in problems
                    item.setBackground(_BAD_CELL if bad else QColor(current_theme().surface))
                    item.setToolTip(problems.get(r, ""))
        finally:
            self._updating = False
        listed = [f"row {r + 1}: {text}" for r, text in sorted(problems.items())]
        show_message(
            self.message,
            "; ".join(listed[:4]) + (f"; and {len(listed) - 4} more" if len(listed) > 4 else ""),
        )
        good = self.table.rowCount() - len(problems)
        self.summary.setText(
            f"{good} of {self.table.rowCount()} row(s) usable"
            + ("" if self.use.isChecked() else " — not used in the calibration")
        )

    def _index(self, name: str) -> int:
        name = name.strip()
        if name in self.receivers:
            return self.receivers.index(name)
        raise ValueError(f"no receiver is called “{name}”" if name else "the receiver is missing")

    def _import(self) -> None:
        path, _ = QFileDialog.getOpenFileName(
            self, self.title(), "", "Text files (*.csv *.txt);;All files (*)"
        )
        if path:
            unit, ok = QInputDialog.getItem(
                self,
                self.title(),
                "Unit of the file's numbers:",
                ["as the file states", "mm", "m"],
                0,
                False,
            )
            if ok:
                self.import_file(path, None if unit.startswith("as") else unit)

    # subclasses: blank_row, parsed, import_file, fill_from_frame


class DistancesTable(_RowsTable):
    columns = ("From", "To", "Distance (mm)", "σ (mm)")
    numeric_from = 2

    def __init__(self, parent=None):
        super().__init__("Known distances — scale", "Use known distances (distance scheme)", parent)

    def blank_row(self) -> list[str]:
        first = self.receivers[0] if self.receivers else ""
        second = self.receivers[1] if len(self.receivers) > 1 else ""
        return [first, second, "", "0.01"]

    def show_rows(self, rows: list[KnownDistanceRow]) -> None:
        self.set_rows([[r.first, r.second, _number(r.distance), _number(r.sigma)] for r in rows])

    def parsed(self) -> tuple[list[DistanceConstraint], dict[int, str]]:
        constraints, problems, pairs = [], {}, {}
        for r, (first, second, distance, sigma) in enumerate(self.rows()):
            try:
                i, j = self._index(first), self._index(second)
                if i == j:
                    raise ValueError("a distance needs two different receivers")
                d = parse_length(distance, "mm")
                s = parse_length(sigma, "mm") if sigma.strip() else 0.01
                if d <= 0:
                    raise ValueError("the distance must be positive")
                if s <= 0:
                    raise ValueError("σ must be positive")
                key = frozenset((i, j))
                if key in pairs:
                    raise ValueError(f"{first}–{second} is already in row {pairs[key] + 1}")
                pairs[key] = r
            except FieldCalError as error:
                problems[r] = error.message
                continue
            except ValueError as error:
                problems[r] = str(error)
                continue
            constraints.append(DistanceConstraint(i, j, d, s))
        return constraints, problems

    def import_file(self, path: str, unit: str | None = None) -> bool:
        try:
            result = read_known_distances(path, self.receivers, unit=unit)
        except FieldCalError as error:
            show_message(self.message, f"{error.message} {error.hint or ''}".strip())
            return False
        self.show_rows(
            [
                KnownDistanceRow(
                    self.receivers[c.first], self.receivers[c.second], c.distance, c.sigma
                )
                for c in result.distances
            ]
        )
        problems = [str(i) for i in result.report.issues if i.severity != "note"]
        self.summary.setText(result.summary() + (" " + "; ".join(problems[:3]) if problems else ""))
        return True

    def fill_from_frame(self) -> None:
        if self.frame is None:
            return
        try:
            constraints = distances_from_geometry(self.frame, self.frame_sigma)
        except FieldCalError as error:
            show_message(self.message, error.message)
            return
        self.show_rows(
            [
                KnownDistanceRow(
                    self.receivers[c.first], self.receivers[c.second], c.distance, c.sigma
                )
                for c in constraints
            ]
        )


class KnownPointsTable(_RowsTable):
    columns = ("Receiver", "X (mm)", "Y (mm)", "Z (mm)", "σ (mm)")

    def __init__(self, parent=None):
        super().__init__("Known points — datum", "Use known points (coordinate scheme)", parent)
        self.table.horizontalHeaderItem(4).setToolTip(
            "Standard uncertainty of each coordinate; 0 holds the point fixed"
        )

    def blank_row(self) -> list[str]:
        used = {row[0] for row in self.rows()}
        name = next((n for n in self.receivers if n not in used), "")
        return [name, "", "", "", "0"]

    def show_rows(self, rows: list[KnownPointRow]) -> None:
        self.set_rows(
            [[r.receiver, *(_number(v) for v in r.coordinates), _number(r.sigma)] for r in rows]
        )

    def parsed(self) -> tuple[list[KnownPoint], dict[int, str]]:
        points, problems, used = [], {}, {}
        for r, (name, *xyz, sigma) in enumerate(self.rows()):
            try:
                m = self._index(name)
                values = tuple(parse_length(v, "mm") for v in xyz)
                s = parse_length(sigma, "mm") if sigma.strip() else 0.0
                if s < 0:
                    raise ValueError("σ must be 0 (fixed) or positive")
                if m in used:
                    raise ValueError(f"{name} is already in row {used[m] + 1}")
                used[m] = r
            except FieldCalError as error:
                problems[r] = error.message
                continue
            except ValueError as error:
                problems[r] = str(error)
                continue
            points.append(KnownPoint(m, values, s))
        return points, problems

    def import_file(self, path: str, unit: str | None = None) -> bool:
        try:
            points = read_control_points(path, order="PXYZ", unit=unit)
        except FieldCalError as error:
            show_message(self.message, f"{error.message} {error.hint or ''}".strip())
            return False
        rows = [
            KnownPointRow(pid, tuple(float(v) for v in xyz), 0.0)
            for pid, xyz in zip(points.ids, points.coordinates, strict=True)
        ]
        self.show_rows(rows)
        report = points.report
        problems = [str(i) for i in report.issues if i.severity != "note"]
        self.summary.setText(report.summary() + (" " + "; ".join(problems[:3]) if problems else ""))
        return True

    def fill_from_frame(self) -> None:
        if self.frame is None:
            return
        self.show_rows(
            [
                KnownPointRow(name, tuple(float(v) for v in p), self.frame_sigma)
                for name, p in zip(self.receivers, self.frame, strict=True)
            ]
        )


class ConstraintsPanel(QWidget):
    """Known distances and known points side by side."""

    changed = Signal()

    def __init__(self, parent=None):
        super().__init__(parent)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        hint = QLabel(
            "Scale comes from known distances (a frame, scale bars); the frame of the network "
            "from 001's gauge (T1's origin and axis, X towards T2) — or from known points, "
            "which then define it. Use either scheme, or both."
        )
        hint.setWordWrap(True)
        layout.addWidget(hint)
        row = QHBoxLayout()
        self.distances = DistancesTable()
        self.points = KnownPointsTable()
        row.addWidget(self.distances, 1)
        row.addWidget(self.points, 1)
        layout.addLayout(row, 1)
        self.distances.changed.connect(self.changed.emit)
        self.points.changed.connect(self.changed.emit)

    def set_receivers(self, names, frame=None, frame_sigma: float = 0.0) -> None:
        self.distances.set_receivers(names, frame, frame_sigma)
        self.points.set_receivers(names, frame, frame_sigma)

    def constraints(self):
        """(distances, known points, problems) as the calibration will use them."""
        distances, points, problems = [], [], []
        if self.distances.use.isChecked():
            distances, bad = self.distances.parsed()
            problems += [f"known distances, row {r + 1}: {t}" for r, t in sorted(bad.items())]
        if self.points.use.isChecked():
            points, bad = self.points.parsed()
            problems += [f"known points, row {r + 1}: {t}" for r, t in sorted(bad.items())]
        return distances, points, problems

    def scheme(self) -> str:
        d = self.distances.use.isChecked() and self.distances.table.rowCount() > 0
        p = self.points.use.isChecked() and self.points.table.rowCount() > 0
        return {
            (True, True): "known distances and known points",
            (True, False): "known distances (001's gauge)",
            (False, True): "known points (they define the frame)",
        }.get((d, p), "no known distances or points yet")
