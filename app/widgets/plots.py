"""pyqtgraph plots that stay responsive with live data: bounded buffers, timed redraws."""

from __future__ import annotations

import time

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QRectF, QTimer
from PySide6.QtGui import QColor, QFont, QPolygonF
from PySide6.QtWidgets import QGridLayout, QGroupBox, QLabel, QVBoxLayout, QWidget

from app.theme import current_theme, series_color
from core.instruments.transmitter import TWO_PI
from core.station.live_poses import FAILURE_WORDS
from core.units import ARCSEC


class _LivePlotWidget(pg.PlotWidget):
    """A plot whose view the widget sets: no pan or zoom by mouse, and the wheel scrolls
    the page it sits on. A glove scrolling the Receivers page over a live trace would
    otherwise zoom the trace out of sight, and nothing would set it back."""

    def wheelEvent(self, event) -> None:  # noqa: N802 (Qt's name)
        event.ignore()


def _styled_plot(title: str = "", *, live: bool = False) -> pg.PlotWidget:
    theme = current_theme()
    if live:
        # Without its context menu from the start: pyqtgraph builds the menu's widgets even
        # when it is switched off later, a quarter of what a new plot costs.
        plot = _LivePlotWidget(background=theme.surface, enableMenu=False)
        plot.setMouseEnabled(False, False)
        plot.hideButtons()  # the auto-range "A": the widget sets the range
    else:
        plot = pg.PlotWidget(background=theme.surface)
    plot.showGrid(x=True, y=True, alpha=0.35)
    if title:
        plot.setTitle(title, color=theme.text, size=f"{theme.base_point_size + 1}pt")
    font = QFont("DejaVu Sans", theme.base_point_size - 1)
    for axis in ("left", "bottom"):
        ax = plot.getAxis(axis)
        ax.setPen(pg.mkPen(theme.text, width=1))
        ax.setTextPen(pg.mkPen(theme.text))
        ax.setStyle(tickFont=font)
    return plot


class RingBuffer:
    """Fixed-capacity buffer of rows (time, values...), oldest dropped first. O(1) memory."""

    def __init__(self, capacity: int, width: int):
        self.data = np.full((capacity, width), np.nan)
        self.capacity = capacity
        self.count = 0
        self.head = 0

    def extend(self, rows: np.ndarray) -> None:
        rows = np.asarray(rows, dtype=float)
        if len(rows) >= self.capacity:
            rows = rows[-self.capacity :]
        n = len(rows)
        end = self.head + n
        if end <= self.capacity:
            self.data[self.head : end] = rows
        else:
            split = self.capacity - self.head
            self.data[self.head :] = rows[:split]
            self.data[: n - split] = rows[split:]
        self.head = end % self.capacity
        self.count = min(self.capacity, self.count + n)

    def view(self) -> np.ndarray:
        """Rows oldest → newest (a copy, safe to hand to a plot)."""
        if self.count < self.capacity:
            return self.data[: self.count].copy()
        return np.concatenate([self.data[self.head :], self.data[: self.head]])

    def clear(self) -> None:
        self.count = 0
        self.head = 0


class _Series:
    """One series of a :class:`_SeriesItem`: its polygon, built once per ``setData``, and a
    pen. It is also what a legend entry shows and toggles (``opts``, ``setVisible``)."""

    def __init__(self, owner: _SeriesItem, color: str, width: int = 1, dots: bool = False):
        self.owner = owner
        pen = pg.mkPen(color, width=width)
        pen.setCosmetic(True)
        if dots:
            pen.setCapStyle(pg.QtCore.Qt.PenCapStyle.RoundCap)
        self.pen = pen
        self.opts = {"pen": pen, "antialias": False}  # what a legend's sample reads
        self.visible = True
        self.x = np.zeros(0)
        self.y = np.zeros(0)
        self.polygon = QPolygonF()

    def setData(self, x, y) -> None:  # noqa: N802 (pyqtgraph's name)
        self.x, self.y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        # (pyqtgraph's helper gives an empty polygon a read-only buffer: build none)
        self.polygon = pg.functions.arrayToQPolygonF(self.x, self.y) if len(self.x) else QPolygonF()

    def getData(self):  # noqa: N802 (pyqtgraph's name)
        return self.x, self.y

    def isVisible(self) -> bool:  # noqa: N802 (Qt's name, for the legend)
        return self.visible

    def setVisible(self, visible: bool) -> None:  # noqa: N802 (Qt's name, for the legend)
        self.visible = bool(visible)
        self.owner.update()


