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

import dataclasses
from pathlib import Path

import numpy as np
from PySide6.QtCore import Qt, QUrl, Signal
from PySide6.QtGui import QDesktopServices, QKeySequence, QShortcut
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QDoubleSpinBox,
    QFileDialog,
    QFormLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QMainWindow,
    QPlainTextEdit,
    QPushButton,
    QSpinBox,
    QSplitter,
    QStackedWidget,
    QTabWidget,
    QTreeWidget,
    QTreeWidgetItem,
    QVBoxLayout,
    QWidget,
)

from app.device import live_angles
from app.errors import describe, show_error
from app.tools.look import polish
from app.tools.network_result import NetworkResultView
from app.tools.tables import fill_table, result_table
from app.tools.task_panel import TaskPanel
from app.widgets.fields import QuantityEdit
from app.widgets.plots import AngleTraceWidget, PlanView, ResidualBars
from app.widgets.status import set_status
from app.workers import IOThread, TaskRunner
from core.errors import FieldCalError, InputError
from core.network import calibrate_network
from core.project import (
    DockingSettings,
    NetworkSettings,
    Posture,
    ProjectReview,
    SolveSettings,
)
from core.project.schema import posture_index
from core.project.solve import PostureSolution, solve_docking, solve_posture
from core.report import build_report, write_export
from core.units import DisplayUnits, format_angle, format_length

ARCSEC = np.pi / 648000.0
BANNER = "Review — read-only"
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
#: Raw angle traces show at most this much of a posture (postures are a few seconds).
TRACE_WINDOW_S = 120.0

REVIEW_STYLE = """
QLabel#ReviewBanner { border: 3px solid #8a5a00; background: #fff4d6; color: #000000;
    font-size: 15pt; font-weight: 700; padding: 8px 12px; }
"""


def _signed(value: float, decimals: int = 3) -> str:
    """A difference: with its sign (true minus), “0” when it rounds to nothing."""
    if value is None or not np.isfinite(value):
        return "—"
    text = _fmt(value, decimals)
    if float(text.replace("−", "-")) == 0:
        return _fmt(0.0, decimals)
    return text if text.startswith("−") else f"+{text}"


def _fmt(value: float, decimals: int = 3) -> str:
    """A number for a table: fixed decimals, a true minus, never “−0.00”; — when missing."""
    if value is None or not np.isfinite(value):
        return "—"
    return format_length(float(value), "mm", decimals, with_unit=False)


# ---------------------------------------------------------------------------- pages
class _Page(QWidget):
    def __init__(self, title: str, parent=None):
        super().__init__(parent)
        self.layout_ = QVBoxLayout(self)
        self.layout_.setContentsMargins(8, 0, 0, 0)
        self.title = QLabel(title)
        self.title.setObjectName("PageTitle")
        self.title.setWordWrap(True)
        self.layout_.addWidget(self.title)
        self.subtitle = QLabel()
        self.subtitle.setObjectName("PageHint")
        self.subtitle.setWordWrap(True)
        self.layout_.addWidget(self.subtitle)


