"""Step 3 — Receiver connection: pick a port or start the built-in simulator; watch it live."""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QComboBox,
    QGridLayout,
    QGroupBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QListWidget,
    QListWidgetItem,
    QPushButton,
    QSpinBox,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
)

from app.device import LinkSummary, LiveSample
from app.pages.base import Page
from app.widgets.plots import AngleTraceWidget, LivePoseScatter
from app.widgets.status import StepState, set_status
from core.hardware import LinkState

MATCH_WORDS = {0: "other", 1: "possible receiver", 2: "FieldCal receiver"}


class ConnectionPage(Page):
    title = "Receiver connection"
    instruction = (
        "Plug in the receiver and pick its port, or start the built-in simulator. Every "
        "receiver of the array should show ✔ and about the head's rate before you capture."
    )

    connect_requested = Signal(str)  # port URL
    simulator_requested = Signal(int, int)  # transmitters, receivers
    disconnect_requested = Signal()
    refresh_requested = Signal()
    station_changed = Signal(int)  # transmitter ID of the station being calibrated

    def __init__(self, parent=None):
        """Builds the Receivers page in the order the crew reads it, top to bottom. It is long
        because a layout is: splitting it would scatter one screen over many methods."""
        super().__init__(parent)
        self.receiver_names: list[str] = []
        self.receiver_ids: list[int] = []
        self.station_id: int | None = None
        self.state = LinkState.CLOSED
        self.last_summary: LinkSummary | None = None
        self._quality = {}

        self.banner = QLabel()
        self.banner.setObjectName("Instruction")
        self.banner.setWordWrap(True)
        set_status(self.banner, "idle", "Not connected.")
        self.body.addWidget(self.banner)

        row = QHBoxLayout()
        self.body.addLayout(row, 1)
        left = QVBoxLayout()
        row.addLayout(left, 2)

        ports_box = QGroupBox("Ports")
        ports = QVBoxLayout(ports_box)
        self.ports = QListWidget()
        self.ports.setMinimumHeight(90)
        ports.addWidget(self.ports)
        url_row = QHBoxLayout()
        self.url = QLineEdit()
        self.url.setPlaceholderText("or type a port: COM3, /dev/ttyACM0, socket://host:port")
        url_row.addWidget(self.url, 1)
        ports.addLayout(url_row)
        buttons = QHBoxLayout()
        self.refresh_button = QPushButton("Refresh")
        self.connect_button = QPushButton("Connect")
        self.connect_button.setObjectName("Primary")
        self.disconnect_button = QPushButton("Disconnect")
        for b in (self.refresh_button, self.connect_button, self.disconnect_button):
            buttons.addWidget(b)
        ports.addLayout(buttons)
        left.addWidget(ports_box)

        sim_box = QGroupBox("Built-in simulator (demo and training)")
        sim = QGridLayout(sim_box)
        self.sim_transmitters = QSpinBox()
        self.sim_transmitters.setRange(1, 8)
        self.sim_receivers = QSpinBox()
        self.sim_receivers.setRange(3, 16)
        self.sim_receivers.setValue(6)
        sim.addWidget(QLabel("Transmitters"), 0, 0)
        sim.addWidget(self.sim_transmitters, 0, 1)
        sim.addWidget(QLabel("Receivers"), 1, 0)
        sim.addWidget(self.sim_receivers, 1, 1)
        self.simulator_button = QPushButton("Start simulator")
        sim.addWidget(self.simulator_button, 2, 0, 1, 2)
        left.addWidget(sim_box)

        station_row = QHBoxLayout()
        station_row.addWidget(QLabel("Transmitter to calibrate"))
        self.station = QComboBox()
        self.station.setMinimumWidth(120)
        station_row.addWidget(self.station, 1)
        left.addLayout(station_row)
        self.stats = QLabel("—")
        self.stats.setWordWrap(True)
        left.addWidget(self.stats)
        left.addStretch(1)

        right = QVBoxLayout()
        row.addLayout(right, 3)
        self.table = QTableWidget(0, 5)
        self.table.setHorizontalHeaderLabels(["Receiver", "Channel", "Seen", "Rate (Hz)", "Signal"])
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.Stretch)
        self.table.verticalHeader().setVisible(False)
        self.table.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
        self.table.setMaximumHeight(260)
        right.addWidget(self.table)
        self.traces = AngleTraceWidget([])
        right.addWidget(self.traces, 1)

        # Under both columns: one scatter per transmitter, side by side.
        poses_box = QGroupBox("Live poses — the probe point from every revolution (mm)")
        poses = QVBoxLayout(poses_box)
        self.pose_note = QLabel("No live poses: not connected.")
        self.pose_note.setWordWrap(True)
        poses.addWidget(self.pose_note)
        self.poses = LivePoseScatter()
        poses.addWidget(self.poses)
        self.body.addWidget(poses_box)

        self.refresh_button.clicked.connect(self.refresh_requested.emit)
        self.connect_button.clicked.connect(self._connect)
        self.disconnect_button.clicked.connect(self.disconnect_requested.emit)
        self.simulator_button.clicked.connect(
            lambda: self.simulator_requested.emit(
                self.sim_transmitters.value(), self.sim_receivers.value()
            )
        )
        self.station.currentIndexChanged.connect(self._station_picked)
        self.ports.itemDoubleClicked.connect(
            lambda item: self.connect_requested.emit(item.data(256))
        )

    # ------------------------------------------------------------------ inputs
    def _connect(self) -> None:
        url = self.url.text().strip()
        if not url and self.ports.currentItem() is not None:
            url = self.ports.currentItem().data(256)
        if url:
            self.connect_requested.emit(url)

    def _station_picked(self) -> None:
        data = self.station.currentData()
        if data is not None and data != self.station_id:
            self.station_id = int(data)
            self.traces.clear()
            self.station_changed.emit(self.station_id)

    # ------------------------------------------------------------------ showing state
    def set_ports(self, candidates) -> None:
        self.ports.clear()
        for c in candidates:
            item = QListWidgetItem(
                f"{c.device} — {c.description}\n   {MATCH_WORDS.get(int(c.match), '')}: {c.reason}"
            )
            item.setData(256, c.device)
            item.setToolTip(c.reason)
            self.ports.addItem(item)
        if not candidates:
            item = QListWidgetItem("No serial ports found. Plug the receiver in and press Refresh.")
            item.setFlags(Qt.ItemFlag.NoItemFlags)
            self.ports.addItem(item)

    def set_array(self, names, receiver_ids) -> None:
        self.receiver_names = list(names)
        self.receiver_ids = list(receiver_ids)
        self.table.setRowCount(len(self.receiver_names))
        for r, (name, channel) in enumerate(
            zip(self.receiver_names, self.receiver_ids, strict=True)
        ):
            for c, text in enumerate((name, str(channel), "—", "—", "—")):
                self.table.setItem(r, c, QTableWidgetItem(text))
        self.traces.set_receivers(self.receiver_names)

    def show_state(self, status: str, headline: str, detail: str) -> None:
        set_status(self.banner, status, f"{headline}. {detail}".strip())

    def set_link_state(self, state: LinkState, link_open: bool, simulator: bool) -> None:
        """What the device says now. Without a working link nothing on this page may still
        read as live: the receivers' rows and the statistics are cleared."""
        self.state = state
        if state not in (LinkState.CONNECTED, LinkState.SILENT):
            self.last_summary = None
            for r in range(self.table.rowCount()):
                seen = self.table.item(r, 2)
                if seen is not None:
                    seen.setText("✖ no")
                    seen.setForeground(Qt.GlobalColor.red)
                for c in (3, 4):
                    if self.table.item(r, c) is not None:
                        self.table.item(r, c).setText("—")
            self.stats.setText("No data: the receiver is not connected.")
            self._quality.clear()
            # A restarted receiver (or simulator) starts a new trace, not a ramp from the
            # last one's angles.
            self.traces.clear()
            self.poses.clear()
            self.pose_note.setText("No live poses: not connected.")
        self.disconnect_button.setEnabled(link_open)
        self.simulator_button.setText(
            "Simulator running — restart it" if simulator else "Start simulator"
        )

    def show_summary(self, summary: LinkSummary) -> None:
        self.last_summary = summary
        self.state = summary.state
        seen = sorted({tx for tx, _ in summary.channel_rates})
        known = [self.station.itemData(i) for i in range(self.station.count())]
        if seen != known:
            self.station.blockSignals(True)
            self.station.clear()
            for tx in seen:
                self.station.addItem(f"Transmitter {tx}", tx)
            self.station.blockSignals(False)
            if self.station_id in seen:
                self.station.setCurrentIndex(seen.index(self.station_id))
            elif seen:
                self.station.setCurrentIndex(0)
                self._station_picked()
        station = self.station_id
        for r, channel in enumerate(self.receiver_ids):
            rate = summary.channel_rates.get((station, channel), 0.0)
            seen_item = self.table.item(r, 2)
            ok = rate > 0
            if _set_text(seen_item, "✔ yes" if ok else "✖ no"):
                seen_item.setForeground(Qt.GlobalColor.darkGreen if ok else Qt.GlobalColor.red)
            _set_text(self.table.item(r, 3), f"{rate:.1f}")
            quality = self._quality.get(channel)
            _set_text(self.table.item(r, 4), "—" if quality is None else f"{quality / 2.55:.0f} %")
        errors = sum(summary.parse_errors.values())
        details = ", ".join(
            f"{k.replace('_', ' ')} {v}" for k, v in summary.parse_errors.items() if v
        )
        _set_text(
            self.stats,
            f"{summary.device or summary.url}\n"
            f"{summary.events_per_s:,.0f} events/s · parse errors {errors}"
            + (f" ({details})" if details else "")
            + f" · dropped {summary.events_dropped} · reconnects {summary.reconnects}"
            + f" · gaps {summary.gaps}",
        )

    def show_live(self, sample: LiveSample) -> None:
        if self.station_id is None:
            return
        mine = sample.transmitter == self.station_id
        if not mine.any():
            return
        receivers = sample.receiver[mine]
        ids = np.asarray(self.receiver_ids, dtype=np.int64)
        if len(ids) == 0:
            return
        # Each event's receiver index in the array (−1: not ours), without a Python loop.
        order = np.argsort(ids, kind="stable")
        where = np.minimum(np.searchsorted(ids[order], receivers), len(ids) - 1)
        index = np.where(ids[order][where] == receivers, order[where], -1)
        self.traces.append(index, sample.time_s[mine], sample.theta[mine])
        quality = sample.quality[mine].astype(float)
        ours = index >= 0
        sums = np.bincount(index[ours], weights=quality[ours], minlength=len(ids))
        counts = np.bincount(index[ours], minlength=len(ids))
        for k in np.flatnonzero(counts):
            self._quality[int(ids[k])] = float(sums[k] / counts[k])

    def set_pose_setup(self, setup) -> None:
        """What the live poses are resected with (an :class:`app.device.LivePoseSetup`)."""
        self.poses.clear()
        self.pose_note.setText(setup.note)

    def show_poses(self, state) -> None:
        """A :class:`core.station.live_poses.LivePoseState` (the plots redraw on a timer)."""
        if self.state in (LinkState.CONNECTED, LinkState.SILENT):
            self.poses.show_state(state)

    def visible_receivers(self) -> int:
        if self.last_summary is None or self.station_id is None:
            return 0
        return sum(
            self.last_summary.channel_rates.get((self.station_id, c), 0.0) > 0
            for c in self.receiver_ids
        )

    def step_state(self) -> StepState:
        if self.state is LinkState.SILENT:
            return StepState("todo", "the receiver is silent — check its power and cable")
        if self.state is LinkState.DISCONNECTED:
            return StepState("todo", "the port is gone — plug the receiver back in")
        if self.state not in (LinkState.CONNECTED, LinkState.SILENT):
            return StepState("todo", "connect the receiver or the simulator")
        n = self.visible_receivers()
        total = len(self.receiver_ids)
        if total and n < total:
            return StepState("todo", f"connected — {n} of {total} receivers seen")
        return StepState("done", f"connected — {n} receivers seen")


def _set_text(widget, text: str) -> bool:
    """Set a label's or table item's text only when it changes (a new text repaints it and,
    for a label, lays the page out again); True if it changed."""
    if widget.text() == text:
        return False
    widget.setText(text)
    return True
