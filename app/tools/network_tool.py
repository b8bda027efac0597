"""Network calibration tool: two or more transmitters calibrated together on a frame.

The crew works left to right: the transmitters' internal parameters (and which of them to
estimate), the observations (a live capture of the frame from every transmitter, or a
simulated scene for training), the scale and datum (known distances, known points). The
panel on the right always shows whether that set-up is determined
(:func:`core.network.check_determinacy` — and what to add when it is not), solves it on a
worker with progress and Cancel (:func:`core.network.calibrate_network`, LM or PSO), and
hands the result to the project. Nothing is computed in this module.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtGui import QKeySequence, QShortcut
from PySide6.QtWidgets import (
    QButtonGroup,
    QCheckBox,
    QComboBox,
    QDoubleSpinBox,
    QFormLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QMainWindow,
    QPushButton,
    QRadioButton,
    QScrollArea,
    QSpinBox,
    QSplitter,
    QStackedWidget,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from app.device import DeviceController
from app.errors import describe, show_error
from app.tools import network_sources as sources
from app.tools.network_capture import FrameCapture, FrameCaptureResult
from app.tools.network_inputs import ConstraintsPanel, TransmittersPanel
from app.tools.network_result import NetworkResultView
from app.tools.network_sources import NetworkObservations
from app.widgets.fields import QuantityEdit
from app.widgets.instrument_editors import ArrayEditor
from app.widgets.look import polish
from app.widgets.status import set_status
from app.widgets.tables import fill_table, result_table
from app.widgets.task_panel import TaskPanel
from app.workers import TaskRunner
from core.errors import FieldCalError, InputError
from core.instruments.files import TransmitterFile
from core.network import (
    Determinacy,
    NetworkCalibration,
    NetworkProblem,
    SwarmSettings,
    calibrate_network,
    check_determinacy,
    network_problem,
)
from core.station.resection import DEFAULT_SIGMA
from core.units import DisplayUnits, format_angle

ALGORITHMS = (
    ("LM, angle residuals (best)", {"algorithm": "lm", "form": "angle"}),
    ("LM, 001's plane residuals", {"algorithm": "lm", "form": "paper"}),
    ("PSO, 001's particle swarm", {"algorithm": "pso"}),
)


@dataclass(frozen=True, eq=False)
class NetworkToolResult:
    """What the tool hands to the project: the problem as solved, the options of
    :func:`calibrate_network` (``core.project.NetworkSettings``), the calibration, and the
    live capture's raw events when the angles came from one."""

    problem: NetworkProblem
    options: dict
    calibration: NetworkCalibration
    capture: FrameCaptureResult | None
    label: str