class OverviewPage(_Page):
    def __init__(self, parent=None):
        super().__init__("Project", parent)
        columns = QHBoxLayout()
        self.layout_.addLayout(columns, 1)
        left = QVBoxLayout()
        columns.addLayout(left, 1)
        self.site = QFormLayout()
        box = QGroupBox("Site")
        box.setLayout(self.site)
        left.addWidget(box)
        self.file_box = QGroupBox("File")
        self.file = QFormLayout(self.file_box)
        left.addWidget(self.file_box)
        left.addStretch(1)
        right = QVBoxLayout()
        columns.addLayout(right, 1)
        right.addWidget(QLabel("<b>Transmitters</b>"))
        self.transmitters = result_table(("Id", "Serial", "Parameters from", "Channel"), True)
        self.transmitters.setMaximumHeight(150)
        right.addWidget(self.transmitters)
        right.addWidget(QLabel("<b>Receiver arrays</b>"))
        self.arrays = result_table(("Id", "Serial", "Receivers", "Probe calibration"), True)
        self.arrays.setMaximumHeight(150)
        right.addWidget(self.arrays)
        right.addWidget(QLabel("<b>Problems found in the file</b>"))
        self.problems = QPlainTextEdit()
        self.problems.setReadOnly(True)
        right.addWidget(self.problems, 1)

    def show_summary(self, review: ProjectReview, units: DisplayUnits) -> None:
        s = review.summary
        m = s.metadata
        self.title.setText(m.project_name or review.path.stem)
        self.subtitle.setText(f"{review.path}")
        for form in (self.site, self.file):
            while form.rowCount():
                form.removeRow(0)
        for label, value in (
            ("Site", m.site),
            ("Operator", m.operator),
            (
                "Instruments",
                "; ".join(f"{i.role}: {i.model} {i.serial}".strip() for i in m.instruments),
            ),
            ("Notes", m.notes),
            ("Units shown", f"{m.length_unit}, {m.angle_unit}"),
        ):
            text = QLabel(value or "—")
            text.setWordWrap(True)
            self.site.addRow(label, text)
        h = s.header
        for label, value in (
            ("Saved", f"{h.modified_utc} (revision {h.revision})"),
            ("Created", h.created_utc),
            ("Written by", f"{h.program} {h.program_version}, schema {h.schema_version}"),
            ("Size", f"{s.size_bytes / 1e6:.2f} MB, {s.event_count:,} raw sweep events"),
            (
                "Holds",
                f"{len(s.points)} points, {len(s.postures)} postures, {len(s.dockings)} "
                f"docking(s), {len(s.networks)} network(s), {len(s.log)} log entries",
            ),
        ):
            text = QLabel(value)
            text.setWordWrap(True)
            self.file.addRow(label, text)
        fill_table(
            self.transmitters,
            [
                [t.id, t.serial or "—", f"{t.source} {t.source_file}".strip(), str(t.channel)]
                for t in s.transmitters
            ],
        )
        rows = []
        for a in s.arrays:
            pc = a.probe_calibration
            probe = (
                f"✔ {len(a.calibration_postures)} postures, RMS {pc.rms_mm:.3f} mm"
                if pc is not None
                else "none"
            )
            rows.append([a.id, a.serial or "—", str(len(a.array)), probe])
        fill_table(self.arrays, rows)
        problems = [f"{p.severity}: {p}" for p in s.problems]
        self.problems.setPlainText("\n".join(problems) or "None — every record read cleanly.")


class PointPage(_Page):
    def __init__(self, parent=None):
        super().__init__("Point", parent)
        self.estimate = QLabel()
        self.estimate.setObjectName("BigNumber")
        self.estimate.setWordWrap(True)
        self.layout_.addWidget(self.estimate)
        self.consistency = QLabel()
        self.consistency.setWordWrap(True)
        self.layout_.addWidget(self.consistency)
        self.layout_.addWidget(
            QLabel("<b>Self-verification (000 Table 4), mm, transmitter frame</b>")
        )
        self.table = result_table(
            ("Posture", "X", "Y", "Z", "ΔX", "ΔY", "ΔZ", "ΔL", "σX", "σY", "σZ"), True
        )
        self.layout_.addWidget(self.table, 1)

    def show_point(self, point, postures) -> None:
        self.title.setText(f"Point {point.name}")
        self.subtitle.setText(
            f"{point.description or ''} — {len(point.postures)} posture(s), "
            f"{sum(1 for p in point.postures if p.excluded)} excluded".strip(" —")
        )
        est = point.estimate
        if est is None:
            self.estimate.setText("No combined estimate stored.")
            self.consistency.setText("")
            self.table.setRowCount(0)
            return
        self.estimate.setText(
            "  ".join(
                f"{a} {v:.2f} ± {s:.2f}" for a, v, s in zip("XYZ", est.point, est.std, strict=True)
            )
            + " mm"
        )
        table = est.verification_table()
        set_status(
            self.consistency,
            "good" if est.consistent else "warn",
            table.consistency,
        )
        rows, status = [], []
        for r in (*table.rows, table.average, table.combined):
            rows.append(
                [
                    ("⚠ " if r.flagged else "") + r.label,
                    *(
                        _fmt(v, 2)
                        for v in (r.x, r.y, r.z, r.dx, r.dy, r.dz, r.dl, r.sx, r.sy, r.sz)
                    ),
                ]
            )
            status.append("warn" if r.flagged else None)
        fill_table(self.table, rows, numeric=range(1, 11), status=status)


