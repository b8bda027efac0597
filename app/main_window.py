"""The main window: the step navigator, the pages of the guided workflow, menus, status."""

from __future__ import annotations

from PySide6.QtCore import Qt, QTimer
from PySide6.QtGui import QAction, QKeySequence, QShortcut
from PySide6.QtWidgets import (
    QComboBox,
    QDockWidget,
    QFileDialog,
    QFrame,
    QHBoxLayout,
    QLabel,
    QMainWindow,
    QMessageBox,
    QProgressBar,
    QPushButton,
    QScrollArea,
    QSplitter,
    QStackedWidget,
    QWidget,
)

from app.capture_flow import PostureCaptureRunner
from app.device import STATE_WORDS, DeviceController
from app.errors import show_error
from app.pages.base import CapturePage
from app.pages.connection import ConnectionPage
from app.pages.docking import DockingPage
from app.pages.instruments import InstrumentsPage
from app.pages.points import PointsPage
from app.pages.probe import ProbePage
from app.pages.project_page import ProjectPage
from app.pages.report import ReportPage
from app.session import PROJECT_SUFFIX, Session, metadata_as_dict
from app.theme import apply_theme
from app.widgets.status import StepNavigator, StepState, set_status
from core.hardware import LinkState
from core.instruments.files import TransmitterFile
from core.project.schema import program_version
from core.scenes.seed000 import (
    demo_points_truth,
    posture_on_point,
    seed000_nest_postures,
    seed000_site_points,
)

STEPS = ("Project", "Instruments", "Receivers", "Probe calibration", "Points", "Docking", "Report")
# The user guide's section for each page (F1): its "## " heading starts with these words.
GUIDE_SECTIONS = (
    "1. Project",
    "2. Instruments",
    "3. Receivers",
    "4. Probe calibration",
    "5. Points",
    "6. Docking",
    "7. Report",
)
LINK_SYNC_MS = 500
MESSAGE_FADE_MS = 15_000
FILE_FILTER = f"FieldCal project (*{PROJECT_SUFFIX});;All files (*)"


def about_text() -> str:
    """Help → About: the version comes from the installed package's metadata (pyproject.toml)."""
    return (
        f"FieldCal {program_version()} — field calibration of rotary-laser positioning systems.\n"
        "Single-station resection with a receiver array (Xiong & Bai 2020), networks "
        "(Hao et al. 2021), angle uncertainty (Muelaner et al. 2009).\n"
        "The user guide is under Help → User guide (F1 opens the current page's part)."
    )


class SimulatorPanel(QWidget):
    """Demo only: move the simulated array, as a crew would carry the real one."""

    def __init__(self, device: DeviceController, parent=None):
        super().__init__(parent)
        self.device = device
        row = QHBoxLayout(self)
        row.setContentsMargins(8, 4, 8, 4)
        title = QLabel("Simulator — put the probe:")
        title.setToolTip("The built-in simulator plays the crew: put the probe where asked.")
        row.addWidget(title)
        self.target = QComboBox()
        self.target.addItem("Calibration nest", None)
        ids, _, _ = seed000_site_points()
        # The probe goes on the real points; the control points' file is off by the total
        # station's error, as on site.
        for point_id, p in zip(ids, demo_points_truth(), strict=True):
            self.target.addItem(f"Point {point_id} (000 Table 6)", p)
        self.posture = QComboBox()
        for k in range(4):
            self.posture.addItem(f"posture {k + 1} (000 Table 3)", k)
        self.move_button = QPushButton("Move the array")
        # Space captures from anywhere on a capture page: this button must not take it.
        self.move_button.setFocusPolicy(Qt.FocusPolicy.NoFocus)
        self.where = QLabel()
        row.addWidget(self.target, 2)
        row.addWidget(self.posture, 2)
        row.addWidget(self.move_button, 1)
        row.addWidget(self.where, 2)
        self.move_button.clicked.connect(self.move)
        self.reset()

    def reset(self) -> None:
        """The simulator (re)started with the array in the nest, posture 1."""
        self.target.setCurrentIndex(0)
        self.posture.setCurrentIndex(0)
        self.where.setText(f"Now: {self.target.itemText(0)}, {self.posture.itemText(0)}")

    def move(self) -> None:
        point = self.target.currentData()
        k = int(self.posture.currentData())
        if point is None:
            _nest, postures = seed000_nest_postures()
            pose = postures[k]
        else:
            pose = posture_on_point(point, k)
        self.device.set_simulated_posture(pose)
        self.where.setText(f"Now: {self.target.currentText()}, {self.posture.currentText()}")

    def choose(self, target_index: int, posture: int) -> None:
        self.target.setCurrentIndex(target_index)
        self.posture.setCurrentIndex(posture)
        self.move()


