"""A stored posture in review: its capture, its solve settings, and a re-solve beside it."""

from __future__ import annotations

import dataclasses

import numpy as np
from PySide6.QtCore import Signal
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QDoubleSpinBox,
    QFormLayout,
    QHBoxLayout,
    QLabel,
    QSpinBox,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from app.device import live_angles
from app.review.common import TRACE_WINDOW_S, ReviewPage, add_comparison, fmt, signed
from app.widgets.fields import QuantityEdit
from app.widgets.plots import AngleTraceWidget, ResidualBars
from app.widgets.status import set_status
from app.widgets.tables import fill_table, result_table
from core.errors import FieldCalError, InputError
from core.project import (
    Posture,
    SolveSettings,
)
from core.project.schema import posture_index
from core.project.solve import PostureSolution
from core.units import ARCSEC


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
                fmt(a, decimals),
                fmt(b, decimals),
                signed(diff, decimals),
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


class PostureView(ReviewPage):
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
        add_comparison(
            self,
            row,
            left,
            "Re-solve from the raw events (F5)",
            "The stored result is not changed by re-solving.",
        )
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