class _SeriesItem(pg.GraphicsObject):
    """Live series drawn by one item: a ``drawPolyline`` (or, ``dots``, a ``drawPoints`` with
    a round pen) per series, in one Python ``paint`` call. pyqtgraph's PlotDataItem, one
    per series, recomputed bounds, display datasets and paths through several layers at
    every update and paint, and each item's paint is a call back into Python that must take
    the GIL from the receiver and simulator threads: most of a live frame's time
    (bench/bench_gui.py). ``commit()`` after the series' ``setData``."""

    def __init__(self, colors, width: int = 1, dots: bool = False):
        super().__init__()
        self.dots = dots
        self.series = [_Series(self, c, width, dots) for c in colors]
        self.rect = QRectF()

    def commit(self) -> None:
        """The series changed: new bounds, then one repaint."""
        self.prepareGeometryChange()
        shown = [s for s in self.series if len(s.x)]
        if shown:
            x0 = min(float(s.x.min()) for s in shown)
            x1 = max(float(s.x.max()) for s in shown)
            y0 = min(float(s.y.min()) for s in shown)
            y1 = max(float(s.y.max()) for s in shown)
            self.rect = QRectF(x0, y0, max(x1 - x0, 1e-12), max(y1 - y0, 1e-12))
        else:
            self.rect = QRectF()
        self.update()

    def boundingRect(self) -> QRectF:  # noqa: N802 (Qt's name)
        return self.rect

    def paint(self, painter, *args) -> None:
        for series in self.series:
            if series.visible and not series.polygon.isEmpty():
                painter.setPen(series.pen)
                if self.dots:
                    painter.drawPoints(series.polygon)
                else:
                    painter.drawPolyline(series.polygon)


