"""Review mode: a saved project opened read-only — browsed, and re-solved beside the stored
results without touching them.

The project is opened with :class:`core.project.ProjectReview`, which reads only the summary
(metadata, small records, the catalog of postures, the log); a posture and its raw events
are read when the crew selects it. Every file access runs on the one
:class:`app.workers.IOThread`; solving runs on a :class:`app.workers.TaskRunner`. Re-solving
a posture or a docking (or a network) with other settings shows the stored and the new
result side by side; nothing is written — the review has no way to write.
"""

from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import Qt, QUrl, Signal
from PySide6.QtGui import QDesktopServices, QKeySequence, QShortcut
from PySide6.QtWidgets import (
    QFileDialog,
    QHBoxLayout,
    QLabel,
    QMainWindow,
    QPushButton,
    QSplitter,
    QStackedWidget,
    QTreeWidget,
    QTreeWidgetItem,
    QVBoxLayout,
    QWidget,
)

from app.errors import describe, show_error
from app.review.common import BANNER, REVIEW_STYLE, ReviewPage
from app.review.docking import DockingPage
from app.review.network import NetworkPage
from app.review.pages import LogPage, OverviewPage, PointPage
from app.review.posture import PostureView
from app.widgets.look import polish
from app.widgets.status import set_status
from app.widgets.task_panel import TaskPanel
from app.workers import IOThread, TaskRunner
from core.errors import InputError
from core.network import calibrate_network
from core.project import (
    DockingSettings,
    NetworkSettings,
    ProjectReview,
    SolveSettings,
)
from core.project.solve import solve_docking, solve_posture
from core.report import build_report, write_export
from core.units import DisplayUnits

#: What the review exports, by file suffix: (export kind, file-dialog name).
REPORT_FILES = {
    ".pdf": ("pdf", "Report PDF"),
    ".html": ("html", "Report HTML"),
    ".csv": ("csv", "Points CSV"),
    ".json": ("json", "Transform JSON"),
    ".proj": ("proj", "Transform PROJ string"),
    ".gsi": ("gsi", "Stake-out GSI-16"),
    ".xml": ("landxml", "LandXML 1.2"),
}


