"""The review's simple pages: the overview, a point with its postures, the log."""

from __future__ import annotations

from PySide6.QtWidgets import (
    QFormLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPlainTextEdit,
    QVBoxLayout,
)

from app.review.common import ReviewPage, fmt
from app.widgets.status import set_status
from app.widgets.tables import fill_table, result_table
from core.project import (
    ProjectReview,
)
from core.units import DisplayUnits


class OverviewPage(ReviewPage):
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


class PointPage(ReviewPage):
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
                    *(fmt(v, 2) for v in (r.x, r.y, r.z, r.dx, r.dy, r.dz, r.dl, r.sx, r.sy, r.sz)),
                ]
            )
            status.append("warn" if r.flagged else None)
        fill_table(self.table, rows, numeric=range(1, 11), status=status)


class LogPage(ReviewPage):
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