class SolveSettingsForm(QWidget):
    """The settings a posture is solved with (``core.project.SolveSettings``), editable."""

    def __init__(self, parent=None):
        super().__init__(parent)
        form = QFormLayout(self)
        form.setContentsMargins(0, 0, 0, 0)
        self.sigma_source = QComboBox()
        self.sigma_source.addItem("capture's standard errors", "capture")
        self.sigma_source.addItem("one fixed σ", "fixed")
        self.sigma = QuantityEdit("angle", "arcsec", 2)
        self.method = QComboBox()
        self.method.addItem("ML on SO(3)", "so3")
        self.method.addItem("000 eq 13 (comparison)", "paper")
        self.reject = QCheckBox("Reject the suspect receiver and solve again")
        self.outliers = QDoubleSpinBox()
        self.outliers.setRange(2.0, 20.0)
        self.outliers.setDecimals(1)
        self.outliers.setSuffix(" robust σ")
        self.min_revolutions = QSpinBox()
        self.min_revolutions.setRange(2, 10000)
        self.period = QComboBox()
        self.period.addItem("strobes (000 eq 4)", "strobes")
        self.period.addItem("fitted clock", "fit")
        form.addRow("Angle weights", self.sigma_source)
        form.addRow("Fixed σ", self.sigma)
        form.addRow("Solver", self.method)
        form.addRow(self.reject)
        form.addRow("Reject angles beyond", self.outliers)
        form.addRow("Fewest revolutions per fan", self.min_revolutions)
        form.addRow("Period from", self.period)
        self.message = QLabel()
        self.message.setObjectName("InlineError")
        self.message.setWordWrap(True)
        form.addRow(self.message)
        self.base = SolveSettings()

    def show_settings(self, settings: SolveSettings) -> None:
        self.base = settings
        self.sigma_source.setCurrentIndex(self.sigma_source.findData(settings.sigma_source))
        self.sigma.set_value(settings.sigma)
        self.method.setCurrentIndex(self.method.findData(settings.method))
        self.reject.setChecked(settings.reject_gross_errors)
        averaging = dict(settings.averaging)
        self.outliers.setValue(float(averaging.get("outlier_threshold", 4.0)))
        self.min_revolutions.setValue(int(averaging.get("min_revolutions", 10)))
        self.period.setCurrentIndex(self.period.findData(averaging.get("period_source", "strobes")))
        self.message.setText("")

    def settings(self) -> SolveSettings:
        """The edited settings (the stored ones with the changes); raises FieldCalError."""
        if self.sigma.value is None or self.sigma.value <= 0:
            raise InputError("The fixed σ must be a positive angle.", "Type it in ″, e.g. 2.")
        averaging = dict(self.base.averaging)
        averaging.update(
            outlier_threshold=self.outliers.value(),
            min_revolutions=self.min_revolutions.value(),
            period_source=self.period.currentData(),
        )
        fields = {f.name: getattr(self.base, f.name) for f in dataclasses.fields(self.base)}
        fields.update(
            sigma_source=self.sigma_source.currentData(),
            sigma=self.sigma.value,
            method=self.method.currentData(),
            reject_gross_errors=self.reject.isChecked(),
            averaging=averaging,
        )
        return SolveSettings(**fields)


def posture_summary(posture: Posture, averaged=None, resection=None):
    """The catalog's summary of a posture (or of a re-solved one): the same numbers the
    project lists."""
    if resection is not None:
        posture = dataclasses.replace(posture, averaged=averaged, resection=resection)
    return posture_index("", "", "", "", posture)


def settings_rows(s: SolveSettings) -> list[tuple[str, str]]:
    """A posture's solve settings as (what, value) rows, in words."""
    a = dict(s.averaging)
    return [
        (
            "Angle weights",
            "capture σ" if s.sigma_source == "capture" else f"σ {s.sigma / ARCSEC:.2f}″",
        ),
        ("Solver", {"so3": "ML on SO(3)", "paper": "000 eq 13"}.get(s.method, s.method)),
        ("Reject suspect", "yes" if s.reject_gross_errors else "no"),
        ("Outlier limit", f"{a.get('outlier_threshold', 4.0):g} robust σ"),
        ("Fewest revolutions", str(a.get("min_revolutions", 10))),
        ("Period from", str(a.get("period_source", "strobes"))),
    ]