class ReviewWindow(QMainWindow):
    """A saved project, read-only (see the module docstring).

    Args:
        io: the application's one I/O thread (a private one is made when None).
        units: how to show numbers (default: the project's own).
    """

    opened = Signal(object)  # ProjectReview
    failed = Signal(object)  # FieldCalError

    def __init__(
        self, io: IOThread | None = None, *, units: DisplayUnits | None = None, parent=None
    ):
        """Builds the review window in the order the crew reads it, top to bottom. It is long
        because a layout is: splitting it would scatter one screen over many methods."""
        super().__init__(parent)
        self.setWindowTitle(f"FieldCal — {BANNER}")
        self._own_io = io is None
        self.io = io or IOThread(self)
        self.runner = TaskRunner(self)
        self.units = units
        self.review: ProjectReview | None = None
        self._wanted_posture: str | None = None
        self._cache: dict[str, tuple] = {}

        central = QWidget()
        self.setCentralWidget(central)
        outer = QVBoxLayout(central)
        outer.setContentsMargins(12, 8, 12, 8)
        self.banner = QLabel(f"{BANNER}. No project open.")
        self.banner.setObjectName("ReviewBanner")
        self.banner.setWordWrap(True)
        outer.addWidget(self.banner)
        bar = QHBoxLayout()
        self.open_button = QPushButton("Open another project… (Ctrl+O)")
        self.reload_button = QPushButton("Read again (F9)")
        self.reload_button.setToolTip("Open the saved version again (after someone saved it)")
        self.report_button = QPushButton("Export report… (Ctrl+E)")
        self.report_button.setToolTip("The control-point report and exports of this saved file")
        for button in (self.open_button, self.reload_button, self.report_button):
            button.setMinimumHeight(50)
        bar.addWidget(self.open_button)
        bar.addWidget(self.reload_button)
        bar.addWidget(self.report_button)
        self.task = TaskPanel(self.runner)
        bar.addWidget(self.task, 1)
        outer.addLayout(bar)
        self.lock_label = QLabel()
        self.lock_label.setObjectName("InlineWarning")
        self.lock_label.setWordWrap(True)
        self.lock_label.setVisible(False)
        outer.addWidget(self.lock_label)

        splitter = QSplitter(Qt.Orientation.Horizontal)
        outer.addWidget(splitter, 1)
        self.tree = QTreeWidget()
        self.tree.setHeaderHidden(True)
        self.tree.setMinimumWidth(260)
        splitter.addWidget(self.tree)
        self.pages = QStackedWidget()
        splitter.addWidget(self.pages)
        splitter.setStretchFactor(1, 1)
        splitter.setSizes([300, 1040])
        self.empty = ReviewPage("Nothing open")
        self.empty.subtitle.setText("Open a saved project to review it.")
        self.overview = OverviewPage()
        self.point_page = PointPage()
        self.posture_page = PostureView()
        self.docking_page = DockingPage()
        self.network_page = NetworkPage(units or DisplayUnits())
        self.log_page = LogPage()
        for page in (
            self.empty,
            self.overview,
            self.point_page,
            self.posture_page,
            self.docking_page,
            self.network_page,
            self.log_page,
        ):
            self.pages.addWidget(page)

        self.tree.currentItemChanged.connect(lambda item, *_: self._selected(item))
        self.open_button.clicked.connect(self._choose_file)
        self.reload_button.clicked.connect(self.reload)
        self.report_button.clicked.connect(self._choose_report_file)
        self.posture_page.resolve_requested.connect(self._resolve_posture)
        self.docking_page.resolve_requested.connect(self._resolve_docking)
        self.network_page.resolve_requested.connect(self._resolve_network)
        for keys, slot in (
            ("Ctrl+O", self._choose_file),
            ("F9", self.reload),
            ("Ctrl+E", self._choose_report_file),
            ("F5", self._resolve_current),
            ("Escape", self.task.cancel),
        ):
            QShortcut(QKeySequence(keys), self, activated=slot)
        polish(self)
        self.setStyleSheet(self.styleSheet() + REVIEW_STYLE)
        self.reload_button.setEnabled(False)
        self.report_button.setEnabled(False)
        self.last_export: Path | None = None
        self.open_written_pdf = True

    # ------------------------------------------------------------------ report
    def _choose_report_file(self) -> None:
        if self.review is None:
            return
        filters = ";;".join(f"{text} (*{suffix})" for suffix, (_, text) in REPORT_FILES.items())
        stem = self.review.path.stem
        path, _ = QFileDialog.getSaveFileName(self, "Export report", f"{stem}.pdf", filters)
        if path:
            self.export_report(path)

    def export_report(self, path) -> None:
        """Build the report of the file under review (I/O thread) and write the export its
        suffix names (worker); the PDF opens when written."""
        path = Path(path)
        kind = REPORT_FILES.get(path.suffix.lower(), (None, ""))[0]
        if kind is None:
            show_error(
                self,
                InputError(
                    f"FieldCal cannot export {path.suffix or 'a file without a suffix'}.",
                    "Use " + ", ".join(REPORT_FILES) + ".",
                ),
                "Export report",
            )
            return
        review = self.review
        set_status(self.banner, "idle", f"{BANNER} · making the report of {review.path.name}…")

        def written(result) -> None:
            self.last_export = result
            set_status(self.banner, "good", f"{BANNER} · wrote {result}")
            if kind == "pdf" and self.open_written_pdf:
                QDesktopServices.openUrl(QUrl.fromLocalFile(str(result)))

        def built(report) -> None:
            self.runner.submit(
                lambda ctx: write_export(kind, report, path),
                description=f"{kind} export",
                on_done=written,
                on_error=lambda error: show_error(self, error, "Export report"),
            )

        self.io.submit(
            lambda: build_report(review),
            on_done=built,
            on_error=lambda error: show_error(self, error, "Export report"),
        )

    # ------------------------------------------------------------------ opening
    def _choose_file(self) -> None:
        path, _ = QFileDialog.getOpenFileName(
            self, "Open a project for review", "", "FieldCal projects (*.fieldcal);;All files (*)"
        )
        if path:
            self.open(path)

    def open(self, path) -> None:
        """Open ``path`` for review (on the I/O thread); ``opened`` or ``failed`` follows."""
        path = Path(path)
        set_status(self.banner, "idle", f"{BANNER}. Opening {path.name}…")
        self.banner.setObjectName("ReviewBanner")
        self.io.submit(
            lambda: ProjectReview.open(path),
            on_done=self._opened,
            on_error=lambda error, p=path: self._open_failed(p, error),
        )

    def reload(self) -> None:
        if self.review is not None:
            self.open(self.review.path)

    def _open_failed(self, path: Path, error) -> None:
        message, _hint = describe(error)
        if self.review is None:
            self.banner.setText(f"{BANNER}. {path.name} could not be opened: {message}")
        show_error(self, error, "Review")
        self.failed.emit(error)

    def _opened(self, review: ProjectReview) -> None:
        self.review = review
        self._cache.clear()
        s = review.summary
        units = self.units or s.metadata.display_units
        self.network_page.view.units = units
        self.docking_page.angle_unit = units.angle  # the project's angle unit, as on its pages
        self.banner.setText(
            f"{BANNER} · {review.path.name} · saved {s.header.modified_utc} · nothing here "
            "changes the file"
        )
        if s.locked_by is not None:
            self.lock_label.setText(
                f"⚠ Open for editing by {s.locked_by.describe()}: you see the version saved "
                "last. Press F9 to read a newer save."
            )
        self.lock_label.setVisible(s.locked_by is not None)
        self.reload_button.setEnabled(True)
        self.report_button.setEnabled(True)
        self.overview.show_summary(review, units)
        self.log_page.show_log(s.log)
        self._fill_tree()
        self.opened.emit(review)

    def _fill_tree(self) -> None:
        s = self.review.summary
        self.tree.blockSignals(True)
        self.tree.clear()

        def item(parent, text, kind, key=None):
            node = QTreeWidgetItem(parent, [text])
            node.setData(0, Qt.ItemDataRole.UserRole, (kind, key))
            return node

        root = item(self.tree, "Project overview", "overview")
        points = item(self.tree, f"Points ({len(s.points)})", "overview")
        for p in s.points:
            mark = "✔" if p.has_estimate else "○"
            node = item(
                points, f"{mark} {p.name} — {p.posture_count} posture(s)", "point", p.point_id
            )
            for row in s.postures_of(p.point_id):
                item(node, self._posture_text(row), "posture", row.posture_id)
        calibrations = [a for a in s.arrays if s.postures_of(a.id)]
        if calibrations:
            cal = item(self.tree, "Probe calibration", "overview")
            for a in calibrations:
                node = item(cal, f"Array {a.serial or a.id}", "overview")
                for row in s.postures_of(a.id):
                    item(node, self._posture_text(row), "posture", row.posture_id)
        if s.dockings:
            docks = item(self.tree, f"Dockings ({len(s.dockings)})", "overview")
            for d in s.dockings:
                item(docks, f"{d.label or d.id} — {len(d.source)} points", "docking", d.id)
        if s.networks:
            nets = item(self.tree, f"Networks ({len(s.networks)})", "overview")
            for n in s.networks:
                item(nets, f"{n.label or n.id}", "network", n.id)
        item(self.tree, f"Log ({len(s.log)} entries)", "log")
        self.tree.expandAll()
        self.tree.blockSignals(False)
        self.tree.setCurrentItem(root)
        self._selected(root)

    @staticmethod
    def _posture_text(row) -> str:
        if row.excluded:
            state = "⊘ excluded"
        elif row.solved:
            state = f"✔ {row.receivers_used} rx"
        else:
            state = "✖ not solved"
        return f"{row.label or row.posture_id} — {state}"

    # ------------------------------------------------------------------ browsing
    def find_item(self, kind: str, key: str) -> QTreeWidgetItem | None:
        for node in self._items():
            if node.data(0, Qt.ItemDataRole.UserRole) == (kind, key):
                return node
        return None

    def _items(self):
        stack = [self.tree.topLevelItem(k) for k in range(self.tree.topLevelItemCount())]
        while stack:
            node = stack.pop(0)
            yield node
            stack.extend(node.child(k) for k in range(node.childCount()))

    def select(self, kind: str, key: str | None = None) -> None:
        node = self.find_item(kind, key)
        if node is not None:
            self.tree.setCurrentItem(node)

    def _selected(self, node) -> None:
        if node is None or self.review is None:
            return
        kind, key = node.data(0, Qt.ItemDataRole.UserRole)
        review = self.review
        if kind == "overview":
            self.pages.setCurrentWidget(self.overview)
        elif kind == "log":
            self.pages.setCurrentWidget(self.log_page)
        elif kind == "point":
            self.pages.setCurrentWidget(self.point_page)
            self.point_page.title.setText("Reading the point…")
            self.io.submit(
                lambda: review.point(key),
                on_done=lambda point: self.point_page.show_point(point, None),
                on_error=self._read_failed,
            )
        elif kind == "posture":
            self._show_posture(key)
        elif kind == "docking":
            record = review.record("dockings", key)
            self.docking_page.show_docking(
                record, review.record("control_points", record.control_points_id)
            )
            self.pages.setCurrentWidget(self.docking_page)
        elif kind == "network":
            self.network_page.show_network(review.record("networks", key))
            self.pages.setCurrentWidget(self.network_page)

    def _show_posture(self, posture_id: str) -> None:
        review = self.review
        row = review.posture_row(posture_id)
        self._wanted_posture = posture_id
        self.posture_page.show_loading(row)
        self.pages.setCurrentWidget(self.posture_page)
        if posture_id in self._cache:
            self._posture_read(posture_id, self._cache[posture_id])
            return

        def read():  # on the I/O thread: the posture's record, then its raw events
            return review.posture(posture_id), review.events(posture_id)

        self.io.submit(
            read,
            on_done=lambda result, pid=posture_id: self._posture_read(pid, result),
            on_error=self._read_failed,
        )

    def _posture_read(self, posture_id: str, result) -> None:
        self._cache[posture_id] = result
        if posture_id != self._wanted_posture:
            return  # the crew has moved on to another posture
        posture, events = result
        review = self.review
        self.posture_page.show_posture(
            posture,
            events,
            review.transmitter(posture.transmitter_id),
            review.array(posture.array_id),
        )

    def _read_failed(self, error) -> None:
        show_error(self, error, "Review")
        message, hint = describe(error)
        set_status(self.posture_page.loading, "bad", f"{message} {hint}".strip())

    # ------------------------------------------------------------------ re-solving
    def _resolve_current(self) -> None:
        page = self.pages.currentWidget()
        if page is self.posture_page and self.posture_page.resolve_button.isEnabled():
            self.posture_page._resolve()
        elif page is self.docking_page and self.docking_page.record is not None:
            self.docking_page._resolve()
        elif page is self.network_page and self.network_page.record is not None:
            self.network_page._resolve()

    def _resolve_posture(self, settings: SolveSettings) -> None:
        page = self.posture_page
        posture, events = page.posture, page.events
        transmitter, array = page.transmitter, page.array
        geometry = array.geometry_of(posture)
        self.task.start(
            lambda report: solve_posture(events, transmitter, array, settings, geometry=geometry),
            f"Re-solving {page.title.text()}",
            on_done=page.show_comparison,
            on_error=lambda e: show_error(self, e, "Re-solve"),
            reports_progress=False,
        )

    def _resolve_docking(self, settings: DockingSettings) -> None:
        record = self.docking_page.record
        control_points = self.review.record("control_points", record.control_points_id)
        self.task.start(
            lambda report: solve_docking(record, control_points.points, settings),
            f"Re-solving docking {record.label or record.id}",
            on_done=lambda est: self.docking_page.show_comparison(est, settings),
            on_error=lambda e: show_error(self, e, "Re-solve"),
            reports_progress=False,
        )

    def _resolve_network(self, settings: NetworkSettings) -> None:
        record = self.network_page.record
        options = dict(settings.options)
        # core.project.solve.solve_network with a progress bar and Cancel (PSO runs long).
        self.task.start(
            lambda report: calibrate_network(record.problem, progress=report, **options),
            f"Re-solving network {record.label or record.id}",
            on_done=lambda cal: self.network_page.show_comparison(cal, settings),
            on_error=lambda e: show_error(self, e, "Re-solve"),
        )

    def closeEvent(self, event) -> None:  # noqa: N802 (Qt's name)
        self.task.cancel()
        self.runner.cancel_all()
        if self._own_io:
            self.io.shutdown(5000)
        super().closeEvent(event)
