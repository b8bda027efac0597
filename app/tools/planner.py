"""Uncertainty planner: how well will this set-up measure, where, and where should the
transmitter stand?

Left, the set-up (one station with the receiver array and its calibration σ, or a network
of stations), the angle noise and the working volume. The map of the expected point error
over that volume is computed on a worker (:mod:`core.uncertainty.maps`) and drawn as a heat
map with the stations marked. Clicking the map, or typing a point, gives the crew's answer
(:func:`core.uncertainty.expect_at`: "expect ± x mm (95 %)"), and the placement tab ranks
candidate stations for a list of target points (:func:`core.uncertainty.rank_placements`).
Nothing is computed in this module.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtGui import QKeySequence, QShortcut
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QFormLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QMainWindow,
    QPushButton,
    QScrollArea,
    QSlider,
    QSplitter,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from app.errors import describe, show_error
from app.theme import current_theme
from app.tools.network_inputs import message_label, show_message
from app.tools.planner_inputs import (
    NoisePanel,
    PlannerSetup,
    SetupPanel,
    TargetsPanel,
    VolumeChoice,
    VolumePanel,
    metres,
)
from app.widgets.fields import QuantityEdit
from app.widgets.look import polish
from app.widgets.plots import HeatMap
from app.widgets.status import set_status
from app.widgets.tables import fill_table, result_table
from app.widgets.task_panel import TaskPanel
from app.workers import TaskRunner
from core.errors import FieldCalError, InputError
from core.uncertainty import (
    PlacementRanking,
    PlanningAnswer,
    UncertaintyMap,
    expect_at,
    network_map,
    rank_placements,
    resection_map,
    upright_stations,
    with_added_station,
)

AXES = "XYZ"


def compute_map(setup: PlannerSetup, volume: VolumeChoice, progress) -> UncertaintyMap:
    """The map for a set-up over a volume (runs on a worker)."""
    if setup.single:
        return resection_map(
            setup.stations[0],
            setup.array,
            volume.grid,
            postures=setup.postures,
            noise=setup.noise,
            array_sigma=setup.array_sigma,
            combination=setup.combination,
            progress=progress,
        )
    return network_map(
        list(setup.stations),
        volume.grid,
        noise=setup.noise,
        station_covariances=setup.station_covariances(),
        progress=progress,
    )


class PlannerWindow(QMainWindow):
    """The uncertainty planner (see the module docstring)."""

    map_ready = Signal(object)  # UncertaintyMap

    def __init__(self, parent=None):
        """Builds the planner window in the order the crew reads it, top to bottom. It is long
        because a layout is: splitting it would scatter one screen over many methods."""
        super().__init__(parent)
        self.setWindowTitle("FieldCal — Uncertainty planner")
        self.runner = TaskRunner(self)
        self.map: UncertaintyMap | None = None
        self.map_setup: PlannerSetup | None = None
        self.map_volume: VolumeChoice | None = None
        self.answer: PlanningAnswer | None = None
        self.ranking: PlacementRanking | None = None
        self.ranking_setup: PlannerSetup | None = None
        self._query_items: list = []

        central = QWidget()
        self.setCentralWidget(central)
        outer = QVBoxLayout(central)
        outer.setContentsMargins(12, 8, 12, 8)
        head = QHBoxLayout()
        title = QLabel("Uncertainty planner")
        title.setObjectName("PageTitle")
        hint = QLabel(
            "How well will this set-up measure, and where? Where should the transmitter stand?"
        )
        hint.setObjectName("PageHint")
        hint.setWordWrap(True)
        head.addWidget(title)
        head.addWidget(hint, 1)
        outer.addLayout(head)
        splitter = QSplitter(Qt.Orientation.Horizontal)
        outer.addWidget(splitter, 1)

        inputs = QWidget()
        column = QVBoxLayout(inputs)
        column.setContentsMargins(0, 0, 6, 0)
        self.setup_panel = SetupPanel()
        self.noise_panel = NoisePanel()
        self.volume_panel = VolumePanel()
        for title_text, panel in (
            ("Set-up", self.setup_panel),
            ("Angle noise", self.noise_panel),
            ("Working volume", self.volume_panel),
        ):
            box = QGroupBox(title_text)
            box_layout = QVBoxLayout(box)
            box_layout.addWidget(panel)
            column.addWidget(box)
        column.addStretch(1)
        scroll = QScrollArea()
        scroll.setWidgetResizable(True)
        scroll.setWidget(inputs)
        scroll.setFrameShape(QScrollArea.Shape.NoFrame)
        scroll.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        scroll.setMinimumWidth(450)
        splitter.addWidget(scroll)

        right = QWidget()
        right_layout = QVBoxLayout(right)
        right_layout.setContentsMargins(6, 0, 0, 0)
        run_row = QHBoxLayout()
        self.compute_button = QPushButton("Compute map (F5)")
        self.compute_button.setObjectName("Primary")
        run_row.addWidget(self.compute_button)
        self.task = TaskPanel(self.runner)
        run_row.addWidget(self.task, 1)
        right_layout.addLayout(run_row)
        self.problem = message_label()
        right_layout.addWidget(self.problem)
        self.tabs = QTabWidget()
        right_layout.addWidget(self.tabs, 1)
        self.tabs.addTab(self._map_tab(), "Map")
        self.tabs.addTab(self._placement_tab(), "Best placement")
        splitter.addWidget(right)
        splitter.setStretchFactor(1, 1)
        splitter.setSizes([470, 870])

        self.compute_button.clicked.connect(self.compute)
        for panel in (self.setup_panel, self.noise_panel, self.volume_panel):
            panel.changed.connect(self._inputs_changed)
        self.setup_panel.mode_buttons.idToggled.connect(
            lambda *_: self.targets.set_mode(self.setup_panel.mode)
        )
        self.validate_timer = QTimer(self)
        self.validate_timer.setSingleShot(True)
        self.validate_timer.setInterval(200)
        self.validate_timer.timeout.connect(self._validate)
        for keys, slot in (
            ("F5", self.compute),
            ("F7", self.rank),
            ("Escape", self.task.cancel),
            ("Ctrl+1", lambda: self.tabs.setCurrentIndex(0)),
            ("Ctrl+2", lambda: self.tabs.setCurrentIndex(1)),
        ):
            QShortcut(QKeySequence(keys), self, activated=slot)
        polish(self)
        polish(self.setup_panel.tx_editor)
        self._inputs_changed()

    # ------------------------------------------------------------------ layout
    def _map_tab(self) -> QWidget:
        tab = QWidget()
        layout = QVBoxLayout(tab)
        layout.setContentsMargins(0, 4, 0, 0)
        row = QHBoxLayout()
        row.addWidget(QLabel("Show"))
        self.quantity = QComboBox()
        row.addWidget(self.quantity)
        self.slice_label = QLabel("Height")
        self.slice = QSlider(Qt.Orientation.Horizontal)
        self.slice.setMinimumWidth(120)
        self.worst = QCheckBox("Worst over all heights")
        row.addWidget(self.slice_label)
        row.addWidget(self.slice, 1)
        row.addWidget(self.worst)
        layout.addLayout(row)
        self.summary = QLabel("Compute a map to see the expected error over the volume.")
        self.summary.setWordWrap(True)
        layout.addWidget(self.summary)
        self.assumptions = QLabel()
        self.assumptions.setObjectName("PageHint")
        self.assumptions.setWordWrap(True)
        layout.addWidget(self.assumptions)
        body = QHBoxLayout()
        layout.addLayout(body, 1)
        self.heatmap = HeatMap("Expected point error", "± mm (95 %)")
        self.heatmap.setMinimumWidth(420)
        body.addWidget(self.heatmap, 3)

        ask = QGroupBox("At a point")
        ask_layout = QVBoxLayout(ask)
        hint = QLabel("Click the map, or type the point and press Enter.")
        hint.setWordWrap(True)
        ask_layout.addWidget(hint)
        fields = QFormLayout()
        self.point_fields = []
        for axis in AXES:
            field = QuantityEdit("length", "m", 3)
            fields.addRow(f"{axis} (m)", field)
            self.point_fields.append(field)
        ask_layout.addLayout(fields)
        self.ask_button = QPushButton("Ask (Enter)")
        ask_layout.addWidget(self.ask_button)
        self.answer_number = QLabel("—")
        self.answer_number.setObjectName("BigNumber")
        ask_layout.addWidget(self.answer_number)
        self.answer_label = QLabel("")
        self.answer_label.setWordWrap(True)
        ask_layout.addWidget(self.answer_label)
        self.answer_details = QLabel()
        self.answer_details.setWordWrap(True)
        ask_layout.addWidget(self.answer_details)
        ask_layout.addStretch(1)
        body.addWidget(ask, 2)

        self.quantity.currentIndexChanged.connect(lambda *_: self._draw())
        self.slice.valueChanged.connect(lambda *_: self._draw())
        self.worst.toggled.connect(lambda *_: self._draw())
        self.ask_button.clicked.connect(self.ask_typed)
        for field in self.point_fields:
            # After the field has read what was typed (editingFinished follows returnPressed).
            field.returnPressed.connect(lambda: QTimer.singleShot(0, self.ask_typed))
        self.heatmap.plot.scene().sigMouseClicked.connect(self._map_clicked)
        self._show_slice_controls(False)
        return tab

    def _placement_tab(self) -> QWidget:
        tab = QWidget()
        layout = QVBoxLayout(tab)
        layout.setContentsMargins(0, 4, 0, 0)
        self.targets = TargetsPanel()
        layout.addWidget(self.targets)
        row = QHBoxLayout()
        row.addWidget(QLabel("Rank by"))
        self.criterion = QComboBox()
        self.criterion.addItem("the worst target", "worst")
        self.criterion.addItem("the mean over the targets", "mean")
        row.addWidget(self.criterion)
        self.rank_button = QPushButton("Rank placements (F7)")
        self.rank_button.setObjectName("Primary")
        row.addWidget(self.rank_button)
        self.use_best = QPushButton("Use the best on the map")
        self.use_best.setEnabled(False)
        row.addWidget(self.use_best)
        row.addStretch(1)
        layout.addLayout(row)
        self.ranking_message = QLabel()
        self.ranking_message.setObjectName("Instruction")
        self.ranking_message.setWordWrap(True)
        self.ranking_message.setVisible(False)
        layout.addWidget(self.ranking_message)
        self.ranking_table = result_table(
            ("Rank", "Candidate", "Targets covered", "Worst ± mm", "Mean ± mm")
        )
        layout.addWidget(self.ranking_table, 1)
        self.rank_button.clicked.connect(self.rank)
        self.use_best.clicked.connect(self.apply_best)
        return tab

    # ------------------------------------------------------------------ inputs
    def preset(self, *, noise=None, array=None, source: str = "") -> None:
        """Start from a known set-up instead of the defaults chosen for real hardware
        (20.6″ per revolution, a 0.05 mm array): e.g. the running demo's
        ``AngleNoise.of_timing(...)`` of its simulator and its project's array file."""
        if noise is not None:
            self.noise_panel.set_noise(noise)
        if array is not None:
            self.setup_panel.set_array(array, source or "the project's array")

    def _inputs_changed(self) -> None:
        self.validate_timer.start()

    def _validate(self) -> bool:
        try:
            setup = self.setup_panel.setup(self.noise_panel.noise())
            volume = self.volume_panel.choice()
        except FieldCalError as error:
            show_message(self.problem, f"{error.message} {error.hint or ''}".strip())
            self.compute_button.setEnabled(False)
            return False
        show_message(self.problem, "")
        self.compute_button.setEnabled(True)
        self._mark_stations(setup, volume)
        return True

    def current(self) -> tuple[PlannerSetup, VolumeChoice]:
        return self.setup_panel.setup(self.noise_panel.noise()), self.volume_panel.choice()

    # ------------------------------------------------------------------ the map
    def compute(self) -> None:
        try:
            setup, volume = self.current()
        except FieldCalError as error:
            show_message(self.problem, f"{error.message} {error.hint or ''}".strip())
            return
        show_message(self.problem, "")
        n = int(np.prod(volume.grid.shape))
        self.task.start(
            lambda report: compute_map(setup, volume, report),
            f"Map of {n:,} points",
            on_done=lambda m: self._map_done(setup, volume, m),
            on_error=lambda e: show_error(self, e, "Uncertainty map"),
        )

    def _map_done(self, setup: PlannerSetup, volume: VolumeChoice, result: UncertaintyMap):
        self.map, self.map_setup, self.map_volume = result, setup, volume
        self.assumptions.setText(f"The map rests on: {result.assumptions}.")
        self.quantity.blockSignals(True)
        self.quantity.clear()
        self.quantity.addItem("± radius holding the point (95 %)", "radius")
        for name in result.component_radius:
            self.quantity.addItem(f"± from {name} alone (95 %)", name)
        self.quantity.addItem("mean distance error (001's ME)", "mean_error")
        self.quantity.blockSignals(False)
        box = volume.shape == "box"
        self._show_slice_controls(box)
        if box:
            self.slice.blockSignals(True)
            self.slice.setRange(0, volume.grid.shape[2] - 1)
            self.slice.setValue(volume.grid.shape[2] // 2)
            self.slice.blockSignals(False)
        s = result.summary()
        covered = s["determined"] / max(s["points"], 1)
        self.summary.setText(
            f"{s['determined']:,} of {s['points']:,} points covered ({covered:.0%}); "
            f"± {s['radius_min']:.2f} to {s['radius_max']:.2f} mm (95 %), median "
            f"{s['radius_median']:.2f} mm. Blank: not covered."
        )
        self._draw()
        self.map_ready.emit(result)

    def _show_slice_controls(self, shown: bool) -> None:
        for widget in (self.slice_label, self.slice, self.worst):
            widget.setVisible(shown)

    def picture(self) -> tuple[np.ndarray, str]:
        """The 2-D field on screen, indexed (first picture axis, second), and its title."""
        m, volume = self.map, self.map_volume
        key = self.quantity.currentData() or "radius"
        if key == "radius":
            values, title = m.radius, "± mm holding the point (95 %)"
        elif key == "mean_error":
            values, title = m.mean_error, "mean distance error, mm"
        else:
            values, title = m.component_radius[key], f"± mm from {key} alone (95 %)"
        if volume.shape != "box":
            return values, title
        if self.worst.isChecked():
            # fmax ignores NaN (not covered) unless every height is NaN.
            return np.fmax.reduce(values, axis=2), f"{title}, worst over all heights"
        k = self.slice.value()
        z = volume.grid.axes[2][k]
        self.slice_label.setText(f"Z = {metres(z)} m")
        return values[:, :, k], f"{title} at Z = {metres(z)} m"

    def _draw(self) -> None:
        if self.map is None:
            return
        values, title = self.picture()
        volume = self.map_volume
        u_axis, v_axis = volume.grid.axes[:2]
        extent = []
        for axis in (u_axis, v_axis):
            step = axis[1] - axis[0] if len(axis) > 1 else 100.0
            extent.append(((axis[0] - step / 2) / 1000, (axis[-1] + step / 2) / 1000))
        a, b = volume.picture_axes
        self.heatmap.set_field(values.T, extent[0], extent[1], AXES[a], AXES[b], units="m")
        finite = values[np.isfinite(values)]
        if finite.size:
            # The colour scale ends at the 98th percentile: a few points at a fan's edge or on
            # a baseline would otherwise wash out the whole picture.
            high = float(np.percentile(finite, 98))
            low = float(finite.min())
            self.heatmap.colorbar.setLevels((low, max(high, low + 1e-6)))
        self.heatmap.plot.setTitle(title, color=current_theme().text)
        self._mark_stations(self.map_setup, volume)

    def _mark_stations(self, setup: PlannerSetup, volume: VolumeChoice) -> None:
        a, b = volume.picture_axes
        points = [(s.translation[a] / 1000, s.translation[b] / 1000) for s in setup.stations]
        self.heatmap.set_markers(points, list(setup.station_names))

    # ------------------------------------------------------------------ one point
    def _map_clicked(self, event) -> None:
        if self.map is None or event.button() != Qt.MouseButton.LeftButton:
            return
        view = self.heatmap.plot.getPlotItem().vb
        position = view.mapSceneToView(event.scenePos())
        self.ask_at_picture(position.x() * 1000, position.y() * 1000)

    def ask_at_picture(self, u_mm: float, v_mm: float) -> None:
        """Ask at a point of the picture (its two axes, mm); the third coordinate is the
        plane's (or the slice's) level."""
        volume = self.map_volume
        point = np.zeros(3)
        a, b = volume.picture_axes
        point[a], point[b] = u_mm, v_mm
        third = ({0, 1, 2} - {a, b}).pop()
        if volume.shape == "box":
            point[third] = volume.grid.axes[2][self.slice.value()]
        else:
            point[third] = volume.fixed
        for field, value in zip(self.point_fields, point, strict=True):
            field.set_value(float(value))
        self.ask(point)

    def ask_typed(self) -> None:
        values = [f.value for f in self.point_fields]
        if any(v is None for v in values):
            self.answer_number.setText("—")
            set_status(self.answer_label, "bad", "Type X, Y and Z of the point in m.")
            return
        self.ask(np.array(values))

    def ask(self, point_mm) -> PlanningAnswer | None:
        try:
            setup = self.setup_panel.setup(self.noise_panel.noise())
            answer = expect_at(setup.layout, point_mm, **setup.options())
        except FieldCalError as error:
            self.answer_number.setText("—")
            set_status(self.answer_label, "bad", f"{error.message} {error.hint or ''}".strip())
            return None
        self.answer = answer
        if answer.determined:
            self.answer_number.setText(f"± {answer.radius:.2f} mm")
            set_status(self.answer_label, "good", answer.message)
            e = answer.expanded
            shares = ", ".join(f"{k} {v:.0%}" for k, v in answer.shares.items())
            self.answer_details.setText(
                f"Per coordinate (95 %): X ± {e[0]:.2f}, Y ± {e[1]:.2f}, Z ± {e[2]:.2f} mm. "
                f"Share of the variance: {shares}."
            )
        else:
            self.answer_number.setText("not covered")
            set_status(self.answer_label, "warn", answer.message)
            self.answer_details.setText("")
        self._mark_query(point_mm)
        return answer

    def _mark_query(self, point_mm) -> None:
        for item in self._query_items:
            self.heatmap.plot.removeItem(item)
        self._query_items = []
        if self.map_volume is None:
            return
        a, b = self.map_volume.picture_axes
        theme = current_theme()
        marker = pg.ScatterPlotItem(
            [point_mm[a] / 1000],
            [point_mm[b] / 1000],
            symbol="+",
            size=26,
            pen=pg.mkPen(theme.text, width=3),
            brush=None,
        )
        self.heatmap.plot.addItem(marker)
        self._query_items.append(marker)

    # ------------------------------------------------------------------ placement
    def rank(self) -> None:
        try:
            setup = self.setup_panel.setup(self.noise_panel.noise())
            _names, targets, _ = self.targets.targets.points()
            cand_names, positions, headings = self.targets.candidates.points(with_heading=True)
            if len(targets) == 0:
                raise InputError("There are no target points.", "Add or import them.")
            if len(positions) == 0:
                raise InputError("There are no candidate placements.", "Add some.")
        except FieldCalError as error:
            set_status(self.ranking_message, "bad", f"{error.message} {error.hint or ''}".strip())
            self.ranking_message.setVisible(True)
            return
        tx = setup.transmitter
        if setup.single:
            candidates = [
                upright_stations(tx, p[None], h)[0]
                for p, h in zip(positions, headings, strict=True)
            ]
            options = setup.options()
        else:
            candidates = [
                with_added_station(setup.stations, tx, p[None], h)[0]
                for p, h in zip(positions, headings, strict=True)
            ]
            options = dict(setup.options())
            options["station_covariances"] = setup.station_covariances(len(setup.stations) + 1)
        criterion = self.criterion.currentData()
        self.ranking_message.setVisible(False)
        self.task.start(
            lambda report: rank_placements(
                candidates,
                targets,
                names=cand_names,
                criterion=criterion,
                **options,
            ),
            f"Ranking {len(candidates)} placements for {len(targets)} targets",
            on_done=lambda r: self._ranked(setup, positions, headings, r),
            on_error=lambda e: self._rank_failed(e),
            reports_progress=False,
        )

    def _ranked(self, setup, positions, headings, ranking: PlacementRanking) -> None:
        self.ranking = ranking
        self.ranking_setup = setup
        self._best = (positions[ranking.best], headings[ranking.best], ranking.names[ranking.best])
        rows, status = [], []
        for row in ranking.table():
            covered = f"{row['covered']} of {row['targets']}"
            rows.append(
                [
                    ("★ " if row["rank"] == 1 else "") + str(row["rank"]),
                    row["name"],
                    covered,
                    f"{row['worst_mm']:.2f}" if np.isfinite(row["worst_mm"]) else "—",
                    f"{row['mean_mm']:.2f}" if np.isfinite(row["mean_mm"]) else "—",
                ]
            )
            status.append("good" if row["rank"] == 1 and row["covered"] == row["targets"] else None)
        fill_table(self.ranking_table, rows, numeric=(0, 3, 4), status=status)
        full = ranking.covered[ranking.best] == ranking.radius.shape[1]
        set_status(self.ranking_message, "good" if full else "warn", ranking.message)
        self.ranking_message.setVisible(True)
        self.use_best.setEnabled(bool(ranking.covered[ranking.best] > 0))

    def _rank_failed(self, error) -> None:
        message, hint = describe(error)
        set_status(self.ranking_message, "bad", f"{message} {hint}".strip())
        self.ranking_message.setVisible(True)

    def apply_best(self) -> None:
        """Put the best candidate into the set-up (as the station, or as one more station
        of the network) and map it."""
        if self.ranking is None:
            return
        position, heading, name = self._best
        row = [name, *(metres(v) for v in position), f"{np.degrees(heading):g}"]
        if self.setup_panel.mode == "single":
            rows = [row]
        else:
            rows = [*self.setup_panel.stations.rows(), row]
        self.setup_panel.set_stations(rows)
        self.tabs.setCurrentIndex(0)
        self.compute()

    def closeEvent(self, event) -> None:  # noqa: N802 (Qt's name)
        self.task.cancel()
        self.runner.cancel_all()
        self.setup_panel.tx_editor.close()
        super().closeEvent(event)