def settings_text(s: SolveSettings) -> str:
    return ", ".join(f"{what.lower()} {value}" for what, value in settings_rows(s))


def comparison_rows(stored, again, stored_settings, new_settings):
    """Rows of the side-by-side table: (what, stored, re-solved, difference)."""
    rows = [
        [what, a, b, "" if a == b else "changed"]
        for (what, a), (_, b) in zip(
            settings_rows(stored_settings), settings_rows(new_settings), strict=True
        )
    ]

    def number(label, a, b, decimals=3, unit=""):
        diff = b - a if np.isfinite(a) and np.isfinite(b) else np.nan
        rows.append(
            [
                f"{label}{f' ({unit})' if unit else ''}",
                _fmt(a, decimals),
                _fmt(b, decimals),
                _signed(diff, decimals),
            ]
        )

    for axis in "xyz":
        number(
            f"Probe {axis.upper()}",
            getattr(stored, f"probe_{axis}"),
            getattr(again, f"probe_{axis}"),
            3,
            "mm",
        )
    for axis in "xyz":
        number(
            f"σ{axis.upper()}",
            getattr(stored, f"probe_s{axis}"),
            getattr(again, f"probe_s{axis}"),
            3,
            "mm",
        )
    number("Variance factor σ̂0²", stored.variance_factor, again.variance_factor, 3)
    number("RMS angle residual", stored.rms_rad / ARCSEC, again.rms_rad / ARCSEC, 3, "″")
    number("Receivers used", stored.receivers_used, again.receivers_used, 0)
    return rows