class AngleTraceWidget(QWidget):
    """Live scan-angle traces per receiver: θ − its median over the window, in arc-seconds.

    Events arrive in batches (``append``) at any rate into one bounded buffer per receiver.
    The plots redraw on a timer and only while visible, the two fans on alternate ticks, so
    that one event-loop turn paints one plot (each still at 10 Hz). Their ranges are set here,
    not by pyqtgraph's auto-range, and change only when the data outgrow them: auto-range
    asked every curve for its bounds at every paint and the axes drew their ticks anew each
    frame, ~60 % of a frame's time while streaming 4 × 8 × 50 Hz (bench/bench_gui.py).
    Memory stays fixed however long it runs.
    """

    REDRAW_MS = 50  # one fan per tick: each fan at 10 Hz

    def __init__(self, receiver_names, window_s: float = 20.0, rate_hz: float = 50.0, parent=None):
        super().__init__(parent)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.plots = [
            _styled_plot("Fan 1 — θ1 − median (″)", live=True),
            _styled_plot("Fan 2 — θ2 − median (″)", live=True),
        ]
        for plot in self.plots:
            plot.setLabel("bottom", "time before now", units="s")
            plot.enableAutoRange(False)
            plot.getAxis("left").enableAutoSIPrefix(False)
            layout.addWidget(plot)
        self.plots[1].setXLink(self.plots[0])
        self.window_s = float(window_s)
        self.capacity = int(window_s * rate_hz * 1.2) + 1
        self.set_receivers(receiver_names)
        self._turn = 0
        self.timer = QTimer(self)
        self.timer.timeout.connect(self._tick)
        self.timer.start(self.REDRAW_MS)

    def set_receivers(self, receiver_names) -> None:
        self.names = list(receiver_names)
        self.buffers = [RingBuffer(self.capacity, 3) for _ in self.names]
        for plot in self.plots:
            plot.clear()
        # Top left: the newest data come in at the right edge of the strip chart, and the
        # legend there hid them for the window's first seconds.
        legend = self.plots[0].addLegend(offset=(10, 10), labelTextColor=current_theme().text)
        legend.clear()
        # A live trace is a thousand points redrawn ten times a second: a cosmetic one-pixel
        # pen without antialiasing draws it in well under a millisecond, where a 2 px
        # antialiased path takes ~25 ms per curve (bench/bench_gui.py). The whole window is
        # in view: no clipping or downsampling to recompute. One item per fan draws every
        # receiver; the legend's entry of a receiver hides or shows it on both fans.
        colors = [series_color(k) for k in range(len(self.names))]
        self.items = [_SeriesItem(colors) for _ in self.plots]
        for plot, item in zip(self.plots, self.items, strict=True):
            plot.addItem(item)
        self.curves = [item.series for item in self.items]
        for k, name in enumerate(self.names):
            legend.addItem(_LegendEntry(self.curves[0][k], self.curves[1][k]), name)
        self._dirty = [True, True]
        self._limits: list[float | None] = [None, None]  # |y| of fan 1, fan 2
        # The time axis is the whole window from the start, as on a strip chart: growing it
        # with the data re-ticked both plots once a second for the window's first 20 s, a
        # 40–90 ms stall of the event loop each time (bench/bench_gui.py).
        self.plots[0].setXRange(-self.window_s, 0.0, padding=0.02)

    def append(self, receiver_index: np.ndarray, times_s: np.ndarray, theta: np.ndarray) -> None:
        """Events: their receiver's index in ``names`` (−1: not ours), strobe time, (θ1, θ2)."""
        receiver_index = np.asarray(receiver_index)
        if len(receiver_index) == 0:
            return
        rows = np.column_stack([times_s, theta])
        # Rows of one receiver at a time, in arrival order: a stable sort, then slices.
        order = np.argsort(receiver_index, kind="stable")
        sorted_index = receiver_index[order]
        edges = np.searchsorted(sorted_index, np.arange(len(self.buffers) + 1))
        for k, buffer in enumerate(self.buffers):
            if edges[k + 1] > edges[k]:
                buffer.extend(rows[order[edges[k] : edges[k + 1]]])
        self._dirty = [True, True]

    def clear(self) -> None:
        for buffer in self.buffers:
            buffer.clear()
        self._dirty = [True, True]
        self._limits = [None, None]

    def _tick(self) -> None:
        self._turn = 1 - self._turn
        self.redraw(self._turn)

    def redraw(self, fan: int | None = None) -> None:
        """Redraw one fan's plot (``fan`` 0 or 1) or, by default, both."""
        if not self.isVisible():
            return
        for j in (0, 1) if fan is None else (fan,):
            if self._dirty[j]:
                self._dirty[j] = False
                self._redraw_fan(j)

    def _redraw_fan(self, j: int) -> None:
        views = [b.view() for b in self.buffers]
        latest = max((v[-1, 0] for v in views if len(v)), default=None)
        largest = 0.0
        for k, data in enumerate(views):
            curve = self.curves[j][k]
            theta = data[:, 1 + j] if len(data) else data[:, :0]
            finite = np.isfinite(theta) if len(data) else None
            if latest is None or finite is None or not finite.any():
                curve.setData([], [])
                continue
            values = theta[finite]
            reference = np.median(values)
            deviation = (np.mod(values - reference + np.pi, TWO_PI) - np.pi) / ARCSEC
            largest = max(largest, float(np.max(np.abs(deviation))))
            curve.setData(data[finite, 0] - latest, deviation)
        self.items[j].commit()
        if latest is not None:
            self._set_y_range(j, largest)

    def _set_y_range(self, j: int, largest: float) -> None:
        """A range that changes only when the data outgrow it (or shrink well inside), so
        that the axis keeps its drawn ticks from frame to frame."""
        current = self._limits[j]
        if largest > 0 and (current is None or largest > current or largest < 0.4 * current):
            limit = _nice_ceiling(1.25 * largest)
            self._limits[j] = limit
            self.plots[j].setYRange(-limit, limit, padding=0)


class _LegendEntry:
    """A receiver's legend entry: its pen, and hiding it hides it on both fans."""

    def __init__(self, *series: _Series):
        self.series = series
        self.opts = series[0].opts

    def isVisible(self) -> bool:  # noqa: N802 (Qt's name, for the legend)
        return self.series[0].visible

    def setVisible(self, visible: bool) -> None:  # noqa: N802 (Qt's name, for the legend)
        for s in self.series:
            s.setVisible(visible)


