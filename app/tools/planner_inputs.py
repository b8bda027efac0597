"""The planner's inputs: the set-up (one station with the receiver array, or a network of
stations), the angle noise, and the working volume — each read into core's types and
validated, with what is wrong said where it was typed."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QAbstractItemView,
    QButtonGroup,
    QComboBox,
    QFileDialog,
    QFormLayout,
    QGridLayout,
    QGroupBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QPushButton,
    QRadioButton,
    QSpinBox,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from app.tools.network_inputs import message_label, show_message
from app.widgets.fields import QuantityEdit
from app.widgets.instrument_editors import TransmitterEditor
from core.docking.control_points import read_control_points
from core.errors import FieldCalError, InputError
from core.instruments.array import ReceiverArray
from core.instruments.files import TransmitterFile, read_array_file
from core.instruments.transmitter import Transmitter
from core.network import Station
from core.scenes.seed000 import seed000_array, seed000_transmitter
from core.uncertainty import AngleNoise, MapGrid, upright_stations
from core.uncertainty.maps import axis_values, check_size
from core.units import parse_angle, parse_length


@dataclass(frozen=True, eq=False)
class PlannerSetup:
    """What a prediction rests on, as core takes it.

    ``layout`` is one :class:`Station` (single-station resection with ``array``) or a list
    of stations (a network); ``station_covariances`` (S, 6, 6) or None.
    """

    mode: str  # "single" or "network"
    transmitter: Transmitter
    stations: tuple[Station, ...]
    station_names: tuple[str, ...]
    array: ReceiverArray
    array_sigma: float
    postures: int
    noise: AngleNoise
    station_sigma: tuple[float, float]  # rotation (rad), position (mm)
    # How a point's postures are combined: "weighted" as the program does, or "average"
    # (the plain mean of 000 Table 4, as the papers' tables report).
    combination: str = "weighted"

    @property
    def layout(self):
        return self.stations[0] if self.mode == "single" else list(self.stations)

    @property
    def single(self) -> bool:
        return self.mode == "single"

    def station_covariances(self, count: int | None = None):
        """(S, 6, 6) calibration covariance of the stations (rotation, translation), or None
        when no station calibration uncertainty is given or for a single station."""
        rotation, position = self.station_sigma
        if self.single or (rotation == 0 and position == 0):
            return None
        n = len(self.stations) if count is None else count
        block = np.diag([rotation**2] * 3 + [position**2] * 3)
        return np.repeat(block[None], n, axis=0)

    def options(self) -> dict:
        """Keyword arguments of :func:`core.uncertainty.expect_at` and ``rank_placements``."""
        if self.single:
            return {
                "array": self.array,
                "noise": self.noise,
                "array_sigma": self.array_sigma,
                "postures": self.postures,
                "combination": self.combination,
            }
        return {"noise": self.noise, "station_covariances": self.station_covariances()}


class _PointTable(QTableWidget):
    """Named points in metres (and optionally a heading), typed or imported."""

    def __init__(self, columns, parent=None):
        super().__init__(0, len(columns), parent)
        self.setHorizontalHeaderLabels(list(columns))
        header = self.horizontalHeader()
        header.setSectionResizeMode(QHeaderView.ResizeMode.Stretch)
        header.setSectionResizeMode(0, QHeaderView.ResizeMode.ResizeToContents)
        if columns[-1].startswith("Heading"):
            header.setSectionResizeMode(len(columns) - 1, QHeaderView.ResizeMode.ResizeToContents)
        self.verticalHeader().setVisible(False)
        self.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.removed: list[list[tuple[int, list[str]]]] = []  # for undo

    def rows(self) -> list[list[str]]:
        return [
            [self.item(r, c).text() if self.item(r, c) else "" for c in range(self.columnCount())]
            for r in range(self.rowCount())
        ]

    def set_rows(self, rows) -> None:
        self.blockSignals(True)
        try:
            self.setRowCount(0)
            for cells in rows:
                self.append(cells)
        finally:
            self.blockSignals(False)

    def append(self, cells) -> None:
        r = self.rowCount()
        self.insertRow(r)
        for c, text in enumerate(cells):
            item = QTableWidgetItem(str(text))
            if c > 0:
                item.setTextAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
            self.setItem(r, c, item)

    def remove_selected(self) -> None:
        rows = sorted({i.row() for i in self.selectedIndexes()}, reverse=True)
        if not rows:
            return
        everything = self.rows()
        self.removed.append([(r, everything[r]) for r in rows])
        for r in rows:
            self.removeRow(r)

    def undo_remove(self) -> bool:
        """Put back the rows removed last, where they were."""
        if not self.removed:
            return False
        for r, cells in sorted(self.removed.pop()):
            self.insertRow(r)
            for c, text in enumerate(cells):
                item = QTableWidgetItem(text)
                if c > 0:
                    item.setTextAlignment(
                        Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter
                    )
                self.setItem(r, c, item)
        return True

    def points(self, with_heading: bool = False):
        """(names, (N, 3) mm, headings rad) — raises InputError naming the bad row."""
        names, xyz, headings = [], [], []
        for r, cells in enumerate(self.rows(), start=1):
            name = cells[0].strip() or f"#{r}"
            try:
                p = [parse_length(t, "m") for t in cells[1:4]]
                h = parse_angle(cells[4], "deg") if with_heading and cells[4].strip() else 0.0
            except FieldCalError as error:
                raise InputError(f"Row {r} ({name}): {error.message}", error.hint) from None
            if name in names:
                raise InputError(f"Row {r}: the name {name} is used twice.")
            names.append(name)
            xyz.append(p)
            headings.append(h)
        return names, np.array(xyz, dtype=float).reshape(-1, 3), np.array(headings)


def metres(value_mm: float) -> str:
    text = f"{value_mm / 1000:.3f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


#: The planner's choice of how a point's postures are combined (core.uncertainty's names).
COMBINATION_CHOICES = (
    ("weighted, as the program measures a point", "weighted"),
    ("plain average (000 Table 4's Average)", "average"),
)


class SetupPanel(QWidget):
    """Single station with the receiver array, or a network of stations."""

    changed = Signal()

    def __init__(self, parent=None):
        """Builds the planner's set-up panel in the order the crew reads it, top to bottom.
        It is long because a layout is: splitting it would scatter one screen over many
        methods."""
        super().__init__(parent)
        self.transmitter_info = TransmitterFile(
            seed000_transmitter(), model="000 Table 1", parametrization="normals"
        )
        self.array = seed000_array(position_sigma=0.05)
        self.array_source = "000 Table 2 array (6 receivers)"
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)

        mode_row = QHBoxLayout()
        self.mode_buttons = QButtonGroup(self)
        self.single_button = QRadioButton("One station + array")
        self.network_button = QRadioButton("Network")
        for k, b in enumerate((self.single_button, self.network_button)):
            self.mode_buttons.addButton(b, k)
            mode_row.addWidget(b)
        self.single_button.setChecked(True)
        layout.addLayout(mode_row)

        tx_row = QHBoxLayout()
        self.tx_label = QLabel()
        self.tx_label.setWordWrap(True)
        self.tx_button = QPushButton("Transmitter…")
        tx_row.addWidget(self.tx_label, 1)
        tx_row.addWidget(self.tx_button)
        layout.addLayout(tx_row)

        layout.addWidget(QLabel("Stations (levelled; heading of the strobe from +X)"))
        self.stations = _PointTable(("Name", "X m", "Y m", "Z m", "Heading °"))
        self.stations.setMinimumHeight(100)
        self.stations.setMaximumHeight(140)
        layout.addWidget(self.stations)
        buttons = QHBoxLayout()
        self.add_station = QPushButton("Add station")
        self.remove_station = QPushButton("Remove")
        self.undo_station = QPushButton("Undo")
        self.undo_station.setToolTip("Put back the stations removed last")
        for b in (self.add_station, self.remove_station, self.undo_station):
            buttons.addWidget(b)
        layout.addLayout(buttons)

        self.single_box = QWidget()
        form = QFormLayout(self.single_box)
        form.setContentsMargins(0, 0, 0, 0)
        array_row = QHBoxLayout()
        self.array_label = QLabel()
        self.array_label.setWordWrap(True)
        self.array_button = QPushButton("Array…")
        array_row.addWidget(self.array_label, 1)
        array_row.addWidget(self.array_button)
        form.addRow(array_row)
        self.array_sigma = QuantityEdit("length", "mm", 3)
        self.array_sigma.set_value(self.array.position_sigma)
        form.addRow("Array calibration σ", self.array_sigma)
        self.postures = QSpinBox()
        self.postures.setRange(1, 16)
        self.postures.setValue(4)
        self.postures.setToolTip("Postures of the array held on each point (000 uses four)")
        form.addRow("Postures per point", self.postures)
        self.combination = QComboBox()
        for text, key in COMBINATION_CHOICES:
            self.combination.addItem(text, key)
        form.addRow("Postures combined", self.combination)
        layout.addWidget(self.single_box)

        self.network_box = QWidget()
        form = QFormLayout(self.network_box)
        form.setContentsMargins(0, 0, 0, 0)
        self.station_rotation_sigma = QuantityEdit("angle", "arcsec", 2)
        self.station_rotation_sigma.set_value(0.0)
        self.station_position_sigma = QuantityEdit("length", "mm", 3)
        self.station_position_sigma.set_value(0.0)
        form.addRow("Station calibration σ, attitude", self.station_rotation_sigma)
        form.addRow("Station calibration σ, position", self.station_position_sigma)
        layout.addWidget(self.network_box)
        self.network_box.setVisible(False)

        self.message = message_label()
        layout.addWidget(self.message)

        self.tx_editor = TransmitterEditor()
        self.tx_editor.setWindowTitle("Planner — transmitter model")
        self.tx_editor.setWindowFlag(Qt.WindowType.Window)
        self.tx_editor.resize(820, 620)
        self.tx_editor.transmitter_changed.connect(self._transmitter_edited)

        self.mode_buttons.idToggled.connect(self._mode_picked)
        self.tx_button.clicked.connect(self._edit_transmitter)
        self.array_button.clicked.connect(self._pick_array)
        self.add_station.clicked.connect(self._add_station)
        self.remove_station.clicked.connect(self._remove_station)
        self.undo_station.clicked.connect(
            lambda: self.stations.undo_remove() and self.changed.emit()
        )
        self.stations.itemChanged.connect(lambda *_: self.changed.emit())
        for field in (self.array_sigma, self.station_rotation_sigma, self.station_position_sigma):
            field.value_changed.connect(lambda *_: self.changed.emit())
        self.postures.valueChanged.connect(lambda *_: self.changed.emit())
        self.combination.currentIndexChanged.connect(lambda *_: self.changed.emit())
        self.stations.set_rows([["T1", "0", "0", "0", "0"]])
        self._describe()

    # ---------------------------------------------------------------- editing
    @property
    def mode(self) -> str:
        return "single" if self.single_button.isChecked() else "network"

    def set_mode(self, mode: str) -> None:
        (self.single_button if mode == "single" else self.network_button).setChecked(True)

    def _mode_picked(self, index: int, checked: bool) -> None:
        if not checked:
            return
        single = index == 0
        self.single_box.setVisible(single)
        self.network_box.setVisible(not single)
        if not single and self.stations.rowCount() < 2:
            self.stations.append(["T2", "10", "0", "0", "0"])
        self.changed.emit()

    def set_stations(self, rows) -> None:
        """Rows of (name, x m, y m, z m, heading °)."""
        self.stations.set_rows([[str(v) for v in row] for row in rows])
        self.changed.emit()

    def _add_station(self) -> None:
        n = self.stations.rowCount() + 1
        self.stations.append([f"T{n}", "0", "0", "0", "0"])
        self.changed.emit()

    def _remove_station(self) -> None:
        self.stations.remove_selected()
        self.changed.emit()

    def _edit_transmitter(self) -> None:
        self.tx_editor.set_transmitter(self.transmitter_info, "Planner's transmitter")
        self.tx_editor.show()
        self.tx_editor.raise_()

    def _transmitter_edited(self, info: TransmitterFile) -> None:
        self.transmitter_info = info
        self._describe()
        self.changed.emit()

    def set_transmitter(self, info: TransmitterFile) -> None:
        self._transmitter_edited(info)

    def _pick_array(self) -> None:
        path, _ = QFileDialog.getOpenFileName(
            self, "Receiver array", "", "Array files (*.csv *.txt *.json);;All files (*)"
        )
        if path:
            self.import_array(path)

    def import_array(self, path: str) -> bool:
        try:
            array = read_array_file(path)
        except FieldCalError as error:
            show_message(self.message, str(error))
            return False
        self.set_array(array, Path(path).name)
        return True

    def set_array(self, array: ReceiverArray, source: str) -> None:
        self.array = array
        self.array_source = f"{source} ({len(array)} receivers)"
        if array.position_sigma > 0:
            self.array_sigma.set_value(array.position_sigma)
        show_message(self.message, "")
        self._describe()
        self.changed.emit()

    def _describe(self) -> None:
        info = self.transmitter_info
        limits = info.transmitter.elevation_limits()
        self.tx_label.setText(
            f"Transmitter: {info.model or info.transmitter.name or 'entered'} "
            f"(fans ±{np.degrees(limits.min()):.1f}°)"
        )
        self.array_label.setText(f"Array: {self.array_source}")

    # ---------------------------------------------------------------- reading
    def setup(self, noise: AngleNoise) -> PlannerSetup:
        """The set-up as typed; raises FieldCalError saying what is wrong."""
        tx = self.transmitter_info.transmitter
        names, positions, headings = self.stations.points(with_heading=True)
        single = self.mode == "single"
        if single and len(names) < 1:
            raise InputError("No station is entered.", "Add the transmitter's station.")
        if not single and len(names) < 2:
            raise InputError(
                "A network needs at least two stations.", "Add a station, or plan one station."
            )
        if single:
            names, positions, headings = names[:1], positions[:1], headings[:1]
        stations = tuple(
            upright_stations(tx, p[None], h)[0] for p, h in zip(positions, headings, strict=True)
        )
        array_sigma = self.array_sigma.value
        if array_sigma is None or array_sigma < 0:
            raise InputError("The array calibration σ is not a length ≥ 0.", "Type it in mm.")
        rotation = self.station_rotation_sigma.value
        position = self.station_position_sigma.value
        if rotation is None or position is None or rotation < 0 or position < 0:
            raise InputError("The station calibration σ must be ≥ 0.")
        return PlannerSetup(
            self.mode,
            tx,
            stations,
            tuple(names),
            self.array,
            float(array_sigma),
            self.postures.value(),
            noise,
            (float(rotation), float(position)),
            self.combination.currentData(),
        )


class NoisePanel(QWidget):
    """Angle noise of a reading: σ per revolution, revolutions averaged, floor."""

    changed = Signal()

    def __init__(self, parent=None):
        super().__init__(parent)
        form = QFormLayout(self)
        form.setContentsMargins(0, 0, 0, 0)
        default = AngleNoise()
        self.per_revolution = QuantityEdit("angle", "arcsec", 2)
        self.per_revolution.set_value(default.per_revolution)
        self.revolutions = QSpinBox()
        self.revolutions.setRange(1, 100000)
        self.revolutions.setValue(default.revolutions)
        self.revolutions.setToolTip("50 revolutions per second: 100 is a 2 s capture (003 §6)")
        self.floor = QuantityEdit("angle", "arcsec", 2)
        self.floor.set_value(default.floor)
        self.floor.setToolTip("What does not average away: internal angles, environment")
        form.addRow("Angle σ per revolution", self.per_revolution)
        form.addRow("Revolutions averaged", self.revolutions)
        form.addRow("Floor (does not average)", self.floor)
        self.summary = QLabel()
        self.summary.setWordWrap(True)
        form.addRow(self.summary)
        self.message = message_label()
        form.addRow(self.message)
        for field in (self.per_revolution, self.floor):
            field.value_changed.connect(lambda *_: self._changed())
        self.revolutions.valueChanged.connect(lambda *_: self._changed())
        self._changed()

    def set_noise(self, noise: AngleNoise) -> None:
        """Show ``noise`` (e.g. the running simulator's, ``AngleNoise.of_timing``)."""
        self.per_revolution.set_value(noise.per_revolution)
        self.revolutions.setValue(noise.revolutions)
        self.floor.set_value(noise.floor)
        self._changed()

    def noise(self) -> AngleNoise:
        values = (self.per_revolution.value, self.floor.value)
        if any(v is None for v in values):
            raise InputError("The angle noise is not entered.", "Type σ in arc-seconds, e.g. 20″.")
        return AngleNoise(values[0], self.revolutions.value(), values[1])

    def _changed(self) -> None:
        try:
            noise = self.noise()
        except FieldCalError as error:
            show_message(self.message, error.message)
            self.summary.setText("")
        else:
            show_message(self.message, "")
            self.summary.setText(f"A reading: {noise.describe()}.")
        self.changed.emit()


SHAPES = (
    ("Horizontal plane (Z = …)", "horizontal"),
    ("Vertical plane (Y = …)", "vertical_y"),
    ("Vertical plane (X = …)", "vertical_x"),
    ("Box (slices by height)", "box"),
)
FIXED_AXIS = {"horizontal": 2, "vertical_y": 1, "vertical_x": 0, "box": None}


@dataclass(frozen=True, eq=False)
class VolumeChoice:
    """A grid and how to draw it: the two axes of the picture (indices into x, y, z), the
    third axis's fixed value for a plane."""

    grid: MapGrid
    shape: str
    picture_axes: tuple[int, int]
    fixed: float | None  # mm, for planes


class VolumePanel(QWidget):
    """The working volume: a plane or a box, extents in m, a grid step."""

    changed = Signal()

    def __init__(self, parent=None):
        super().__init__(parent)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.shape = QComboBox()
        for text, key in SHAPES:
            self.shape.addItem(text, key)
        layout.addWidget(self.shape)
        grid = QGridLayout()
        grid.addWidget(QLabel("<b>m</b>"), 0, 0)
        self.from_label = QLabel("<b>from</b>")
        grid.addWidget(self.from_label, 0, 1)
        grid.addWidget(QLabel("<b>to</b>"), 0, 2)
        self.extents: list[tuple[QuantityEdit, QuantityEdit]] = []
        defaults = ((-12000, 12000), (-12000, 12000), (-1130, 1000))
        self.axis_labels = []
        for r, (axis, (low, high)) in enumerate(zip("XYZ", defaults, strict=True), start=1):
            label = QLabel(axis)
            grid.addWidget(label, r, 0)
            self.axis_labels.append(label)
            pair = (QuantityEdit("length", "m", 3), QuantityEdit("length", "m", 3))
            pair[0].set_value(low)
            pair[1].set_value(high)
            for c, field in enumerate(pair, start=1):
                field.setMinimumWidth(90)
                grid.addWidget(field, r, c)
                field.value_changed.connect(lambda *_: self.changed.emit())
            self.extents.append(pair)
        grid.addWidget(QLabel("Grid step"), 4, 0)
        self.step = QuantityEdit("length", "m", 3)
        self.step.set_value(250.0)
        self.step.value_changed.connect(lambda *_: self.changed.emit())
        grid.addWidget(self.step, 4, 1)
        self.count = QLabel()
        grid.addWidget(self.count, 4, 2)
        layout.addLayout(grid)
        self.message = message_label()
        layout.addWidget(self.message)
        self.shape.currentIndexChanged.connect(lambda *_: self._shape_picked())
        self._shape_picked()

    def set_volume(self, shape: str, extents_mm, step_mm: float) -> None:
        self.shape.setCurrentIndex([k for _, k in SHAPES].index(shape))
        for (low, high), (a, b) in zip(extents_mm, self.extents, strict=True):
            a.set_value(low)
            b.set_value(high)
        self.step.set_value(step_mm)
        self._shape_picked()

    def _shape_picked(self) -> None:
        key = self.shape.currentData()
        fixed = FIXED_AXIS[key]
        for k, (label, (_, high)) in enumerate(zip(self.axis_labels, self.extents, strict=True)):
            high.setEnabled(k != fixed)
            label.setText(f"{'XYZ'[k]} {'at' if k == fixed else ''}".strip())
        self.changed.emit()

    def choice(self) -> VolumeChoice:
        """The grid as typed; raises FieldCalError saying what is wrong."""
        key = self.shape.currentData()
        fixed = FIXED_AXIS[key]
        step = self.step.value
        if step is None:
            raise InputError("The grid step is not a length.", "Type it in m, e.g. 0.25.")
        values = []
        for k, (low, high) in enumerate(self.extents):
            a, b = low.value, high.value
            if a is None or (b is None and k != fixed):
                raise InputError(f"The {'XYZ'[k]} extent is not a length.", "Type it in m.")
            values.append(np.array([a]) if k == fixed else axis_values(a, b, step, "XYZ"[k]))
        # Count before building: a mistyped step must not allocate the grid first.
        n = check_size(tuple(len(v) for v in values))
        x, y, z = values
        if key == "horizontal":
            grid, axes = MapGrid.horizontal(z[0], x, y), (0, 1)
        elif key == "vertical_y":
            grid, axes = MapGrid.vertical(y[0], x, z), (0, 2)
        elif key == "vertical_x":
            grid = MapGrid.plane((x[0], 0, 0), (0, 1, 0), (0, 0, 1), y, z, names=("y", "z"))
            axes = (1, 2)
        else:
            grid, axes = MapGrid.box(x, y, z), (0, 1)
        self.count.setText(f"{' × '.join(str(s) for s in grid.shape)} = {n:,} points")
        return VolumeChoice(grid, key, axes, None if fixed is None else float(values[fixed][0]))


class TargetsPanel(QWidget):
    """Target points and candidate placements for the ranking."""

    changed = Signal()

    def __init__(self, parent=None):
        super().__init__(parent)
        layout = QHBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        targets = QGroupBox("Target points")
        column = QVBoxLayout(targets)
        self.targets = _PointTable(("Name", "X m", "Y m", "Z m"))
        self.targets.setMaximumHeight(190)
        column.addWidget(self.targets)
        row = QHBoxLayout()
        self.add_target = QPushButton("Add")
        self.remove_target = QPushButton("Remove")
        self.undo_target = QPushButton("Undo")
        self.import_targets = QPushButton("Import…")
        for b in (self.add_target, self.remove_target, self.undo_target, self.import_targets):
            row.addWidget(b)
        column.addLayout(row)
        self.targets_message = message_label()
        column.addWidget(self.targets_message)
        layout.addWidget(targets, 1)
        candidates = QGroupBox("Candidate placements")
        column = QVBoxLayout(candidates)
        self.candidate_hint = QLabel()
        self.candidate_hint.setWordWrap(True)
        column.addWidget(self.candidate_hint)
        self.candidates = _PointTable(("Name", "X m", "Y m", "Z m", "Heading °"))
        self.candidates.setMaximumHeight(160)
        column.addWidget(self.candidates)
        row = QHBoxLayout()
        self.add_candidate = QPushButton("Add")
        self.remove_candidate = QPushButton("Remove")
        self.undo_candidate = QPushButton("Undo")
        for b in (self.add_candidate, self.remove_candidate, self.undo_candidate):
            row.addWidget(b)
        column.addLayout(row)
        layout.addWidget(candidates, 1)
        self.add_target.clicked.connect(
            lambda: self.targets.append([f"P{self.targets.rowCount() + 1}", "0", "0", "0"])
        )
        self.remove_target.clicked.connect(self.targets.remove_selected)
        self.undo_target.clicked.connect(self.targets.undo_remove)
        self.import_targets.clicked.connect(self._import)
        self.add_candidate.clicked.connect(
            lambda: self.candidates.append(
                [f"C{self.candidates.rowCount() + 1}", "0", "0", "0", "0"]
            )
        )
        self.remove_candidate.clicked.connect(self.candidates.remove_selected)
        self.undo_candidate.clicked.connect(self.candidates.undo_remove)
        self.set_mode("single")

    def set_mode(self, mode: str) -> None:
        self.candidate_hint.setText(
            "Each candidate is where the one transmitter could stand."
            if mode == "single"
            else "Each candidate is one more station added to the network above."
        )

    def _import(self) -> None:
        path, _ = QFileDialog.getOpenFileName(
            self, "Target points", "", "Point files (*.csv *.txt *.gsi);;All files (*)"
        )
        if path:
            self.import_file(path)

    def import_file(self, path: str, unit: str | None = None) -> bool:
        """Targets from a control-point file (point ID, X, Y, Z)."""
        try:
            points = read_control_points(path, order="PXYZ", unit=unit)
        except FieldCalError as error:
            show_message(self.targets_message, str(error))
            return False
        self.targets.set_rows(
            [
                [pid, *(metres(v) for v in xyz)]
                for pid, xyz in zip(points.ids, points.coordinates, strict=True)
            ]
        )
        issues = [str(i) for i in points.report.issues if i.severity != "note"]
        show_message(
            self.targets_message,
            points.report.summary() + (" " + "; ".join(issues[:3]) if issues else ""),
            "⚠" if issues or points.report.assumed else "✔",
        )
        return True