class PostureView(_Page):
    """One posture: stored result, raw angle traces per receiver, re-solve side by side."""

    resolve_requested = Signal(object)  # SolveSettings

    def __init__(self, parent=None):
        super().__init__("Posture", parent)
        self.posture: Posture | None = None
        self.loading = QLabel()
        self.layout_.addWidget(self.loading)
        self.tabs = QTabWidget()
        self.layout_.addWidget(self.tabs, 1)
        # Result.
        result = QWidget()
        row = QHBoxLayout(result)
        row.setContentsMargins(0, 4, 0, 0)
        self.result_table = result_table(("Stored result", "Value"), True)
        row.addWidget(self.result_table, 1)
        self.bars = ResidualBars("Angle residuals per receiver (fan 1 left, fan 2 right)", "″")
        self.bars.plot.getAxis("left").enableAutoSIPrefix(False)
        row.addWidget(self.bars, 1)
        self.tabs.addTab(result, "Stored result")
        # Traces.
        traces = QWidget()
        column = QVBoxLayout(traces)
        column.setContentsMargins(0, 4, 0, 0)
        self.trace_note = QLabel()
        self.trace_note.setWordWrap(True)
        column.addWidget(self.trace_note)
        self.traces = AngleTraceWidget([], window_s=TRACE_WINDOW_S)
        for plot in self.traces.plots:
            plot.setLabel("bottom", "time before the end of the capture", units="s")
        column.addWidget(self.traces, 1)
        self.tabs.addTab(traces, "Raw angle traces")
        # Re-solve.
        again = QWidget()
        row = QHBoxLayout(again)
        row.setContentsMargins(0, 4, 0, 0)
        left = QVBoxLayout()
        self.form = SolveSettingsForm()
        self.form.setMaximumWidth(470)
        left.addWidget(self.form)
        self.resolve_button = QPushButton("Re-solve from the raw events (F5)")
        self.resolve_button.setObjectName("Primary")
        left.addWidget(self.resolve_button)
        left.addStretch(1)
        row.addLayout(left, 2)
        right = QVBoxLayout()
        self.compare_note = QLabel("The stored result is not changed by re-solving.")
        self.compare_note.setWordWrap(True)
        right.addWidget(self.compare_note)
        self.compare = result_table(("", "Stored", "Re-solved", "Change"), True)
        right.addWidget(self.compare, 1)
        row.addLayout(right, 3)
        self.tabs.addTab(again, "Re-solve")
        self.resolve_button.clicked.connect(self._resolve)

    def show_loading(self, row) -> None:
        self.posture = None
        self.title.setText(f"{row.owner_name} · {row.label or row.posture_id}")
        self.subtitle.setText(
            f"{row.posture_id} · captured {row.captured_utc or '—'} · transmitter "
            f"{row.transmitter_id} · array {row.array_id} · {row.event_count:,} raw events"
            + (" · excluded from its point" if row.excluded else "")
        )
        set_status(self.loading, "idle", "Reading the posture and its raw events from the file…")
        self.result_table.setRowCount(0)
        self.compare.setRowCount(0)
        self.resolve_button.setEnabled(False)

    def show_posture(self, posture: Posture, events, transmitter, array) -> None:
        self.posture = posture
        self.events = events
        self.transmitter = transmitter
        self.array = array
        self.loading.setText("")
        self.loading.setVisible(False)
        r = posture.resection
        summary = posture_summary(posture)
        if r is None:
            rows = [["Result", "not solved"]]
        else:
            rows = [
                ["Probe X, Y, Z (mm, tx frame)", ", ".join(f"{v:.3f}" for v in r.translation)],
                ["σ X, Y, Z (mm)", ", ".join(f"{v:.3f}" for v in r.probe_std)],
                ["Variance factor σ̂0²", f"{r.variance_factor:.3f}"],
                ["RMS angle residual", f"{summary.rms_rad / ARCSEC:.3f}″"],
                ["Receivers used", f"{summary.receivers_used} of {len(r.used)}"],
                ["Redundancy", str(r.redundancy)],
                ["Solver", f"{r.method}, start {r.initial_method}, {r.iterations} iterations"],
                [
                    "Suspect receiver",
                    ", ".join(array.array.names[i] for i in np.flatnonzero(r.gross_errors))
                    or "none",
                ],
                ["Settings", settings_text(posture.settings)],
            ]
            if posture.averaged is not None:
                a = posture.averaged
                rows.append(
                    [
                        "Capture",
                        f"{a.revolutions} revolutions, {a.duration_s:.2f} s, "
                        f"{a.total_rejected} events rejected",
                    ]
                )
            names = list(array.array.names)
            self.bars.set_residuals(names, r.residuals / ARCSEC, flagged=r.gross_errors, limit=None)
        fill_table(self.result_table, rows)
        self.form.show_settings(posture.settings)
        self.resolve_button.setEnabled(True)
        self._show_traces(events, transmitter, array)

    def _show_traces(self, events, transmitter, array) -> None:
        names = list(array.array.names)
        self.traces.set_receivers(names)
        mine = events.events[events.events["transmitter"] == transmitter.channel]
        if len(mine) == 0:
            self.trace_note.setText("No events of this posture's transmitter were recorded.")
            return
        sample = live_angles(mine, events.tick_hz)
        lookup = {int(c): k for k, c in enumerate(array.receiver_ids)}
        index = np.array([lookup.get(int(r), -1) for r in sample.receiver])
        self.traces.append(index, sample.time_s, sample.theta)
        others = len(events) - len(mine)
        span = float(np.ptp(sample.time_s))
        self.trace_note.setText(
            f"{len(mine):,} sweeps of transmitter {transmitter.id} (channel "
            f"{transmitter.channel}) over {span:.2f} s, each receiver's scan angles about "
            "their median"
            + (f"; {others:,} events of other transmitters not shown" if others else "")
            + (f"; the last {TRACE_WINDOW_S:g} s are drawn" if span > TRACE_WINDOW_S else "")
            + "."
        )

    def _resolve(self) -> None:
        try:
            settings = self.form.settings()
        except FieldCalError as error:
            self.form.message.setText(f"✖ {error.message} {error.hint or ''}".strip())
            return
        self.form.message.setText("")
        self.resolve_requested.emit(settings)

    def show_comparison(self, solution: PostureSolution) -> None:
        stored = posture_summary(self.posture)
        again = posture_summary(self.posture, solution.averaged, solution.resection)
        rows = comparison_rows(stored, again, self.posture.settings, solution.settings)
        fill_table(self.compare, rows, numeric=(1, 2, 3))
        set_status(
            self.compare_note,
            "good",
            "Re-solved from the raw events; the stored result is unchanged.",
        )