def _nice_ceiling(value: float) -> float:
    """The smallest of 1, 2, 5 × 10^k at least ``value``."""
    exponent = np.floor(np.log10(value))
    for step in (1.0, 2.0, 5.0, 10.0):
        if step * 10**exponent >= value:
            return float(step * 10**exponent)
    return float(10 ** (exponent + 1))


class ResidualBars(QWidget):
    """Residuals per receiver and fan as bars, flagged receivers drawn in the warning colour."""

    def __init__(self, title: str = "Residuals", unit: str = "″", parent=None):
        super().__init__(parent)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.plot = _styled_plot(title)
        self.plot.setLabel("left", "residual", units=unit)
        self.plot.setLabel("bottom", "receiver (fan 1 left, fan 2 right)")
        # Residuals of a tenth of a second would otherwise read "″ (x0.001)" with bars of 100.
        self.plot.getAxis("left").enableAutoSIPrefix(False)
        layout.addWidget(self.plot)
        self.unit = unit
        self.items: list = []

    def set_residuals(self, names, values: np.ndarray, flagged=None, limit: float | None = None):
        """``values`` (N, 2): fan 1 and fan 2 residual of each receiver, in the widget's unit."""
        theme = current_theme()
        for item in self.items:
            self.plot.removeItem(item)
        self.items = []
        values = np.asarray(values, dtype=float)
        n = len(names)
        x = np.arange(n)
        flagged = np.zeros(n, bool) if flagged is None else np.asarray(flagged, bool)
        for j, offset in enumerate((-0.18, 0.18)):
            brushes = [
                QColor(theme.bad) if flagged[k] else QColor(series_color(j)) for k in range(n)
            ]
            heights = np.nan_to_num(values[:, j])
            bars = pg.BarGraphItem(
                x=x + offset,
                height=heights,
                width=0.34,
                brushes=brushes,
                pen=pg.mkPen(theme.text, width=1),
            )
            self.plot.addItem(bars)
            self.items.append(bars)
        if limit is not None:
            for sign in (-1, 1):
                line = pg.InfiniteLine(
                    pos=sign * limit,
                    angle=0,
                    pen=pg.mkPen(theme.warn, width=2, style=pg.QtCore.Qt.PenStyle.DashLine),
                )
                self.plot.addItem(line)
                self.items.append(line)
        axis = self.plot.getAxis("bottom")
        axis.setTicks([[(k, str(name)) for k, name in enumerate(names)]])
        self.plot.setXRange(-0.7, n - 0.3, padding=0)


