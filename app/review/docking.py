"""A stored docking in review: its transform, residuals and plan view, re-solved beside it."""

from __future__ import annotations

from PySide6.QtCore import Signal
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QFormLayout,
    QHBoxLayout,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from app.review.common import ReviewPage, add_comparison, fmt, signed
from app.widgets.plots import PlanView
from app.widgets.status import set_status
from app.widgets.tables import fill_table, result_table
from core.project import (
    DockingSettings,
)
from core.units import ARCSEC, format_angle, format_length


class DockingPage(ReviewPage):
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
        add_comparison(
            self,
            row,
            left,
            "Re-solve the docking (F5)",
            "The stored docking is not changed by re-solving.",
        )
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
        fill_table(self.parameters, self.parameter_rows(est, self.angle_unit), numeric=(1, 2))
        p = est.points
        rows, status = [], []
        for k, name in enumerate(p.ids):
            flagged = est.suspect == name
            rows.append(
                [
                    ("⚠ " if flagged else "") + name,
                    p.use[k],
                    *(fmt(v, 2) for v in p.residuals[k]),
                    fmt(p.lengths[k], 2),
                    fmt(p.w_max[k], 2),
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

    angle_unit = "deg"  # set to the project's when a project is shown

    @staticmethod
    def parameter_rows(est, angle_unit: str = "deg") -> list[list[str]]:
        params = est.parameters()
        rows = []
        symbol = {"deg": "°", "gon": "gon", "arcsec": "″"}[angle_unit]
        decimals = {"deg": 6, "gon": 6, "arcsec": 2}[angle_unit]
        for name, unit, value, std in zip(
            params.names, params.units, params.values, params.std, strict=True
        ):
            if unit == "rad":
                rows.append(
                    [
                        f"{name} ({symbol})",
                        format_angle(value, angle_unit, decimals, with_unit=False),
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
        stored = self.parameter_rows(self.record.estimate, self.angle_unit)
        again = self.parameter_rows(estimate, self.angle_unit)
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
                    f"{signed(diff / ARCSEC, 2)}″" if unit == "rad" else f"{signed(diff, 2)} {unit}"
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