class DockingPage(_Page):
    """A docking: parameters, residuals (000 Tables 5–6), plan view; re-solve beside it."""

    resolve_requested = Signal(object)  # DockingSettings

    def __init__(self, parent=None):
        super().__init__("Docking", parent)
        self.tabs = QTabWidget()
        self.layout_.addWidget(self.tabs, 1)
        stored = QWidget()
        row = QHBoxLayout(stored)
        row.setContentsMargins(0, 4, 0, 0)
        left = QVBoxLayout()
        self.parameters = result_table(("Parameter", "Value", "σ"), True)
        self.parameters.setMaximumHeight(290)
        left.addWidget(self.parameters)
        self.points = result_table(
            ("Point", "Use", "ΔX (mm)", "ΔY (mm)", "ΔZ (mm)", "|Δ| (mm)", "max |w|")
        )
        left.addWidget(self.points, 1)
        row.addLayout(left, 3)
        self.plan = PlanView("Residuals in plan")
        row.addWidget(self.plan, 2)
        self.tabs.addTab(stored, "Stored docking")
        again = QWidget()
        row = QHBoxLayout(again)
        row.setContentsMargins(0, 4, 0, 0)
        left = QVBoxLayout()
        form = QFormLayout()
        self.scale = QComboBox()
        self.scale.addItem("estimated (7 parameters)", True)
        self.scale.addItem("fixed at 1 (rigid, 6 parameters)", False)
        self.robust = QCheckBox("Robust (IGG weights, 001 eq 42)")
        self.alpha = QComboBox()
        for a in (0.001, 0.01, 0.05):
            self.alpha.addItem(f"α = {a:g}", a)
        form.addRow("Scale", self.scale)
        form.addRow(self.robust)
        form.addRow("w-test", self.alpha)
        left.addLayout(form)
        self.resolve_button = QPushButton("Re-solve the docking (F5)")
        self.resolve_button.setObjectName("Primary")
        left.addWidget(self.resolve_button)
        left.addStretch(1)
        row.addLayout(left, 2)
        right = QVBoxLayout()
        self.compare_note = QLabel("The stored docking is not changed by re-solving.")
        self.compare_note.setWordWrap(True)
        right.addWidget(self.compare_note)
        self.compare = result_table(("", "Stored", "Re-solved", "Change"), True)
        right.addWidget(self.compare, 1)
        row.addLayout(right, 3)
        self.tabs.addTab(again, "Re-solve")
        self.record = None
        self.resolve_button.clicked.connect(self._resolve)

    def show_docking(self, record, control_points) -> None:
        self.record = record
        est = record.estimate
        self.title.setText(f"Docking {record.label or record.id}")
        self.subtitle.setText(
            f"{record.id} · solved {record.solved_utc or '—'} · control points "
            f"{control_points.source_file or control_points.id} · scale "
            + ("estimated" if record.settings.scale is True else f"held at {record.settings.scale}")
        )
        self.scale.setCurrentIndex(0 if record.settings.scale is True else 1)
        options = dict(record.settings.options)
        self.robust.setChecked(bool(options.get("robust", False)))
        self.alpha.setCurrentIndex(max(0, self.alpha.findData(options.get("alpha", 0.001))))
        if est is None:
            self.parameters.setRowCount(0)
            self.points.setRowCount(0)
            return
        fill_table(self.parameters, self.parameter_rows(est), numeric=(1, 2))
        p = est.points
        rows, status = [], []
        for k, name in enumerate(p.ids):
            flagged = est.suspect == name
            rows.append(
                [
                    ("⚠ " if flagged else "") + name,
                    p.use[k],
                    *(_fmt(v, 2) for v in p.residuals[k]),
                    _fmt(p.lengths[k], 2),
                    _fmt(p.w_max[k], 2),
                ]
            )
            status.append("warn" if flagged else None)
        fill_table(self.points, rows, numeric=(2, 3, 4, 5, 6), status=status)
        self.plan.set_vectors(
            p.ids,
            p.target[:, 0] / 1000,
            p.target[:, 1] / 1000,
            p.residuals[:, 0],
            p.residuals[:, 1],
            p.use,
            flagged=[est.suspect == i for i in p.ids],
        )

    @staticmethod
    def parameter_rows(est) -> list[list[str]]:
        params = est.parameters()
        rows = []
        for name, unit, value, std in zip(
            params.names, params.units, params.values, params.std, strict=True
        ):
            if unit == "rad":
                rows.append(
                    [
                        f"{name} (°)",
                        format_angle(value, "deg", 6, with_unit=False),
                        f"{std / ARCSEC:.2f}″",
                    ]
                )
            elif unit == "mm":
                rows.append(
                    [f"{name} (m)", format_length(value, "m", 4, with_unit=False), f"{std:.2f} mm"]
                )
            else:
                rows.append([f"{name} ({unit})", f"{value:.2f}", f"{std:.2f} ppm"])
        rows.append(["σ̂0² (redundancy)", f"{est.variance_factor:.3f} ({est.redundancy})", ""])
        if len(est.check):
            rows.append(["Check points RMS ΔL (mm)", f"{est.check.rms[3]:.2f}", ""])
        return rows

    def _resolve(self) -> None:
        options = dict(self.record.settings.options)
        options.update(robust=self.robust.isChecked(), alpha=self.alpha.currentData())
        self.resolve_requested.emit(DockingSettings(self.scale.currentData(), options))

    def show_comparison(self, estimate, settings: DockingSettings) -> None:
        stored = self.parameter_rows(self.record.estimate)
        again = self.parameter_rows(estimate)
        rows = [
            [
                "Settings",
                self._settings_text(self.record.settings),
                self._settings_text(settings),
                "",
            ]
        ]
        stored_p = self.record.estimate.parameters()
        again_p = estimate.parameters()
        for k, (a, b) in enumerate(zip(stored, again, strict=True)):
            if k < 7:
                diff = again_p.values[k] - stored_p.values[k]
                unit = stored_p.units[k]
                text = (
                    f"{_signed(diff / ARCSEC, 2)}″"
                    if unit == "rad"
                    else f"{_signed(diff, 2)} {unit}"
                )
                rows.append([a[0], f"{a[1]} ± {a[2]}", f"{b[1]} ± {b[2]}", text])
            else:
                rows.append([a[0], a[1], b[1], ""])
        rows.append(
            [
                "Suspect point",
                self.record.estimate.suspect or "none",
                estimate.suspect or "none",
                "",
            ]
        )
        fill_table(self.compare, rows, numeric=(1, 2, 3))
        set_status(self.compare_note, "good", "Re-solved; the stored docking is unchanged.")

    @staticmethod
    def _settings_text(settings: DockingSettings) -> str:
        o = dict(settings.options)
        scale = "scale estimated" if settings.scale is True else f"scale {settings.scale}"
        return (
            f"{scale}, {'IGG' if o.get('robust') else 'least squares'}, α {o.get('alpha', 0.001):g}"
        )