class PlanView(QWidget):
    """Plan view (East/North) of points with residual vectors drawn to an exaggerated scale."""

    def __init__(self, title: str = "Residuals in plan", parent=None):
        super().__init__(parent)
        self.title = title
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.plot = _styled_plot(title)
        self.plot.setAspectLocked(True)
        self.plot.setLabel("bottom", "E", units="m")
        self.plot.setLabel("left", "N", units="m")
        layout.addWidget(self.plot)
        self.scale = 1.0

    def set_vectors(self, ids, east_m, north_m, d_east_mm, d_north_mm, roles, flagged=None):
        """Points (m) and residual vectors (mm). ``roles``: "docking" / "check" / "off"."""
        theme = current_theme()
        self.plot.clear()
        east_m = np.asarray(east_m, float)
        north_m = np.asarray(north_m, float)
        d = np.hypot(d_east_mm, d_north_mm)
        extent = max(
            np.ptp(east_m) if len(east_m) else 1.0, np.ptp(north_m) if len(north_m) else 1.0, 1.0
        )
        # The exaggeration is taken over the docking points: an off or check point with a
        # large residual (the reason it is off) must not shrink every other vector to nothing.
        docking = np.array([r == "docking" for r in roles], bool)
        scaled = d[docking] if docking.any() else d
        scaled = scaled[np.isfinite(scaled)]
        biggest = float(scaled.max()) if scaled.size and scaled.max() > 0 else 1.0
        # Largest vector drawn at about 15 % of the plot extent, at a round exaggeration
        # (1, 2 or 5 × 10^k) that the title states.
        raw = 0.15 * extent / biggest * 1000.0
        power = 10.0 ** np.floor(np.log10(raw))
        nice = max(m for m in (1.0, 2.0, 5.0, 10.0) if m * power <= raw) * power
        self.scale = nice / 1000.0  # m per mm
        flagged = np.zeros(len(ids), bool) if flagged is None else np.asarray(flagged, bool)
        symbols = {"docking": "t", "check": "o", "off": "x"}
        for k, point_id in enumerate(ids):
            role = roles[k]
            color = theme.bad if flagged[k] else (theme.accent if role == "docking" else theme.good)
            if role == "off":
                color = theme.muted
            self.plot.plot(
                [east_m[k]],
                [north_m[k]],
                pen=None,
                symbol=symbols.get(role, "o"),
                symbolSize=14,
                symbolBrush=color,
                symbolPen=pg.mkPen(theme.text),
            )
            if np.isfinite(d_east_mm[k]) and role != "off":
                self.plot.plot(
                    [east_m[k], east_m[k] + d_east_mm[k] * self.scale],
                    [north_m[k], north_m[k] + d_north_mm[k] * self.scale],
                    pen=pg.mkPen(color, width=3),
                )
            label = pg.TextItem(str(point_id), color=theme.text, anchor=(0, 1))
            label.setPos(east_m[k], north_m[k])
            self.plot.addItem(label)
        self.exaggeration = nice
        # Two lines: a plot beside a table is narrow, and the scale must be read whole.
        self.plot.setTitle(f"{self.title}<br>vectors {exaggeration_text(nice)}")


def exaggeration_text(factor: float) -> str:
    """A factor as a person reads it (never "×0") and what a millimetre of residual
    becomes on the plan: "×2,000 (1 mm → 2 m)"."""
    times = f"{factor:,.0f}" if factor >= 1 else f"{factor:.3g}"
    metres = factor / 1000.0
    per_mm = f"{metres:g} m" if metres >= 0.01 else f"{metres * 1000:g} mm"
    return f"×{times} (1 mm → {per_mm})"


class HeatMap(QWidget):
    """A scalar field over a plane (e.g. expected point error in mm) with a colour bar."""

    def __init__(self, title: str = "", unit: str = "mm", parent=None):
        super().__init__(parent)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.plot = _styled_plot(title)
        self.plot.setAspectLocked(True)
        self.image = pg.ImageItem()
        self.plot.addItem(self.image)
        self.colorbar = pg.ColorBarItem(
            colorMap=pg.colormap.get("viridis"), label=unit, interactive=False
        )
        self.colorbar.setImageItem(self.image, insert_in=self.plot.getPlotItem())
        self.markers = []
        layout.addWidget(self.plot)

    def set_field(self, values: np.ndarray, x_range, y_range, x_label="X", y_label="Y", units="m"):
        """``values`` (ny, nx) on a regular grid spanning ``x_range`` × ``y_range``."""
        values = np.asarray(values, float)
        self.image.setImage(values.T, autoLevels=False)
        finite = values[np.isfinite(values)]
        low, high = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
        if high <= low:
            high = low + 1e-9
        self.colorbar.setLevels((low, high))
        x0, x1 = x_range
        y0, y1 = y_range
        self.image.setRect(pg.QtCore.QRectF(x0, y0, x1 - x0, y1 - y0))
        self.plot.setLabel("bottom", x_label, units=units)
        self.plot.setLabel("left", y_label, units=units)

    def set_markers(self, points_xy, labels=()):
        theme = current_theme()
        for item in self.markers:
            self.plot.removeItem(item)
        self.markers = []
        for k, (x, y) in enumerate(points_xy):
            dot = pg.ScatterPlotItem(
                [x], [y], symbol="star", size=18, brush=theme.bad, pen=pg.mkPen(theme.text)
            )
            self.plot.addItem(dot)
            self.markers.append(dot)
            if k < len(labels):
                text = pg.TextItem(labels[k], color=theme.text, anchor=(0, 1))
                text.setPos(x, y)
                self.plot.addItem(text)
                self.markers.append(text)


