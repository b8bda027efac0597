"""A stored network calibration in review, re-solved beside it."""

from __future__ import annotations

import numpy as np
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
from app.tools.network_result import NetworkResultView
from app.widgets.status import set_status
from app.widgets.tables import fill_table
from core.project import (
    NetworkSettings,
)
from core.units import DisplayUnits


class NetworkPage(ReviewPage):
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
        add_comparison(
            self,
            row,
            left,
            "Re-solve the network (F5)",
            "The stored calibration is not changed by re-solving.",
        )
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
            rows.append([label, fmt(a, decimals), fmt(b, decimals), signed(b - a, decimals)])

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