class NetworkPage(_Page):
    resolve_requested = Signal(object)  # NetworkSettings

    ALGORITHMS = (
        ("LM, angle residuals", {"algorithm": "lm", "form": "angle"}),
        ("LM, 001's plane residuals", {"algorithm": "lm", "form": "paper"}),
        ("PSO, 001's particle swarm", {"algorithm": "pso"}),
    )

    def __init__(self, units: DisplayUnits, parent=None):
        super().__init__("Network calibration", parent)
        self.tabs = QTabWidget()
        self.layout_.addWidget(self.tabs, 1)
        self.view = NetworkResultView(units)
        self.tabs.addTab(self.view, "Stored calibration")
        again = QWidget()
        row = QHBoxLayout(again)
        left = QVBoxLayout()
        form = QFormLayout()
        self.algorithm = QComboBox()
        for text, _ in self.ALGORITHMS:
            self.algorithm.addItem(text)
        self.allow_weak = QCheckBox("Solve a weak set-up too")
        form.addRow("Solver", self.algorithm)
        form.addRow(self.allow_weak)
        left.addLayout(form)
        self.resolve_button = QPushButton("Re-solve the network (F5)")
        self.resolve_button.setObjectName("Primary")
        left.addWidget(self.resolve_button)
        left.addStretch(1)
        row.addLayout(left, 2)
        right = QVBoxLayout()
        self.compare_note = QLabel("The stored calibration is not changed by re-solving.")
        self.compare_note.setWordWrap(True)
        right.addWidget(self.compare_note)
        self.compare = result_table(("", "Stored", "Re-solved", "Change"), True)
        right.addWidget(self.compare, 1)
        row.addLayout(right, 3)
        self.tabs.addTab(again, "Re-solve")
        self.record = None
        self.resolve_button.clicked.connect(self._resolve)

    def show_network(self, record) -> None:
        self.record = record
        self.title.setText(f"Network {record.label or record.id}")
        options = dict(record.settings.options)
        self.subtitle.setText(
            f"{record.id} · solved {record.solved_utc or '—'} · "
            f"{len(record.problem.transmitters)} transmitters, "
            f"{record.problem.angles.shape[1]} receivers · options {options or 'defaults'}"
        )
        if record.calibration is not None:
            self.view.show_result(record.calibration, record.problem)
        key = {"algorithm": options.get("algorithm", "lm")}
        index = next(
            (
                k
                for k, (_, o) in enumerate(self.ALGORITHMS)
                if o["algorithm"] == key["algorithm"]
                and o.get("form", "angle") == options.get("form", "angle")
            ),
            0,
        )
        self.algorithm.setCurrentIndex(index)
        self.allow_weak.setChecked(bool(options.get("allow_weak", False)))

    def _resolve(self) -> None:
        options = dict(self.record.settings.options)
        options.pop("form", None)
        options.update(self.ALGORITHMS[self.algorithm.currentIndex()][1])
        options["allow_weak"] = self.allow_weak.isChecked()
        self.resolve_requested.emit(NetworkSettings(options))

    def show_comparison(self, calibration, settings: NetworkSettings) -> None:
        stored = self.record.calibration
        rows = [
            [
                "Settings",
                str(dict(self.record.settings.options) or "defaults"),
                str(dict(settings.options)),
                "",
            ],
        ]

        def number(label, a, b, decimals=3):
            rows.append([label, _fmt(a, decimals), _fmt(b, decimals), _signed(b - a, decimals)])

        number("Variance factor σ̂0²", stored.variance_factor, calibration.variance_factor)
        number("Iterations", stored.iterations, calibration.iterations, 0)
        number("Positioning check RMS (mm)", stored.check.rms, calibration.check.rms)
        for k, name in enumerate(stored.transmitter_names):
            shift = float(
                np.linalg.norm(calibration.stations[k].translation - stored.stations[k].translation)
            )
            rows.append(
                [
                    f"{name} position (mm)",
                    ", ".join(f"{v:.2f}" for v in stored.stations[k].translation),
                    ", ".join(f"{v:.2f}" for v in calibration.stations[k].translation),
                    f"moved {shift:.3f} mm",
                ]
            )
        fill_table(self.compare, rows, numeric=(1, 2, 3))
        set_status(self.compare_note, "good", "Re-solved; the stored calibration is unchanged.")


class LogPage(_Page):
    def __init__(self, parent=None):
        super().__init__("Log", parent)
        self.filter = QLineEdit()
        self.filter.setPlaceholderText("Filter: type a word (user, action, point …)")
        self.layout_.addWidget(self.filter)
        self.table = result_table(
            ("Time (UTC)", "User", "Computer", "Action", "Target", "Detail"), True
        )
        self.layout_.addWidget(self.table, 1)
        self.entries = ()
        self.filter.textChanged.connect(lambda *_: self._show())

    def show_log(self, entries) -> None:
        self.entries = tuple(entries)
        self.subtitle.setText(f"{len(self.entries)} entries: everything the crew did, in order.")
        self._show()

    def _show(self) -> None:
        word = self.filter.text().strip().lower()
        rows = [
            [e.time_utc, e.user, e.host, e.action, e.target, e.detail]
            for e in self.entries
            if not word or word in " ".join((e.user, e.host, e.action, e.target, e.detail)).lower()
        ]
        fill_table(self.table, rows)


# ---------------------------------------------------------------------------- the window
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
        self.empty = _Page("Nothing open")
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