class ArrayDrawing(QWidget):
    """The receiver array seen from above (x–y) and from the side (x–z), probe tip marked."""

    def __init__(self, parent=None):
        super().__init__(parent)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.top = _styled_plot("From above (x–y)")
        self.side = _styled_plot("From the side (x–z)")
        for plot, vertical in ((self.top, "y"), (self.side, "z")):
            plot.setAspectLocked(True)
            plot.setLabel("bottom", "x", units="mm")
            plot.setLabel("left", vertical, units="mm")
            for axis in ("bottom", "left"):
                plot.getAxis(axis).enableAutoSIPrefix(False)
            # Room around the receivers so that the outermost (P1) and its name fit.
            plot.getViewBox().setDefaultPadding(0.18)
            layout.addWidget(plot)

    def set_array(self, positions: np.ndarray, names, highlight: int | None = None):
        theme = current_theme()
        positions = np.asarray(positions, float).reshape(-1, 3)
        for plot, (i, j) in ((self.top, (0, 1)), (self.side, (0, 2))):
            plot.clear()
            if len(positions) == 0:
                continue
            # Lines from the probe to each receiver show the array's frame.
            for p in positions:
                plot.plot([0, p[i]], [0, p[j]], pen=pg.mkPen(theme.muted, width=1))
            plot.plot(
                positions[:, i],
                positions[:, j],
                pen=None,
                symbol="o",
                symbolSize=16,
                symbolBrush=theme.accent,
                symbolPen=pg.mkPen(theme.text, width=1),
            )
            plot.plot(
                [0],
                [0],
                pen=None,
                symbol="+",
                symbolSize=22,
                symbolPen=pg.mkPen(theme.bad, width=3),
            )
            probe = pg.TextItem("probe", color=theme.bad, anchor=(0, 0))
            plot.addItem(probe)
            for k, name in enumerate(names):
                color = theme.bad if highlight == k else theme.text
                text = pg.TextItem(str(name), color=color, anchor=(-0.2, 1.2))
                text.setPos(positions[k, i], positions[k, j])
                plot.addItem(text)