class MainWindow(QMainWindow):
    def __init__(self, session: Session, device: DeviceController | None = None, parent=None):
        """Builds the main window: navigator, pages, menus, status bar and simulator bar, in the
        order the crew reads it, top to bottom. It is long because a layout is: splitting it
        would scatter one screen over many methods."""
        super().__init__(parent)
        self.session = session
        self.device = device or DeviceController(self)
        self.capture = PostureCaptureRunner(self.device, session.runner, self)
        self.setWindowTitle("FieldCal")
        self.resize(1366, 768)

        self.pages = [
            ProjectPage(),
            InstrumentsPage(),
            ConnectionPage(),
            ProbePage(session, self.capture, self.station),
            PointsPage(session, self.capture, self.station),
            DockingPage(session),
            ReportPage(session),
        ]
        (
            self.project_page,
            self.instruments_page,
            self.connection_page,
            self.probe_page,
            self.points_page,
            self.docking_page,
            self.report_page,
        ) = self.pages
        self.stack = QStackedWidget()
        for page in self.pages:
            # A page taller or wider than the screen scrolls instead of pushing the window
            # off a 1366 × 768 laptop.
            scroll = QScrollArea()
            scroll.setWidgetResizable(True)
            scroll.setFrameShape(QFrame.Shape.NoFrame)
            scroll.setWidget(page)
            self.stack.addWidget(scroll)
        self.navigator = StepNavigator(list(STEPS))
        splitter = QSplitter()
        splitter.addWidget(self.navigator)
        splitter.addWidget(self.stack)
        splitter.setStretchFactor(1, 1)
        splitter.setSizes([230, 1136])
        self.setCentralWidget(splitter)
        self.navigator.step_selected.connect(self.go_to)

        self._message_timer = QTimer(self)
        self._message_timer.setSingleShot(True)
        self._message_timer.timeout.connect(lambda: self.message_label.setText(""))
        self._build_status_bar()
        self._build_menus()
        self.simulator_dock = QDockWidget("Simulator", self)
        self.simulator_panel = SimulatorPanel(self.device)
        self.simulator_dock.setWidget(self.simulator_panel)
        self.simulator_dock.setFeatures(QDockWidget.DockWidgetFeature.NoDockWidgetFeatures)
        self.simulator_dock.setTitleBarWidget(QWidget())  # the panel names itself
        self.addDockWidget(Qt.DockWidgetArea.BottomDockWidgetArea, self.simulator_dock)
        self.simulator_dock.hide()

        # Session → pages.
        session.changed.connect(self._session_changed)
        session.failed.connect(lambda error: show_error(self, error))
        session.message.connect(self._message)
        session.busy.connect(self._busy)
        # Pages → session.
        p = self.project_page
        p.new_requested.connect(self.new_project)
        p.open_requested.connect(self.open_project)
        p.review_requested.connect(self.open_review)
        p.metadata_changed.connect(session.set_metadata)
        p.units_changed.connect(session.set_units)
        p.recover_requested.connect(self._recover)
        p.discard_recovery_requested.connect(self._discard_recovery)
        self.instruments_page.transmitter_changed.connect(self._transmitter_entered)
        self.instruments_page.resolve_requested.connect(session.resolve_outdated)
        self.instruments_page.array_changed.connect(
            lambda array: session.set_array(array, self.instruments_page.array_editor.receiver_ids)
        )
        c = self.connection_page
        c.connect_requested.connect(self.connect_port)
        c.simulator_requested.connect(self.start_simulator)
        c.disconnect_requested.connect(self.disconnect)
        c.refresh_requested.connect(self.refresh_ports)
        c.station_changed.connect(session.set_channel)
        # Device → pages.
        self.device.state_changed.connect(self._device_state)
        self.device.summary.connect(self.connection_page.show_summary)
        self.device.summary.connect(lambda _: self._update_navigator())
        self.device.live.connect(self.connection_page.show_live)
        self.device.poses.connect(self.connection_page.show_poses)
        self.device.pose_setup.connect(self.connection_page.set_pose_setup)
        self.device.error.connect(lambda error: show_error(self, error))
        self.device.link_lost.connect(self._link_lost)
        # The link's state is the device's: every view follows it within LINK_SYNC_MS,
        # whatever path (a signal, a closed port, a dead simulator) changed it.
        self._link_key = None
        self._link_words = ("idle", "Not connected", "")  # the device's last words on it
        self._link_timer = QTimer(self)
        self._link_timer.timeout.connect(self._sync_link)
        self._link_timer.start(LINK_SYNC_MS)
        self.capture.active_changed.connect(self._capture_active)
        self.capture.progressed.connect(self._capture_progress)
        # Space and F5 capture from anywhere on a capture page (a focused field that takes
        # text keeps its Space).
        for key in (Qt.Key.Key_Space, Qt.Key.Key_F5):
            shortcut = QShortcut(QKeySequence(key), self)
            shortcut.setContext(Qt.ShortcutContext.WindowShortcut)
            shortcut.activated.connect(self.capture_key)
        self.guide_window = None

        self.review_windows = []
        self.tool_windows = []
        self._offer_recovery()
        self.project_page.set_recent(session.recent())
        QTimer.singleShot(0, self.refresh_ports)
        self.go_to(0)
        self._session_changed("project")
        self._sync_link()

    # ------------------------------------------------------------------ chrome
    def _build_status_bar(self) -> None:
        bar = self.statusBar()
        self.connection_status = QLabel()
        set_status(self.connection_status, "idle", "Receiver: not connected")
        self.save_status = QLabel()
        self.busy_label = QLabel()
        self.busy_bar = QProgressBar()
        self.busy_bar.setRange(0, 0)
        self.busy_bar.setMaximumWidth(160)
        self.busy_bar.hide()
        self.message_label = QLabel()
        self.message_label.setWordWrap(True)
        # A capture in progress, seen from every page, and its Cancel.
        self.capture_status = QLabel()
        self.capture_cancel = QPushButton("Cancel capture")
        self.capture_cancel.setObjectName("Danger")
        self.capture_cancel.setFocusPolicy(Qt.FocusPolicy.NoFocus)
        self.capture_status.hide()
        self.capture_cancel.hide()
        self.capture_cancel.clicked.connect(self.cancel_capture)
        bar.addWidget(self.message_label, 1)
        bar.addPermanentWidget(self.capture_status)
        bar.addPermanentWidget(self.capture_cancel)
        bar.addPermanentWidget(self.busy_label)
        bar.addPermanentWidget(self.busy_bar)
        bar.addPermanentWidget(self.save_status)
        bar.addPermanentWidget(self.connection_status)

    def _build_menus(self) -> None:
        def action(menu, text, slot, shortcut=None):
            a = QAction(text, self)
            if shortcut:
                a.setShortcut(QKeySequence(shortcut))
            a.triggered.connect(slot)
            menu.addAction(a)
            return a

        file_menu = self.menuBar().addMenu("&File")
        action(file_menu, "&New project", self.new_project, QKeySequence.StandardKey.New)
        action(file_menu, "&Open…", lambda: self.open_project(""), QKeySequence.StandardKey.Open)
        action(file_menu, "Open for &review (read-only)…", lambda: self.open_review(""))
        file_menu.addSeparator()
        self.save_action = action(file_menu, "&Save", self.save, QKeySequence.StandardKey.Save)
        action(file_menu, "Save &as…", self.save_as, QKeySequence.StandardKey.SaveAs)
        file_menu.addSeparator()
        action(file_menu, "Make the &report…", self._make_report)
        file_menu.addSeparator()
        action(file_menu, "&Quit", self.close, QKeySequence.StandardKey.Quit)
        edit_menu = self.menuBar().addMenu("&Edit")
        self.undo_action = action(
            edit_menu, "&Undo", self.session.undo, QKeySequence.StandardKey.Undo
        )
        self.redo_action = action(
            edit_menu, "&Redo", self.session.redo, QKeySequence.StandardKey.Redo
        )
        view_menu = self.menuBar().addMenu("&View")
        for k, title in enumerate(STEPS):
            action(
                view_menu, f"{k + 1}. {title}", lambda _=False, k=k: self.go_to(k), f"Ctrl+{k + 1}"
            )
        view_menu.addSeparator()
        action(view_menu, "Sunlight theme (high contrast)", lambda: self._theme("sunlight"))
        action(view_menu, "Standard theme", lambda: self._theme("standard"))
        tools = self.menuBar().addMenu("&Tools")
        action(tools, "&Network calibration…", self.open_network_tool)
        action(tools, "&Uncertainty planner…", self.open_planner)
        help_menu = self.menuBar().addMenu("&Help")
        action(help_menu, "&User guide", lambda: self.open_guide(""))
        action(help_menu, "Guide for &this page", self.help_for_page, "F1")
        action(help_menu, "About FieldCal", self._about)

    def _theme(self, name: str) -> None:
        from PySide6.QtWidgets import QApplication

        apply_theme(QApplication.instance(), name)

    def _about(self) -> None:
        QMessageBox.about(self, f"FieldCal {program_version()}", about_text())

    def open_guide(self, section: str = ""):
        """The user guide, offline, in its own window (at ``section`` if given)."""
        from app.widgets.guide import GuideWindow

        if self.guide_window is None:
            self.guide_window = GuideWindow()
            self.guide_window.resize(900, 700)
        self.guide_window.show()
        self.guide_window.raise_()
        if section:
            self.guide_window.show_section(section)
        return self.guide_window

    def help_for_page(self):
        return self.open_guide(GUIDE_SECTIONS[self.stack.currentIndex()])

    def _message(self, status: str, text: str) -> None:
        set_status(self.message_label, status, text)
        # Good news fades after a while so that it is not read as the state of now; a
        # warning or a failure stays until the next message.
        if status in ("good", "idle"):
            self._message_timer.start(MESSAGE_FADE_MS)
        else:
            self._message_timer.stop()

    def _busy(self, busy: bool, text: str) -> None:
        self.busy_bar.setVisible(busy)
        self.busy_label.setText(text if busy else "")

    # ------------------------------------------------------------------ navigation
    def _make_report(self) -> None:
        self.go_to(STEPS.index("Report"))
        self.report_page.make_report()

    def go_to(self, index: int) -> None:
        self.stack.setCurrentIndex(index)
        if self.navigator.currentRow() != index:
            self.navigator.blockSignals(True)
            self.navigator.setCurrentRow(index)
            self.navigator.blockSignals(False)
        self._update_navigator()

    def _update_navigator(self) -> None:
        states = [page.step_state() for page in self.pages]
        if self.session.project is None:
            states = [states[0]] + [StepState("blocked", "start or open a project")] * (
                len(STEPS) - 1
            )
        else:
            states = self._outdated_states(states)
        for k, state in enumerate(states):
            self.navigator.states[k] = state
        self.navigator.refresh()

    def _outdated_states(self, states: list[StepState]) -> list[StepState]:
        """Steps whose results were solved with a replaced instrument version show ⚠ in the
        navigator and say so on their page."""
        outdated = self.session.outdated
        texts = [""] * len(STEPS)
        if outdated:
            fix = "Re-solve them with the new instruments on the Instruments page."
            # The Instruments page says it beside its re-solve button; the navigator's line
            # stays short enough to read whole.
            states[1] = StepState("outdated", "⚠ new version — results outdated, re-solve")
            for step, count, what in (
                (3, len(outdated.calibrations), "The probe calibration"),
                (4, len(outdated.points), f"{len(outdated.points)} point(s)"),
                (5, len(outdated.dockings), f"{len(outdated.dockings)} docking(s)"),
                (6, len(outdated.dockings), "The report's docking"),
            ):
                if count:
                    texts[step] = f"Outdated: {what} used an old instrument version. {fix}"
                    states[step] = StepState("outdated", "⚠ outdated — re-solve (Instruments)")
        for page, text in zip(self.pages, texts, strict=True):
            page.show_outdated(text)
        return states

    def station(self):
        """The transmitter channel to capture from, or None and why not."""
        if not self.device.connected:
            return None, "Connect the receiver (or start the simulator) on the Receivers page."
        tx = self.session.transmitter
        if tx is None:
            return None, "Enter the transmitter on the Instruments page."
        return tx.channel, ""

    # ------------------------------------------------------------------ session
    def _session_changed(self, topic: str) -> None:
        session = self.session
        state = session.state
        name = state.metadata.project_name if state else ""
        dirty = session.project is not None and session.project.dirty
        path = session.path
        title = "FieldCal"
        if state is not None:
            title += f" — {name or 'untitled'}{' *' if dirty else ''}"
            if path:
                title += f" ({path})"
            elif session.recovered_path:
                title += f" (recovered from {session.recovered_path}, not saved yet)"
            if session.read_only:
                title += " — read-only"
        self.setWindowTitle(title)
        self.save_status.setText(("● unsaved changes" if dirty else "saved") if state else "")
        self.undo_action.setEnabled(session.can_undo)
        self.redo_action.setEnabled(session.can_redo)
        # The live poses resect with the project's instruments (app.device.live_pose_setup).
        self.device.set_project_instruments(session.transmitter, session.array)
        if topic in ("project", "file"):
            self.project_page.set_recent(session.recent())
        if topic in ("project", "metadata", "file") and state is not None:
            self.project_page.show_project(
                metadata_as_dict(state.metadata), session.units, str(path or "")
            )
        if topic in ("project", "metadata"):
            self._apply_units()
        if topic in ("project", "instruments", "calibration"):
            self._show_instruments()
        if state is not None:
            self.probe_page.refresh()
            self.points_page.refresh()
            self.docking_page.refresh()
            self.report_page.refresh()
        self._update_navigator()

    def _show_instruments(self) -> None:
        tx, array = self.session.transmitter, self.session.array
        page = self.instruments_page
        editor = page.transmitter_editor
        if tx is not None and (
            editor.transmitter is None or editor.transmitter is not tx.transmitter
        ):
            label = (
                f"Factory file {tx.source_file}"
                if tx.source == "factory file"
                else tx.source.capitalize()
            )
            editor.set_transmitter(TransmitterFile(tx.transmitter, serial=tx.serial), label)
        if array is not None and page.array_editor.array is not array.array:
            page.array_editor.set_array(array.array, array.receiver_ids)
        locked = array is not None and (
            array.probe_calibration is not None or bool(array.calibration_postures)
        )
        page.array_editor.setEnabled(not locked)
        why_locked = (
            "The array is locked: a probe calibration uses this geometry. To edit it, start "
            "the probe calibration over (Probe calibration page)."
            if locked
            else ""
        )
        page.array_editor.setToolTip(why_locked)
        page.show_lock(why_locked)
        page.show_versions(self._versions_text(), self.session.outdated.describe())
        page._retitle()
        if array is not None:
            self.connection_page.set_array(array.array.names, array.receiver_ids)

    def _versions_text(self) -> str:
        state = self.session.state
        tx, array = self.session.transmitter, self.session.array
        if state is None or (tx is None and array is None):
            return ""
        parts = []
        if tx is not None:
            parts.append(f"Transmitter version {tx.version}")
        if array is not None:
            parts.append(f"array version {array.version}")
        used = any(True for _ in state.postures())
        text = ", ".join(parts) + "."
        if used:
            text += (
                " Postures were measured with them: a change makes a new version, and what "
                "the old one gave is marked outdated until you re-solve it."
            )
        return text

    def _apply_units(self) -> None:
        """The project's angle unit on every page that shows angles."""
        angle = self.session.units.angle
        editor = self.instruments_page.transmitter_editor
        if hasattr(editor, "set_angle_unit"):
            editor.set_angle_unit(angle)

    def _transmitter_entered(self, info: TransmitterFile) -> None:
        editor = self.instruments_page.transmitter_editor
        if self.session.project is None:
            self.session.new_project({})
        self.session.set_transmitter(info, editor.source_kind, editor.source_file)

    def new_project(self) -> None:
        if not self._confirm_discard():
            return
        self.session.new_project({})
        self.instruments_page.transmitter_editor.set_transmitter(None)
        self.instruments_page.array_editor.set_array(None)
        self.go_to(0)

    def open_project(self, path: str = "") -> None:
        if not self._confirm_discard():
            return
        if not path:
            path, _ = QFileDialog.getOpenFileName(self, "Open project", "", FILE_FILTER)
        if path:
            self.session.open_project(path)

    def open_review(self, path: str = "") -> None:
        if not path:
            path, _ = QFileDialog.getOpenFileName(self, "Open project for review", "", FILE_FILTER)
        if not path:
            return
        from app.review import ReviewWindow

        window = ReviewWindow(self.session.io)
        self.review_windows.append(window)
        window.resize(1366, 768)
        window.show()
        window.open(path)

    def open_network_tool(self) -> None:
        from app.tools.network_tool import NetworkCalibrationWindow

        window = NetworkCalibrationWindow(
            self.device,
            self._store_network if self.session.project is not None else None,
            units=self.session.units,
            transmitter=self.session.transmitter_file(),
        )
        self.tool_windows.append(window)
        window.resize(1366, 768)
        window.show()

    def open_planner(self) -> None:
        from app.tools.planner import PlannerWindow

        window = PlannerWindow()
        self._preset_planner(window)
        self.tool_windows.append(window)
        window.resize(1366, 768)
        window.show()

    def _preset_planner(self, window) -> None:
        """A planner opened beside the running simulator starts from its set-up — its
        timing noise and the project's array file — so that it predicts what the demo
        measures; with real hardware it keeps the defaults chosen for real hardware."""
        from core.uncertainty.points import AngleNoise

        simulator = getattr(self.device, "simulator", None)
        scene = getattr(simulator, "scene", None)
        array = self.session.array
        if scene is None:
            return
        noise = AngleNoise.of_timing(
            scene.timing_jitter_s,
            1.0 / scene.transmitters[0].period_s,
            self.points_page.panel.duration.value(),
            tick_hz=self.device.tick_hz,
        )
        window.preset(
            noise=noise,
            array=array.array if array is not None else None,
            source="the built-in simulator and the project's array",
        )

    def _store_network(self, result) -> None:
        """The network tool's result into the open project (the capture's averaged angles
        are in the stored problem; its raw events are not kept)."""
        self.session.add_network(result.problem, result.options, result.calibration, result.label)

    def save(self) -> bool:
        if self.session.project is None:
            return False
        if self.session.document is None and self.session.recovered_path is not None:
            self.session.save(self.session.recovered_path)
            return True
        if self.session.document is None:
            return self.save_as()
        self.session.save()
        return True

    def save_as(self) -> bool:
        if self.session.project is None:
            return False
        name = self.session.state.metadata.project_name or "project"
        path, _ = QFileDialog.getSaveFileName(
            self, "Save project", f"{name}{PROJECT_SUFFIX}", FILE_FILTER
        )
        if not path:
            return False
        self.session.save(path)
        return True

    def _confirm_discard(self) -> bool:
        project = self.session.project
        if project is None or not project.dirty or self.session.read_only:
            return True
        answer = QMessageBox.question(
            self,
            "Unsaved changes",
            "The project has changes that are not saved. Save them first?",
            QMessageBox.StandardButton.Save
            | QMessageBox.StandardButton.Discard
            | QMessageBox.StandardButton.Cancel,
        )
        if answer == QMessageBox.StandardButton.Save:
            return self.save()
        return answer == QMessageBox.StandardButton.Discard

    def _offer_recovery(self) -> None:
        candidates = self.session.recoverable()
        self._recoverable = candidates
        if candidates:
            c = candidates[0]
            self.project_page.offer_recovery(str(c.directory), c.describe())
        else:
            self.project_page.offer_recovery("", "")

    def _recover(self, directory: str) -> None:
        for c in self._recoverable:
            if str(c.directory) == directory:
                self.session.recover(c)
        self.project_page.offer_recovery("", "")

    def _discard_recovery(self, directory: str) -> None:
        for c in self._recoverable:
            if str(c.directory) == directory:
                self.session.discard_recovery(c)
        self.project_page.offer_recovery("", "")

    # ------------------------------------------------------------------ receiver
    def refresh_ports(self) -> None:
        try:
            self.connection_page.set_ports(self.device.discover())
        except Exception as error:
            show_error(self, error)

    def connect_port(self, url: str) -> None:
        self.session.runner.submit(lambda ctx: self.device.connect_url(url), description="connect")

    def start_simulator(self, transmitters: int = 1, receivers: int = 6) -> None:
        def started(_):
            self.simulator_panel.reset()
            self._sync_link()

        self.session.runner.submit(
            lambda ctx: self.device.start_simulator(transmitters, receivers),
            description="start simulator",
            on_done=started,
            on_error=lambda error: show_error(self, error),
        )

    def disconnect(self) -> None:
        self.device.disconnect()  # says link_lost and state_changed, which the views follow
        self._sync_link()

    def _device_state(self, status: str, headline: str, detail: str) -> None:
        self._link_words = (status, headline, detail)
        self.connection_page.show_state(status, headline, detail)
        set_status(self.connection_status, status, f"Receiver: {headline.lower()}")
        if status == "bad":
            self._message("bad", f"Receiver: {headline}. {detail}")
        self._link_key = None  # re-read the device's state now
        self._sync_link()

    def _sync_link(self) -> None:
        """Make every view say the device's link state (called on every link event and
        every LINK_SYNC_MS)."""
        device = self.device
        link_open = device.link is not None
        state = device.last_state if link_open else LinkState.CLOSED
        key = (state, link_open, device.simulator is not None)
        if key == self._link_key:
            return
        self._link_key = key
        self.connection_page.set_link_state(state, link_open, device.simulator is not None)
        status, headline = STATE_WORDS.get(state, ("idle", str(state)))
        if self._link_words[0] != "bad" or link_open:  # keep "Could not connect" and why
            detail = self._link_words[2] if self._link_words[1] == headline else ""
            self.connection_page.show_state(status, headline, detail)
            set_status(self.connection_status, status, f"Receiver: {headline.lower()}")
        self.simulator_dock.setVisible(link_open and device.simulator is not None)
        self._update_navigator()

    def _link_lost(self, reason: str) -> None:
        self._message("warn", f"Receiver: {reason}.")
        self._link_key = None
        self._sync_link()

    # ------------------------------------------------------------------ capture
    def capture_key(self) -> bool:
        """Space / F5: capture on the current page, if it is a capture page."""
        page = self.pages[self.stack.currentIndex()]
        if isinstance(page, CapturePage):
            return page.panel.press_capture()
        return False

    def cancel_capture(self) -> None:
        for page in self.pages:
            if isinstance(page, CapturePage) and page._capturing:
                page._cancel()
        self.capture.cancel()

    def _capture_active(self, active: bool) -> None:
        if active:
            page = next(
                (p for p in self.pages if isinstance(p, CapturePage) and p._capturing), None
            )
            self._capture_page = page.title if page is not None else "capture"
            set_status(self.capture_status, "warn", f"Capturing ({self._capture_page})…")
        self.capture_status.setVisible(active)
        self.capture_cancel.setVisible(active)

    def _capture_progress(self, elapsed: float, duration: float, _gates) -> None:
        if self.capture.active:
            remaining = max(0.0, duration - elapsed)
            set_status(
                self.capture_status,
                "warn",
                f"Capturing ({self._capture_page}): hold still, {remaining:.1f} s to go",
            )

    # ------------------------------------------------------------------ closing
    def closeEvent(self, event) -> None:  # noqa: N802 — Qt's name
        if not self._confirm_discard():
            event.ignore()
            return
        self.capture.cancel()
        self.device.shutdown()
        for window in self.review_windows + self.tool_windows:
            window.close()
        self.session.shutdown()
        event.accept()