class NetworkCalibrationWindow(QMainWindow):
    """The network calibration tool (see the module docstring).

    Args:
        device: the main window's receiver connection (None: live capture unavailable).
        store_result: called with a :class:`NetworkToolResult` when the crew stores the
            calibration in the project (None: no project open; the button says so). It may
            raise a :class:`FieldCalError`, which is shown.
        units: the project's display units.
        transmitter: internal parameters to assume for live transmitters (the project's).
        frame: the calibration frame's receivers for live capture (positions in the frame,
            names) and their channels; default the built-in simulator's array.
    """

    result_ready = Signal(object)  # NetworkCalibration

    def __init__(
        self,
        device: DeviceController | None = None,
        store_result: Callable[[NetworkToolResult], object] | None = None,
        *,
        units: DisplayUnits | None = None,
        transmitter: TransmitterFile | None = None,
        frame=None,
        parent=None,
    ):
        super().__init__(parent)
        self.setWindowTitle("FieldCal — Network calibration")
        self.device = device
        self.store_result = store_result
        self.units = units or DisplayUnits()
        self.default_transmitter = transmitter
        self.runner = TaskRunner(self)
        self.observations: NetworkObservations | None = None
        self.problem: NetworkProblem | None = None
        self.determinacy: Determinacy | None = None
        self.calibration: NetworkCalibration | None = None
        self.solved_problem: NetworkProblem | None = None
        self.solved_options: dict = {}
        self._check_generation = 0
        self._checked_generation = -1

        central = QWidget()
        self.setCentralWidget(central)
        outer = QVBoxLayout(central)
        outer.setContentsMargins(12, 8, 12, 8)
        title = QLabel("Network calibration")
        title.setObjectName("PageTitle")
        self.data_label = QLabel("No observations yet: capture the frame or load a scene.")
        self.data_label.setObjectName("PageHint")
        self.data_label.setWordWrap(True)
        head = QHBoxLayout()
        head.addWidget(title)
        head.addWidget(self.data_label, 1)
        outer.addLayout(head)

        splitter = QSplitter(Qt.Orientation.Horizontal)
        outer.addWidget(splitter, 1)
        self.tabs = QTabWidget()
        splitter.addWidget(self.tabs)
        self.transmitters = TransmittersPanel(self.units.angle)
        self.tabs.addTab(self.transmitters, "1 Transmitters")
        self.tabs.addTab(self._observations_tab(frame), "2 Observations")
        self.constraints = ConstraintsPanel()
        self.tabs.addTab(self.constraints, "3 Scale and datum")
        self.result_view = NetworkResultView(self.units)
        self.tabs.addTab(self.result_view, "4 Result")
        side = QScrollArea()
        side.setWidgetResizable(True)
        side.setWidget(self._solve_panel())
        side.setMinimumWidth(340)
        side.setFrameShape(QScrollArea.Shape.NoFrame)
        side.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        splitter.addWidget(side)
        splitter.setStretchFactor(0, 3)
        splitter.setStretchFactor(1, 1)
        splitter.setSizes([1000, 340])

        self.check_timer = QTimer(self)
        self.check_timer.setSingleShot(True)
        self.check_timer.setInterval(250)
        self.check_timer.timeout.connect(self._check)
        self.transmitters.changed.connect(self._inputs_changed)
        self.constraints.changed.connect(self._inputs_changed)
        self._shortcuts()
        polish(self)
        polish(self.frame_editor)
        self._refresh_live()
        self._inputs_changed()

    # ------------------------------------------------------------------ layout
    def _observations_tab(self, frame) -> QWidget:
        tab = QWidget()
        row = QHBoxLayout(tab)
        row.setContentsMargins(0, 4, 0, 0)
        left = QVBoxLayout()
        row.addLayout(left, 2)

        source_box = QGroupBox("Where the angles come from")
        source = QVBoxLayout(source_box)
        self.source_buttons = QButtonGroup(self)
        self.source_stack = QStackedWidget()
        for k, text in enumerate(
            (
                "Live: capture the frame from every transmitter",
                "Simulated 001 Table I scene (training, demo)",
                "Simulated hall with scale bars (training)",
            )
        ):
            button = QRadioButton(text)
            self.source_buttons.addButton(button, k)
            source.addWidget(button)
        source.addWidget(self.source_stack, 1)
        left.addWidget(source_box, 1)

        for source in (self._live_source(frame), self._table_i_source(), self._hall_source()):
            self.source_stack.addWidget(source)
        left.addWidget(self._sigma_box())

        right = QVBoxLayout()
        row.addLayout(right, 3)
        right.addWidget(QLabel("<b>Averaged scan angles</b> (° of the head's turn; — not seen)"))
        self.angles_table = result_table(("Receiver", "Seen by"))
        right.addWidget(self.angles_table, 1)

        self.source_buttons.idToggled.connect(self._source_picked)
        self.capture_button.clicked.connect(self.capture)
        self.capture_cancel.clicked.connect(self.cancel_capture)
        self.frame_button.clicked.connect(self._edit_frame)
        self.t1_button.clicked.connect(self.load_table_i)
        self.hall_button.clicked.connect(self.load_hall)
        self.sigma.value_changed.connect(lambda *_: self._inputs_changed())
        self.use_capture_sigma.toggled.connect(lambda *_: self._inputs_changed())
        self.frame_capture = FrameCapture(self.device, self.runner, self)
        self.frame_capture.progressed.connect(self._capture_progressed)
        self.frame_capture.finished.connect(self._captured)
        self.frame_capture.failed.connect(self._capture_failed)
        if self.device is not None:
            self.device.state_changed.connect(lambda *_: self._refresh_live())
        self.source_buttons.button(0 if self.device is not None else 1).setChecked(True)
        return tab

    def _live_source(self, frame) -> QWidget:
        """The live capture: duration, capture and stop, what each transmitter saw, the frame."""
        live = QWidget()
        live_layout = QVBoxLayout(live)
        live_layout.setContentsMargins(0, 0, 0, 0)
        self.live_message = QLabel()
        self.live_message.setObjectName("InlineWarning")
        self.live_message.setWordWrap(True)
        live_layout.addWidget(self.live_message)
        form = QFormLayout()
        self.capture_seconds = QDoubleSpinBox()
        self.capture_seconds.setRange(0.5, 60.0)
        self.capture_seconds.setValue(2.0)
        self.capture_seconds.setSuffix(" s")
        self.capture_seconds.setDecimals(1)
        form.addRow("Capture for", self.capture_seconds)
        live_layout.addLayout(form)
        capture_row = QHBoxLayout()
        self.capture_button = QPushButton("Capture frame (F6)")
        self.capture_button.setObjectName("Primary")
        self.capture_cancel = QPushButton("Stop")
        self.capture_cancel.setObjectName("Danger")
        self.capture_cancel.setVisible(False)
        capture_row.addWidget(self.capture_button, 1)
        capture_row.addWidget(self.capture_cancel)
        live_layout.addLayout(capture_row)
        self.capture_table = result_table(("Transmitter", "Captured", "Receivers"), True)
        self.capture_table.setMaximumHeight(170)
        live_layout.addWidget(self.capture_table)
        self.frame_button = QPushButton("Frame receivers and channels…")
        live_layout.addWidget(self.frame_button)
        self.frame_editor = ArrayEditor()
        self.frame_editor.setWindowTitle("Calibration frame — receivers, channels, coordinates")
        self.frame_editor.setWindowFlag(Qt.WindowType.Window)
        self.frame_editor.resize(1000, 560)
        self._initial_frame(frame)
        return live

    def _table_i_source(self) -> QWidget:
        """001's Table I scene: its constant and random angle errors and the seed."""
        table1 = QWidget()
        form = QFormLayout(table1)
        self.t1_constant = QDoubleSpinBox()
        self.t1_constant.setRange(-100, 100)
        self.t1_constant.setValue(15.0)
        self.t1_constant.setSuffix(" ″")
        self.t1_random = QDoubleSpinBox()
        self.t1_random.setRange(0, 100)
        self.t1_random.setValue(5.0)
        self.t1_random.setSuffix(" ″")
        self.t1_distribution = QComboBox()
        self.t1_distribution.addItem("× rand (uniform 0–1, §V.A.3)", "uniform")
        self.t1_distribution.addItem("× randn (normal)", "normal")
        self.t1_seed = QSpinBox()
        self.t1_seed.setRange(0, 999999)
        form.addRow("Constant error", self.t1_constant)
        form.addRow("Random error", self.t1_random)
        form.addRow("Random draw", self.t1_distribution)
        form.addRow("Seed", self.t1_seed)
        self.t1_button = QPushButton("Load Table I scene")
        self.t1_button.setObjectName("Primary")
        form.addRow(self.t1_button)
        return table1

    def _hall_source(self) -> QWidget:
        """A simulated hall with scale bars: transmitters, bars, noise and the seed."""
        hall = QWidget()
        form = QFormLayout(hall)
        self.hall_transmitters = QSpinBox()
        self.hall_transmitters.setRange(2, 8)
        self.hall_transmitters.setValue(4)
        self.hall_bars = QSpinBox()
        self.hall_bars.setRange(4, 100)
        self.hall_bars.setValue(20)
        self.hall_noise = QDoubleSpinBox()
        self.hall_noise.setRange(0.0, 50.0)
        self.hall_noise.setValue(2.0)
        self.hall_noise.setSuffix(" ″")
        self.hall_seed = QSpinBox()
        self.hall_seed.setRange(0, 999999)
        self.hall_seed.setValue(7)
        form.addRow("Transmitters", self.hall_transmitters)
        form.addRow("Scale bars (1 m)", self.hall_bars)
        form.addRow("Angle noise σ", self.hall_noise)
        form.addRow("Seed", self.hall_seed)
        self.hall_button = QPushButton("Load hall scene")
        self.hall_button.setObjectName("Primary")
        form.addRow(self.hall_button)
        return hall

    def _sigma_box(self) -> QWidget:
        """The a-priori angle σ, or each angle's standard error from the capture."""
        sigma_box = QGroupBox("Angle uncertainty")
        sigma_form = QFormLayout(sigma_box)
        self.sigma_message = QLabel()
        self.sigma_message.setObjectName("InlineError")
        self.sigma_message.setWordWrap(True)
        self.sigma_message.setVisible(False)
        self.sigma = QuantityEdit("angle", "arcsec", 2, message_label=self.sigma_message)
        self.sigma.set_value(DEFAULT_SIGMA)
        self.use_capture_sigma = QCheckBox("Use each angle's standard error from the capture")
        self.use_capture_sigma.setChecked(True)
        sigma_form.addRow("A-priori σ of an angle", self.sigma)
        sigma_form.addRow(self.use_capture_sigma)
        sigma_form.addRow(self.sigma_message)
        return sigma_box

    def _solve_panel(self) -> QWidget:
        panel = QWidget()
        layout = QVBoxLayout(panel)
        layout.setContentsMargins(8, 0, 0, 0)
        heading = QLabel("Check and solve")
        heading.setObjectName("PageTitle")
        layout.addWidget(heading)
        self.scheme_label = QLabel()
        self.scheme_label.setWordWrap(True)
        layout.addWidget(self.scheme_label)
        form = QFormLayout()
        form.setRowWrapPolicy(QFormLayout.RowWrapPolicy.WrapAllRows)
        self.algorithm = QComboBox()
        for text, _ in ALGORITHMS:
            self.algorithm.addItem(text)
        form.addRow("Solver", self.algorithm)
        self.seed = QSpinBox()
        self.seed.setRange(0, 999999)
        self.seed.setToolTip(
            f"The swarm's random seed; it has {SwarmSettings().particles} particles and runs "
            f"at most {SwarmSettings().max_generations} generations."
        )
        form.addRow("PSO seed", self.seed)
        self.max_evaluations = QSpinBox()
        self.max_evaluations.setRange(20, 100000)
        self.max_evaluations.setValue(200)
        self.max_evaluations.setToolTip(
            "LM stops with a message when it needs more residual evaluations than this; a weak "
            "set-up (internal parameters from a small frame) may need thousands."
        )
        form.addRow("LM evaluations at most", self.max_evaluations)
        self.solver_form = form
        layout.addLayout(form)
        self.allow_weak = QCheckBox("Solve a weak set-up too")
        self.allow_weak.setToolTip(
            "Some parameter's a-priori σ is beyond practical use; the result's covariance "
            "will show how loose it is."
        )
        layout.addWidget(self.allow_weak)

        box = QGroupBox("Is the set-up determined?")
        column = QVBoxLayout(box)
        self.verdict = QLabel()
        self.verdict.setWordWrap(True)
        column.addWidget(self.verdict)
        self.counts = QLabel()
        self.counts.setWordWrap(True)
        column.addWidget(self.counts)
        self.advice = QLabel()
        self.advice.setWordWrap(True)
        self.advice.setObjectName("InlineWarning")
        column.addWidget(self.advice)
        layout.addWidget(box)

        self.solve_button = QPushButton("Solve (Ctrl+Enter)")
        self.solve_button.setObjectName("Primary")
        layout.addWidget(self.solve_button)
        self.task = TaskPanel(self.runner)
        layout.addWidget(self.task)
        self.store_button = QPushButton("Store in project")
        self.stored_label = QLabel()
        self.stored_label.setWordWrap(True)
        layout.addWidget(self.store_button)
        layout.addWidget(self.stored_label)
        layout.addStretch(1)

        self.algorithm.currentIndexChanged.connect(lambda *_: self._algorithm_picked())
        self.allow_weak.toggled.connect(lambda *_: self._update_solve_button())
        self.solve_button.clicked.connect(self.solve)
        self.store_button.clicked.connect(self.store)
        self.task.busy_changed.connect(lambda *_: self._update_solve_button())
        self._algorithm_picked()
        return panel

    def _shortcuts(self) -> None:
        for keys in ("Ctrl+Return", "Ctrl+Enter", "F5"):
            QShortcut(QKeySequence(keys), self, activated=self.solve)
        QShortcut(QKeySequence("Escape"), self, activated=self.cancel)
        QShortcut(QKeySequence("F6"), self, activated=self.capture)
        for k in range(4):
            QShortcut(
                QKeySequence(f"Ctrl+{k + 1}"),
                self,
                activated=lambda k=k: self.tabs.setCurrentIndex(k),
            )

    def _initial_frame(self, frame) -> None:
        if frame is None and self.device is not None and self.device.simulator is not None:
            scene = self.device.simulator.scene
            frame = (scene.array, scene.receiver_ids)
        if frame is not None:
            array, ids = frame
            self.frame_editor.set_array(array, ids)

    # ------------------------------------------------------------------ sources
    def _source_picked(self, index: int, checked: bool) -> None:
        if checked:
            self.source_stack.setCurrentIndex(index)
            self.use_capture_sigma.setEnabled(index == 0)

    def _refresh_live(self) -> None:
        reason = self.frame_capture.unavailable_reason()
        self.live_message.setText(f"⚠ {reason}" if reason else "")
        self.live_message.setVisible(bool(reason))
        self.capture_button.setEnabled(not reason and not self.frame_capture.active)

    def _edit_frame(self) -> None:
        self.frame_editor.show()
        self.frame_editor.raise_()

    def load_table_i(self) -> None:
        self.set_observations(
            sources.table_i_scene(
                constant_arcsec=self.t1_constant.value(),
                random_arcsec=self.t1_random.value(),
                distribution=self.t1_distribution.currentData(),
                seed=self.t1_seed.value(),
            )
        )

    def load_hall(self) -> None:
        self.set_observations(
            sources.hall_scene(
                transmitters=self.hall_transmitters.value(),
                bars=self.hall_bars.value(),
                noise_arcsec=self.hall_noise.value(),
                seed=self.hall_seed.value(),
            )
        )

    def capture(self) -> None:
        if self.frame_capture.active:
            return
        self.source_buttons.button(0).setChecked(True)
        frame = self.frame_editor
        if frame.array is None:
            show_error(
                self,
                InputError(
                    "The calibration frame's receivers are not defined.",
                    "Open “Frame receivers and channels…” and enter or import them.",
                ),
            )
            return
        self.capture_table.setRowCount(0)
        self.capture_button.setEnabled(False)
        self.capture_cancel.setVisible(True)
        self.frame_capture.start(
            frame.receiver_ids, frame.array.names, duration_s=self.capture_seconds.value()
        )
        if not self.frame_capture.active:  # refused at once (not connected)
            self.capture_cancel.setVisible(False)
            self._refresh_live()

    def cancel_capture(self) -> None:
        self.frame_capture.cancel()
        self.capture_cancel.setVisible(False)
        self._refresh_live()

    def _capture_progressed(self, rows) -> None:
        fill_table(
            self.capture_table,
            [
                [
                    f"T{r.transmitter_id}",
                    f"{'✔' if r.complete else '…'} {r.elapsed_s:.1f} / {r.duration_s:.1f} s",
                    f"{r.receivers_usable} of {r.receivers_total}",
                ]
                for r in rows
            ],
            status=["good" if r.receivers_usable == r.receivers_total else "warn" for r in rows],
        )

    def _captured(self, result: FrameCaptureResult) -> None:
        self.capture_cancel.setVisible(False)
        self._refresh_live()
        try:
            observations = sources.captured(
                result, self.frame_editor.array, self._nominal_for(result.transmitter_ids)
            )
        except FieldCalError as error:
            show_error(self, error)
            return
        self.set_observations(observations)

    def _capture_failed(self, error) -> None:
        self.capture_cancel.setVisible(False)
        self._refresh_live()
        show_error(self, error)

    def _nominal_for(self, ids) -> dict[int, TransmitterFile | None]:
        """Internal parameters to start from for live transmitters: the ones the crew
        entered here before, else the project's, else the simulator's own model."""
        known = {}
        if self.observations is not None:
            for tx, info in zip(
                self.observations.transmitter_ids, self.transmitters.files, strict=False
            ):
                if self.observations.source == "live" and info is not None:
                    known[tx] = info
        simulated = {}
        if self.device is not None and self.device.simulator is not None:
            for t in self.device.simulator.scene.transmitters:
                simulated[t.transmitter_id] = TransmitterFile(
                    t.model,
                    model="built-in simulator",
                    serial=f"T{t.transmitter_id}",
                    parametrization="normals",
                )
        return {tx: known.get(tx) or self.default_transmitter or simulated.get(tx) for tx in ids}

    def set_observations(self, observations: NetworkObservations) -> None:
        """Show a new set of observations and start over with its transmitters and frame."""
        previous = self.observations
        self.observations = observations
        self.data_label.setText(observations.description)
        self.transmitters.set_transmitters(
            observations.transmitter_names, observations.nominal, estimated=()
        )
        self.constraints.set_receivers(
            observations.receiver_names, observations.frame, observations.frame_sigma
        )
        # The same frame captured again keeps the distances and points the crew entered.
        same_frame = (
            previous is not None
            and previous.receiver_names == observations.receiver_names
            and not observations.distances
            and not observations.known_points
        )
        if not same_frame:
            self.constraints.distances.show_rows(list(observations.distances))
            self.constraints.points.show_rows(list(observations.known_points))
            has_points = bool(observations.known_points)
            self.constraints.distances.use.setChecked(
                bool(observations.distances) or not has_points
            )
            self.constraints.points.use.setChecked(has_points and not observations.distances)
        self.use_capture_sigma.setEnabled(observations.standard_errors is not None)
        self._show_angles()
        self.result_view.clear()
        self.calibration = None
        self._inputs_changed()

    def _show_angles(self) -> None:
        obs = self.observations
        names = obs.transmitter_names
        columns = ["Receiver", "Seen by"]
        for name in names:
            columns += [f"{name} θ1", f"{name} θ2"]
        self.angles_table.setColumnCount(len(columns))
        self.angles_table.setHorizontalHeaderLabels(columns)
        seen = obs.seen_by()
        rows = []
        status = []
        for m, receiver in enumerate(obs.receiver_names):
            cells = [receiver, f"{seen[m]} of {len(names)}"]
            for k in range(len(names)):
                for j in range(2):
                    theta = obs.angles[k, m, j]
                    cells.append(format_angle(theta, "deg", 5) if np.isfinite(theta) else "—")
            rows.append(cells)
            status.append(None if seen[m] >= 2 else "warn")
        fill_table(self.angles_table, rows, numeric=tuple(range(1, len(columns))), status=status)

    # ------------------------------------------------------------------ checking
    def _algorithm_picked(self) -> None:
        pso = ALGORITHMS[self.algorithm.currentIndex()][1]["algorithm"] == "pso"
        for widget, shown in ((self.seed, pso), (self.max_evaluations, not pso)):
            widget.setVisible(shown)
            self.solver_form.labelForField(widget).setVisible(shown)

    def _inputs_changed(self) -> None:
        self._check_generation += 1
        self.determinacy = None
        self.problem = None
        self.scheme_label.setText(f"Scheme: {self.constraints.scheme()}.")
        set_status(self.verdict, "idle", "Checking the set-up…")
        self.counts.setText("")
        self.advice.setText("")
        self._update_solve_button()
        self.check_timer.start()

    def build_problem(self) -> NetworkProblem:
        """The problem the current inputs describe (raises FieldCalError saying what is
        missing or wrong, and where to fix it)."""
        obs = self.observations
        if obs is None:
            raise InputError(
                "There are no observations yet.",
                "Capture the frame live or load a simulated scene on the Observations tab.",
            )
        missing = self.transmitters.missing()
        if missing:
            raise InputError(
                f"The internal parameters of {', '.join(missing)} are not entered.",
                "Enter or import them on the Transmitters tab.",
            )
        distances, points, problems = self.constraints.constraints()
        if problems:
            raise InputError(
                "Some rows of scale and datum cannot be used: " + "; ".join(problems[:3]) + ".",
                "Correct or remove them on the Scale and datum tab.",
            )
        sigma = self.sigma.value
        if sigma is None or sigma <= 0:
            raise InputError(
                "The a-priori angle σ is not a positive angle.",
                "Type it on the Observations tab, e.g. 2″.",
            )
        use_capture = self.use_capture_sigma.isChecked() and obs.standard_errors is not None
        angle_sigma = obs.sigma(sigma) if use_capture else np.full(obs.angles.shape, sigma)
        transmitters = [
            dataclasses.replace(tx, name=name)
            for tx, name in zip(
                self.transmitters.transmitters(), obs.transmitter_names, strict=True
            )
        ]
        return network_problem(
            transmitters,
            obs.angles,
            sigma=angle_sigma,
            distances=distances,
            known_points=points,
            internal=self.transmitters.internal_selection(),
            receiver_names=obs.receiver_names,
        )

    def _check(self) -> None:
        generation = self._check_generation
        try:
            problem = self.build_problem()
        except FieldCalError as error:
            self._show_not_ready(error)
            return
        self.problem = problem
        self.runner.submit(
            lambda ctx: check_determinacy(problem),
            description="check the network set-up",
            on_done=lambda d, g=generation: self._checked(g, d),
            on_error=lambda e, g=generation: self._check_failed(g, e),
        )

    def _show_not_ready(self, error: FieldCalError) -> None:
        set_status(self.verdict, "bad", error.message)
        self.counts.setText("")
        self.advice.setText(f"What to do: {error.hint}" if error.hint else "")
        self._update_solve_button()

    def _checked(self, generation: int, determinacy: Determinacy) -> None:
        if generation != self._check_generation:
            return
        self.determinacy = determinacy
        self._checked_generation = generation
        if not determinacy.determined:
            set_status(self.verdict, "bad", "Not determined. " + " ".join(determinacy.problems))
        elif not determinacy.usable:
            set_status(self.verdict, "warn", determinacy.message)
        else:
            set_status(self.verdict, "good", determinacy.message)
        self.counts.setText(
            f"FieldCal counts {determinacy.equations} equations for {determinacy.unknowns} "
            f"unknowns (redundancy {determinacy.redundancy}); 001 eq 25 as printed: "
            f"{determinacy.paper_equations} for {determinacy.paper_unknowns}."
            + (
                f" Jacobian rank {determinacy.rank} of {determinacy.columns}."
                if determinacy.rank is not None
                else ""
            )
        )
        self.advice.setText(f"What to add: {determinacy.hint}" if determinacy.hint else "")
        self._update_solve_button()

    def _check_failed(self, generation: int, error) -> None:
        if generation != self._check_generation:
            return
        message, hint = describe(error)
        self._show_not_ready(FieldCalError(message, hint))

    def _update_solve_button(self) -> None:
        d = self.determinacy
        ready = (
            d is not None
            and d.determined
            and (d.usable or self.allow_weak.isChecked())
            and not self.task.busy
        )
        self.solve_button.setEnabled(ready)
        can_store = self.calibration is not None and not self.task.busy
        self.store_button.setEnabled(can_store and self.store_result is not None)
        if self.store_result is None:
            self.store_button.setToolTip("Open a project in the main window to store results.")

    # ------------------------------------------------------------------ solving
    def solve_options(self) -> dict:
        options = dict(ALGORITHMS[self.algorithm.currentIndex()][1])
        options["allow_weak"] = self.allow_weak.isChecked()
        if options["algorithm"] == "pso":
            options["rng"] = self.seed.value()
        else:
            options["max_evaluations"] = self.max_evaluations.value()
        return options

    def solve(self) -> None:
        if not self.solve_button.isEnabled() or self.problem is None:
            return
        problem = self.problem
        options = self.solve_options()

        def work(report):
            return calibrate_network(problem, progress=report, **options)

        self.stored_label.setText("")
        self.task.start(
            work,
            "Calibrating the network",
            on_done=lambda cal: self._solved(problem, options, cal),
            on_error=self._solve_failed,
        )

    def _solved(self, problem, options, calibration: NetworkCalibration) -> None:
        self.calibration = calibration
        self.solved_problem = problem
        self.solved_options = dict(options)
        self.result_view.show_result(calibration, problem, self.observations)
        self.tabs.setCurrentWidget(self.result_view)
        self._update_solve_button()
        self.result_ready.emit(calibration)

    def _solve_failed(self, error) -> None:
        show_error(self, error, "Network calibration")
        self._update_solve_button()

    def cancel(self) -> None:
        if self.task.busy:
            self.task.cancel()
        elif self.frame_capture.active:
            self.cancel_capture()

    def store(self) -> None:
        if self.calibration is None or self.store_result is None:
            return
        options = dict(self.solved_options)
        label = f"{len(self.calibration.stations)}-transmitter network, {self.constraints.scheme()}"
        capture = self.observations.capture if self.observations is not None else None
        try:
            self.store_result(
                NetworkToolResult(self.solved_problem, options, self.calibration, capture, label)
            )
        except FieldCalError as error:
            show_error(self, error, "Store the network calibration")
            set_status(self.stored_label, "bad", f"Not stored: {error.message}")
            return
        set_status(self.stored_label, "good", f"Stored in the project: {label}.")

    def closeEvent(self, event) -> None:  # noqa: N802 (Qt's name)
        self.frame_capture.cancel()
        self.task.cancel()
        self.runner.cancel_all()
        self.frame_editor.close()
        super().closeEvent(event)