class LivePoseScatter(QWidget):
    """The live probe point of every transmitter: one scatter per transmitter of the poses of
    the last seconds as deviations from their mean, in mm, with their σ in large type and
    the epochs that could not be resected, counted by reason.

    ``show_state`` takes a :class:`core.station.live_poses.LivePoseState` at any rate. A timer
    redraws one transmitter per tick (each at 5 Hz with four), only while visible, so that one
    event-loop turn paints one small plot; the numbers change once a second (a label's new
    text lays the page out again).
    """

    COLUMNS = 4
    TICK_MS = 50

    def __init__(self, parent=None):
        super().__init__(parent)
        self.grid = QGridLayout(self)
        self.grid.setContentsMargins(0, 0, 0, 0)
        self.cells: dict[int, _PoseCell] = {}
        self.state = None
        self._dirty: set[int] = set()
        self._turn = 0
        self.timer = QTimer(self)
        self.timer.timeout.connect(self._tick)
        self.timer.start(self.TICK_MS)

    def show_state(self, state) -> None:
        self.state = state
        self._dirty = {t.transmitter_id for t in state.traces}

    def clear(self) -> None:
        self.state = None
        for cell in self.cells.values():
            self.grid.removeWidget(cell)
            cell.deleteLater()
        self.cells = {}
        self._dirty = set()

    def _tick(self) -> None:
        if not self._dirty or not self.isVisible() or self.state is None:
            return
        # One new cell per turn of the event loop: building a plot takes ~35 ms, and the
        # four of a first batch of poses built at once froze the window for half a second.
        if self._ensure_cells(at_most=1):
            return
        ids = sorted(self._dirty & self.cells.keys())
        if ids:
            self._turn = (self._turn + 1) % len(ids)
            self._draw(ids[self._turn])

    def _ensure_cells(self, at_most: int | None = None) -> int:
        """A cell per transmitter, in the order of their IDs, building at most ``at_most``
        of the missing ones (all by default); returns how many it built."""
        ids = [t.transmitter_id for t in self.state.traces]
        missing = [i for i in ids if i not in self.cells]
        for i in missing[:at_most]:
            self.cells[i] = _PoseCell(i, len(self.cells))
        if missing:
            for k, i in enumerate(sorted(self.cells)):
                self.grid.addWidget(self.cells[i], k // self.COLUMNS, k % self.COLUMNS)
        return len(missing[:at_most])

    def redraw(self) -> None:
        """Every transmitter now (tests, screenshots)."""
        if self.state is not None:
            self._ensure_cells()
            for trace in self.state.traces:
                self._draw(trace.transmitter_id, text_now=True)

    def _draw(self, transmitter_id: int, text_now: bool = False) -> None:
        self._dirty.discard(transmitter_id)
        trace = self.state.trace(transmitter_id)
        if trace is None:
            return
        cell = self.cells[transmitter_id]
        cell.show_trace(trace, self.state.window_s, text_now=text_now)


class _PoseCell(QGroupBox):
    """One transmitter's scatter, σ and failures."""

    TEXT_EVERY_S = 1.0

    def __init__(self, transmitter_id: int, index: int):
        super().__init__(f"Transmitter {transmitter_id}")
        layout = QVBoxLayout(self)
        self.source = QLabel()
        self.source.setWordWrap(True)
        layout.addWidget(self.source)
        self.plot = _styled_plot(live=True)
        self.plot.setLabel("bottom", "ΔX (mm)")
        self.plot.setLabel("left", "ΔY (mm)")
        for axis in ("left", "bottom"):
            self.plot.getAxis(axis).enableAutoSIPrefix(False)
        self.plot.enableAutoRange(False)
        self.plot.setAspectLocked(True)
        self.plot.setFixedHeight(220)
        self.plot.setMinimumWidth(200)
        self.dots = _SeriesItem([series_color(index)], width=7, dots=True)
        self.scatter = self.dots.series[0]
        self.plot.addItem(self.dots)
        layout.addWidget(self.plot, 1)
        self.sigma = QLabel("σ — mm")
        self.sigma.setObjectName("BigNumber")
        layout.addWidget(self.sigma)
        self.detail = QLabel()
        self.detail.setWordWrap(True)
        layout.addWidget(self.detail)
        self.failed = QLabel()
        self.failed.setWordWrap(True)
        layout.addWidget(self.failed)
        self._text = None
        self._text_at = -np.inf
        self._span: float | None = None

    def show_trace(self, trace, window_s: float, text_now: bool = False) -> None:
        d = trace.deviations
        self.scatter.setData(d[:, 0], d[:, 1])
        self.dots.commit()
        if len(d):
            # The range changes only when the points outgrow it or shrink well inside.
            largest = float(np.max(np.abs(d[:, :2])))
            if self._span is None or largest > self._span or largest < 0.4 * self._span:
                self._span = _nice_ceiling(max(0.05, 1.15 * largest))
                span = self._span
                self.plot.setRange(xRange=(-span, span), yRange=(-span, span), padding=0)
        now = time.monotonic()
        if text_now or now - self._text_at >= self.TEXT_EVERY_S or self._text is None:
            self._text_at = now
            self._show_text(trace, len(d), window_s)

    def _show_text(self, trace, count: int, window_s: float) -> None:
        if trace.source:
            source = f"With the {trace.source}."
            sigma = trace.sigma_mm
            if np.isfinite(sigma).all():
                big = f"σ {trace.sigma_3d_mm:.3f} mm"
                detail = (
                    f"σX {sigma[0]:.3f} · σY {sigma[1]:.3f} · σZ {sigma[2]:.3f} mm\n"
                    f"{count} poses of the last {window_s:g} s"
                )
            else:
                big, detail = "σ — mm", "Waiting for poses…"
        else:
            source = "No transmitter definition for this channel: not resected."
            big, detail = "no poses", ""
        failures = ", ".join(f"{FAILURE_WORDS[k]} {v}" for k, v in trace.failures.items() if v)
        failed = f"{trace.solved} of {trace.epochs} revolutions resected\n" + (
            f"✖ {trace.failed} failed: {failures}" if trace.failed else "none failed"
        )
        text = (source, big, detail, failed)
        if text != self._text:
            self._text = text
            for label, words in zip(
                (self.source, self.sigma, self.detail, self.failed), text, strict=True
            ):
                if label.text() != words:
                    label.setText(words)
