"""The calibrated network as a crew and an inspector read it: every parameter with its
standard deviation, the residuals and their tests, the a-posteriori variance factor, how
the solver got there, and every receiver positioned again with the calibrated stations."""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import Qt
from PySide6.QtWidgets import (
    QComboBox,
    QGridLayout,
    QHBoxLayout,
    QLabel,
    QPlainTextEdit,
    QSplitter,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from app.tools.network_sources import NetworkObservations
from app.widgets.plots import ResidualBars
from app.widgets.status import set_status
from app.widgets.tables import fill_table, result_table
from core.network import NetworkCalibration, NetworkProblem
from core.network.model import INTERNAL_NAMES, POSE_NAMES
from core.units import ARCSEC, DisplayUnits, format_angle, format_length

PARAMETER_WORDS = {
    "rx": "attitude about X",
    "ry": "attitude about Y",
    "rz": "attitude about Z (heading)",
    "x": "X",
    "y": "Y",
    "z": "Z",
    "phi1": "φ1 (fan 1 inclination)",
    "phi2": "φ2 (fan 2 inclination)",
    "theta_off": "θoff (fan offset)",
    "delta_z": "Δz (fan 2 on the axis)",
}


def _big(title: str) -> tuple[QWidget, QLabel]:
    box = QWidget()
    layout = QVBoxLayout(box)
    layout.setContentsMargins(4, 0, 4, 0)
    caption = QLabel(title)
    caption.setObjectName("PageHint")
    caption.setWordWrap(True)
    value = QLabel("—")
    value.setObjectName("BigNumber")
    layout.addWidget(caption)
    layout.addWidget(value)
    return box, value


class NetworkResultView(QWidget):
    """Shows one :class:`core.network.NetworkCalibration`."""

    def __init__(self, units: DisplayUnits | None = None, parent=None):
        """Builds the network result view in the order the crew reads it, top to bottom. It is long
        because a layout is: splitting it would scatter one screen over many methods."""
        super().__init__(parent)
        self.units = units or DisplayUnits()
        self.calibration: NetworkCalibration | None = None
        self.problem: NetworkProblem | None = None
        self.observations: NetworkObservations | None = None
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.headline = QLabel()
        self.headline.setObjectName("Instruction")
        self.headline.setWordWrap(True)
        layout.addWidget(self.headline)

        numbers = QGridLayout()
        boxes = [
            ("A-posteriori variance factor σ̂0²", "variance"),
            ("Redundancy (equations − unknowns)", "redundancy"),
            ("Iterations · evaluations", "iterations"),
            ("Positioning check, RMS", "check_rms"),
        ]
        self.numbers: dict[str, QLabel] = {}
        for c, (title, key) in enumerate(boxes):
            box, value = _big(title)
            numbers.addWidget(box, 0, c)
            self.numbers[key] = value
        layout.addLayout(numbers)

        self.tabs = QTabWidget()
        layout.addWidget(self.tabs, 1)
        # Parameters.
        self.parameters = result_table(("Parameter", "Value", "σ", "Status"), True)
        self.tabs.addTab(self.parameters, "Parameters")
        # Angle residuals.
        residuals = QWidget()
        column = QVBoxLayout(residuals)
        column.setContentsMargins(0, 4, 0, 0)
        pick = QHBoxLayout()
        pick.addWidget(QLabel("Residuals of transmitter"))
        self.residual_station = QComboBox()
        self.residual_station.setMinimumWidth(110)
        pick.addWidget(self.residual_station)
        self.residual_note = QLabel()
        self.residual_note.setWordWrap(True)
        pick.addWidget(self.residual_note, 1)
        column.addLayout(pick)
        split = QSplitter(Qt.Orientation.Horizontal)
        self.bars = ResidualBars("Angle residuals, fan 1 and fan 2", "″")
        split.addWidget(self.bars)
        self.residual_table = result_table(("Receiver", "θ1 (″)", "w", "θ2 (″)", "w"))
        split.addWidget(self.residual_table)
        split.setSizes([520, 460])
        column.addWidget(split, 1)
        self.tabs.addTab(residuals, "Angle residuals")
        # Distances and known points.
        scale = QWidget()
        row = QHBoxLayout(scale)
        row.setContentsMargins(0, 4, 0, 0)
        self.distance_table = result_table(("From", "To", "Known (mm)", "Adjusted − known"), True)
        self.point_table = result_table(("Receiver", "ΔX", "ΔY", "ΔZ", "|Δ|"), True)
        row.addWidget(self.distance_table, 1)
        row.addWidget(self.point_table, 1)
        self.tabs.addTab(scale, "Distances and points")
        # Positioning check.
        check = QWidget()
        column = QVBoxLayout(check)
        column.setContentsMargins(0, 4, 0, 0)
        explain = QLabel(
            "Every receiver intersected again from its own angles with the calibrated stations, "
            "as points will be measured later: Δ = intersected − adjusted position, σ of the "
            "intersected position."
        )
        explain.setWordWrap(True)
        column.addWidget(explain)
        self.check_table = result_table(("Receiver",), True)
        column.addWidget(self.check_table, 1)
        self.tabs.addTab(check, "Positioning check")
        # Notes.
        self.notes = QPlainTextEdit()
        self.notes.setReadOnly(True)
        self.tabs.addTab(self.notes, "How it was solved")
        self.residual_station.currentIndexChanged.connect(lambda *_: self._show_residuals())
        self.clear()

    # ---------------------------------------------------------------- formatting
    def _angle(self, rad: float) -> str:
        return format_angle(rad, self.units.angle)

    def _length(self, mm: float, decimals: int = 3) -> str:
        if self.units.length == "m":
            return format_length(mm, "m", decimals + 3)
        return format_length(mm, "mm", decimals)

    @staticmethod
    def _arcsec(rad: float) -> str:
        return format_angle(rad, "arcsec", 2)

    # ---------------------------------------------------------------- showing
    def clear(self) -> None:
        self.calibration = None
        self.problem = None
        set_status(self.headline, "idle", "No calibration yet. Check the set-up, then Solve.")
        for label in self.numbers.values():
            label.setText("—")
        for table in (
            self.parameters,
            self.residual_table,
            self.distance_table,
            self.point_table,
            self.check_table,
        ):
            table.setRowCount(0)
        self.residual_station.clear()
        self.notes.setPlainText("")
        self.bars.set_residuals([], np.zeros((0, 2)))

    def show_result(
        self,
        calibration: NetworkCalibration,
        problem: NetworkProblem,
        observations: NetworkObservations | None = None,
    ) -> None:
        self.calibration = calibration
        self.problem = problem
        self.observations = observations
        cal = calibration
        algorithm = {"lm": "least squares (LM)", "pso": "particle swarm (PSO, 001)"}[cal.algorithm]
        form = (
            "angle residuals (maximum likelihood)"
            if cal.form == "angle"
            else "001's plane residuals"
        )
        text = (
            f"Calibrated by {algorithm} on {form}: {len(cal.stations)} transmitters, "
            f"{len(cal.receivers)} receivers, gauge "
            + ("001 (T1's origin and axis, X towards T2)" if cal.gauge == "001" else "known points")
            + "."
        )
        if cal.suspect is not None:
            k, m, j = cal.suspect
            w = cal.normalized_residuals[k, m, j]
            set_status(
                self.headline,
                "warn",
                text
                + f" Suspect observation: {cal.transmitter_names[k]} → {cal.receiver_names[m]}, "
                f"fan {j + 1} (w = {w:+.2f}, beyond ±{cal.critical_value:.2f}). Check that "
                "receiver's view of that transmitter and capture again, or leave the receiver out.",
            )
        else:
            set_status(self.headline, "good", text + " No suspect observation (w-test, α = 0.001).")
        self.numbers["variance"].setText(f"{cal.variance_factor:.3g}")
        self.numbers["redundancy"].setText(str(cal.redundancy))
        self.numbers["iterations"].setText(f"{cal.iterations} · {cal.evaluations}")
        rms = cal.check.rms
        if not np.isfinite(rms):
            self.numbers["check_rms"].setText("—")
        elif rms < 0.0005:
            self.numbers["check_rms"].setText(f"< {self._length(0.001, 3)}")
        else:
            self.numbers["check_rms"].setText(self._length(rms, 3))
        self._show_parameters()
        self.residual_station.blockSignals(True)
        self.residual_station.clear()
        self.residual_station.addItems(list(cal.transmitter_names))
        if cal.suspect is not None:
            self.residual_station.setCurrentIndex(cal.suspect[0])
        self.residual_station.blockSignals(False)
        self._show_residuals()
        self._show_scale()
        self._show_check()
        self._show_notes()

    def _show_parameters(self) -> None:
        cal = self.calibration
        estimated = {name: (value, std, unit) for name, value, std, unit in cal.parameters()}
        rows, status = [], []
        for k, name in enumerate(cal.transmitter_names):
            station = cal.stations[k]
            attitudes = cal.attitudes[k]
            for i, what in enumerate(POSE_NAMES):
                key = f"{name}.{what}"
                if i < 3:
                    value = self._angle(attitudes[i])
                else:
                    value = self._length(station.translation[i - 3])
                if key in estimated:
                    _, std, unit = estimated[key]
                    sigma = self._arcsec(std) if unit == "rad" else self._length(std)
                    flag = "estimated"
                else:
                    sigma, flag = "—", "fixed by the gauge"
                rows.append([f"{name} {PARAMETER_WORDS[what]}", value, sigma, flag])
                status.append(None)
            for i, what in enumerate(INTERNAL_NAMES):
                key = f"{name}.{what}"
                raw = cal.internals[k, i]
                value = self._length(raw, 4) if what == "delta_z" else self._angle(raw)
                if key in estimated:
                    _, std, unit = estimated[key]
                    sigma = self._arcsec(std) if unit == "rad" else self._length(std, 4)
                    rows.append([f"{name} {PARAMETER_WORDS[what]}", value, sigma, "estimated"])
                else:
                    rows.append([f"{name} {PARAMETER_WORDS[what]}", value, "—", "as entered"])
                status.append(None)
        for m, name in enumerate(cal.receiver_names):
            std = cal.receiver_std[m]
            fixed = not np.any(std > 0)
            for i, axis in enumerate("XYZ"):
                rows.append(
                    [
                        f"receiver {name} {axis}",
                        self._length(cal.receivers[m, i]),
                        "—" if fixed else self._length(std[i]),
                        "fixed (known point)" if fixed else "estimated",
                    ]
                )
                status.append(None)
        fill_table(self.parameters, rows, numeric=(1, 2), status=status)

    def _value(self, mm: float, decimals: int = 3) -> str:
        """A length as a bare number in the display unit (the header names the unit)."""
        unit = self.units.length
        return format_length(mm, unit, decimals + (3 if unit == "m" else 0), with_unit=False)

    def _show_residuals(self) -> None:
        cal = self.calibration
        k = self.residual_station.currentIndex()
        if cal is None or k < 0:
            return
        residuals = cal.residuals[k] / ARCSEC
        w = cal.normalized_residuals[k]
        flagged = np.nan_to_num(np.abs(w)).max(axis=1) > cal.critical_value
        names = list(cal.receiver_names)
        # Many receivers (scale bars): the bars show at most 60, the table all.
        shown = slice(0, min(len(names), 60))
        self.bars.set_residuals(names[shown], residuals[shown], flagged=flagged[shown])
        rows, status = [], []
        for m, name in enumerate(names):
            cells = [f"⚠ {name}" if flagged[m] else name]
            for j in range(2):
                if np.isfinite(residuals[m, j]):
                    cells += [f"{residuals[m, j]:+.3f}", f"{w[m, j]:+.2f}"]
                else:
                    cells += ["not seen", ""]
            rows.append(cells)
            status.append("warn" if flagged[m] else None)
        fill_table(self.residual_table, rows, numeric=(1, 2, 3, 4), status=status)
        observed = np.isfinite(residuals)
        rms = float(np.sqrt(np.mean(residuals[observed] ** 2))) if observed.any() else np.nan
        self.residual_note.setText(
            f"{int(observed.sum())} angles, RMS {rms:.3f}″. Left bar fan 1, right bar fan 2; "
            f"|w| beyond {cal.critical_value:.2f} is marked ⚠ (red bars)."
            + (f" Bars show the first 60 of {len(names)} receivers." if len(names) > 60 else "")
        )

    def _show_scale(self) -> None:
        cal = self.calibration
        unit = self.units.length
        self.distance_table.setHorizontalHeaderLabels(
            ["From", "To", f"Known ({unit})", f"Adjusted − known ({unit})"]
        )
        rows = []
        for (a, b, known), d in zip(self._distance_pairs(), cal.distance_residuals, strict=True):
            rows.append([a, b, self._value(known), self._value(d, 4)])
        fill_table(self.distance_table, rows, numeric=(2, 3))
        self.point_table.setHorizontalHeaderLabels(
            ["Receiver", *(f"Δ{axis} ({unit})" for axis in "XYZ"), f"|Δ| ({unit})"]
        )
        rows = []
        for name, d in zip(self._known_names(), cal.known_point_residuals, strict=True):
            rows.append(
                [name, *(self._value(v, 4) for v in d), self._value(float(np.linalg.norm(d)), 4)]
            )
        fill_table(self.point_table, rows, numeric=(1, 2, 3, 4))

    def _distance_pairs(self):
        problem = self.problem
        if problem is None:
            return []
        names = problem.receiver_names
        return [(names[d.first], names[d.second], d.distance) for d in problem.distances]

    def _known_names(self):
        problem = self.problem
        if problem is None:
            return []
        return [problem.receiver_names[p.receiver] for p in problem.known_points]

    def _show_check(self) -> None:
        cal = self.calibration
        check = cal.check
        obs = self.observations
        unit = self.units.length
        truth = obs.truth_receivers if obs is not None else None
        columns = ["Receiver", "Seen by"]
        columns += [f"Δ{axis} ({unit})" for axis in "XYZ"] + [f"|Δ| ({unit})"]
        columns += [f"σ{axis} ({unit})" for axis in "XYZ"]
        if truth is not None:
            columns.append(f"vs simulated truth ({unit})")
        self.check_table.setColumnCount(len(columns))
        self.check_table.setHorizontalHeaderLabels(columns)
        observed = np.isfinite(self.problem.angles).all(axis=2).sum(axis=0)
        rows, status = [], []
        for m, name in enumerate(cal.receiver_names):
            d = check.differences[m]
            cells = [name, str(observed[m])]
            if not np.all(np.isfinite(d)):
                cells += ["not positioned"] + [""] * (len(columns) - 3)
                rows.append(cells)
                status.append("warn")
                continue
            cells += [self._value(v) for v in d] + [self._value(float(np.linalg.norm(d)))]
            cells += [self._value(v) for v in check.std[m]]
            if truth is not None:
                cells.append(self._value(float(np.linalg.norm(check.points[m] - truth[m]))))
            rows.append(cells)
            status.append(None)
        fill_table(self.check_table, rows, numeric=tuple(range(1, len(columns))), status=status)

    def _show_notes(self) -> None:
        cal = self.calibration
        d = cal.determinacy
        lines = [
            f"Algorithm: {cal.algorithm}; residuals: {cal.form}; Jacobian: {cal.jacobian}; "
            f"initial estimate: {cal.initial_method}.",
            f"Iterations: {cal.iterations}; residual evaluations: {cal.evaluations}; final cost "
            f"{cal.cost:.6g}.",
            f"A-posteriori variance factor σ̂0² = {cal.variance_factor:.4g} with redundancy "
            f"{cal.redundancy}; the standard deviations shown are "
            + (
                "scaled by it (the a-priori ones rest on the given angle σ alone)."
                if np.allclose(cal.covariance, cal.covariance_apriori * cal.variance_factor)
                else "the a-priori ones (from the given angle σ)."
            ),
            f"Determinacy: {d.message}",
            f"001 eq 25 as printed counts {d.paper_equations} equations for "
            f"{d.paper_unknowns} unknowns; FieldCal counts {d.equations} for {d.unknowns} "
            f"(the gauge fixes {d.gauge_constraints}).",
        ]
        if cal.algorithm == "pso" or cal.form == "paper":
            lines.append(
                "The covariance is that of the maximum-likelihood adjustment at this solution: "
                "for PSO and 001's plane residuals it is a lower bound on their scatter."
            )
        lines += [f"Note: {n}" for n in cal.notes]
        if self.observations is not None:
            lines.append(f"Data: {self.observations.description}")
        self.notes.setPlainText("\n\n".join(lines))
