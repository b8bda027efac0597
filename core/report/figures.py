"""The report's figures as vector primitives, laid out here and drawn by each renderer.

A :class:`Figure` is a list of lines, circles, polygons and texts in points (1/72 inch,
origin at the bottom left, y up — PDF's sense; the SVG writer flips it). Laying them out
here keeps every number (scales, exaggerations, ellipse axes) in ``core`` and makes the PDF
and the HTML draw the same picture.

* :func:`plan_view` — the docking and check points in plan (E, N) with their residual
  vectors at a stated exaggeration.
* :func:`residual_bars` — ΔL per point, check points with their tolerance.
* :func:`error_ellipses` — the measured points in plan with their horizontal 95 % error
  ellipses at a stated exaggeration, σZ written beside them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from core.report.text import clean

#: Colours (RGB hex): black on white, and two colours that survive grey-scale printing.
INK = "#000000"
GREY = "#808080"
LIGHT = "#d0d0d0"
DOCKING = "#1f4e9c"
CHECK = "#b35900"
FAIL = "#c00000"


@dataclass(frozen=True)
class Line:
    points: tuple[tuple[float, float], ...]
    colour: str = INK
    width: float = 0.6
    dashed: bool = False


@dataclass(frozen=True)
class Circle:
    x: float
    y: float
    r: float
    colour: str = INK
    fill: str | None = None
    width: float = 0.6


@dataclass(frozen=True)
class Polygon:
    points: tuple[tuple[float, float], ...]
    colour: str = INK
    fill: str | None = None
    width: float = 0.6


@dataclass(frozen=True)
class Text:
    x: float
    y: float
    text: str
    size: float = 7.0
    anchor: str = "start"  # "start", "middle" or "end"
    colour: str = INK
    bold: bool = False


@dataclass(frozen=True)
class Figure:
    title: str
    caption: str
    width: float
    height: float
    items: tuple = field(default_factory=tuple)


def nice_step(value: float) -> float:
    """The 1, 2, 5 × 10ᵏ at or above ``value``."""
    if not (value > 0 and math.isfinite(value)):
        return 1.0
    exponent = math.floor(math.log10(value))
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * 10**exponent >= value * (1 - 1e-12):
            return m * 10**exponent
    return 10.0 ** (exponent + 1)


def nice_exaggeration(extent_mm: float, largest_mm: float, share: float = 0.08) -> float:
    """A round factor (1, 2, 5 × 10ᵏ, at most the one that makes the largest vector
    ``share`` of the extent) for drawing mm-sized vectors on a plan of metres."""
    if not (largest_mm > 0 and extent_mm > 0):
        return 1.0
    wanted = share * extent_mm / largest_mm
    if wanted <= 1.0:
        return 1.0  # points closer together than their errors: drawn true to scale
    step = nice_step(wanted)
    return step if step <= wanted * (1 + 1e-12) else step / (2.5 if str(step)[0] == "5" else 2)


class _Frame:
    """Maps site (E, N) in mm onto a drawing area with equal scales on both axes."""

    def __init__(self, east, north, x0, y0, width, height, pad=0.08):
        e = np.asarray(east, dtype=float)
        n = np.asarray(north, dtype=float)
        span = max(float(np.ptp(e)) if e.size else 0.0, float(np.ptp(n)) if n.size else 0.0)
        span = max(span, 1.0)
        self.ce = float((e.max() + e.min()) / 2) if e.size else 0.0
        self.cn = float((n.max() + n.min()) / 2) if n.size else 0.0
        self.scale = (1 - 2 * pad) * min(width, height) / span  # pt per mm
        self.x0, self.y0, self.w, self.h = x0, y0, width, height
        self.span = span

    def __call__(self, e, n):
        return (
            self.x0 + self.w / 2 + (e - self.ce) * self.scale,
            self.y0 + self.h / 2 + (n - self.cn) * self.scale,
        )

    def axes(self, unit_mm: float = 1000.0) -> list:
        """A frame, ticks in metres along the bottom and left edges, and a north arrow."""
        items: list = [
            Polygon(
                (
                    (self.x0, self.y0),
                    (self.x0 + self.w, self.y0),
                    (self.x0 + self.w, self.y0 + self.h),
                    (self.x0, self.y0 + self.h),
                ),
                GREY,
            )
        ]
        half_e = self.w / 2 / self.scale
        half_n = self.h / 2 / self.scale
        step = nice_step(2 * max(half_e, half_n) / 5)
        for centre, half, horizontal in ((self.ce, half_e, True), (self.cn, half_n, False)):
            start = math.ceil((centre - half) / step) * step
            value = start
            while value <= centre + half + 1e-9:
                if horizontal:
                    x, _ = self(value, self.cn)
                    items.append(Line(((x, self.y0), (x, self.y0 + 3)), GREY))
                    items.append(Text(x, self.y0 - 8, f"{value / unit_mm:.1f}", 6, "middle"))
                else:
                    _, y = self(self.ce, value)
                    items.append(Line(((self.x0, y), (self.x0 + 3, y)), GREY))
                    items.append(Text(self.x0 - 2, y - 2, f"{value / unit_mm:.1f}", 6, "end"))
                value += step
        tip = (self.x0 + self.w - 12, self.y0 + self.h - 8)
        items.append(Polygon(((tip[0] - 4, tip[1] - 14), tip, (tip[0] + 4, tip[1] - 14)), INK, INK))
        items.append(Text(tip[0], tip[1] - 24, "N", 7, "middle", bold=True))
        items.append(Text(self.x0 + self.w / 2, self.y0 - 18, "E (m)", 6.5, "middle"))
        items.append(Text(self.x0 - 2, self.y0 + self.h + 4, "N (m)", 6.5, "end"))
        return items


def _arrow(x0, y0, x1, y1, colour) -> list:
    items = [Line(((x0, y0), (x1, y1)), colour, 0.9)]
    length = math.hypot(x1 - x0, y1 - y0)
    if length > 3:
        ux, uy = (x1 - x0) / length, (y1 - y0) / length
        head = min(4.0, length / 2)
        left = (x1 - head * ux - 0.5 * head * uy, y1 - head * uy + 0.5 * head * ux)
        right = (x1 - head * ux + 0.5 * head * uy, y1 - head * uy - 0.5 * head * ux)
        items.append(Polygon((left, (x1, y1), right), colour, colour))
    return items


def plan_view(docking, width: float = 480.0, height: float = 330.0) -> Figure | None:
    """Docking and check points in plan with their residual vectors (target − transformed
    for docking points, reference − transformed for check points), exaggerated."""
    if docking is None or not docking.points:
        return None
    rows = [r for r in docking.points if r.use != "off"]
    if not rows:
        return None
    reference = {r.id: r for r in rows}
    targets = np.array([r.target for r in rows])
    residuals = np.array([r.residual[:2] for r in rows])
    area = (44.0, 30.0, width - 60.0, height - 44.0)
    frame = _Frame(targets[:, 0], targets[:, 1], *area)
    largest = float(np.nanmax(np.linalg.norm(residuals, axis=1))) if len(rows) else 0.0
    factor = nice_exaggeration(frame.span, largest)
    items = frame.axes()
    for k, row in enumerate(rows):
        x, y = frame(targets[k, 0], targets[k, 1])
        colour = CHECK if row.use == "check" else DOCKING
        failed = any(c.id == row.id and c.verdict == "FAIL" for c in docking.checks)
        if row.rejected or failed:
            colour = FAIL
        if row.use == "check":
            items.append(Polygon(((x - 3, y - 3), (x + 3, y - 3), (x, y + 3)), colour))
        else:
            items.append(Circle(x, y, 2.5, colour, None if row.rejected else colour))
        dx, dy = residuals[k] * factor * frame.scale
        if np.isfinite(dx) and np.isfinite(dy):
            items += _arrow(x, y, x + dx, y + dy, colour)
        items.append(Text(x + 4, y + 4, clean(reference[row.id].id, 14), 6))
    bar_mm = nice_step(largest / 2) if largest > 0 else 1.0
    bar = bar_mm * factor * frame.scale
    bx, by = area[0] + 6, area[1] + area[3] - 12
    items.append(Line(((bx, by), (bx + bar, by)), INK, 1.4))
    items.append(Text(bx + bar + 4, by - 2, f"residual {bar_mm:g} mm", 6))
    legend_y = area[1] + 8
    items.append(Circle(area[0] + 10, legend_y, 2.5, DOCKING, DOCKING))
    items.append(Text(area[0] + 16, legend_y - 2, "docking point", 6))
    lx = area[0] + 80
    items.append(
        Polygon(((lx - 3, legend_y - 3), (lx + 3, legend_y - 3), (lx, legend_y + 3)), CHECK)
    )
    items.append(Text(lx + 6, legend_y - 2, "check point", 6))
    items.append(Circle(area[0] + 150, legend_y, 2.5, FAIL))
    items.append(Text(area[0] + 156, legend_y - 2, "rejected / beyond tolerance", 6))
    return Figure(
        "Plan of the docking and check points",
        f"Residual vectors (E, N) exaggerated {factor:g}×; site coordinates in m.",
        width,
        height,
        tuple(items),
    )


def residual_bars(docking, width: float = 480.0, max_rows: int = 40) -> Figure | None:
    """ΔL of every docking and check point as a bar; check points with their tolerance."""
    if docking is None or not docking.points:
        return None
    rows = [r for r in docking.points if r.use != "off"]
    shown = rows[:max_rows]
    tolerances = {c.id: c.tolerance for c in docking.checks}
    verdicts = {c.id: c.verdict for c in docking.checks}
    bar_h, gap, top, left = 9.0, 3.0, 14.0, 90.0
    height = top + len(shown) * (bar_h + gap) + 30.0
    values = [r.length for r in shown] + [t for t in tolerances.values() if np.isfinite(t)]
    largest = max([v for v in values if np.isfinite(v)] or [1.0])
    step = nice_step(largest / 4)
    full = math.ceil(largest / step) * step
    plot_w = width - left - 50
    scale = plot_w / full
    items: list = []
    axis_y = height - top - len(shown) * (bar_h + gap) - 4
    for k in range(round(full / step) + 1):
        x = left + k * step * scale
        items.append(Line(((x, axis_y), (x, height - top + 2)), LIGHT, 0.4))
        items.append(Text(x, axis_y - 9, f"{k * step:g}", 6, "middle"))
    items.append(Text(left + plot_w / 2, axis_y - 19, "ΔL (mm)", 6.5, "middle"))
    for k, row in enumerate(shown):
        y = height - top - (k + 1) * (bar_h + gap)
        colour = CHECK if row.use == "check" else DOCKING
        if row.rejected or verdicts.get(row.id) == "FAIL":
            colour = FAIL
        w = row.length * scale if np.isfinite(row.length) else 0.0
        items.append(
            Polygon(
                ((left, y), (left + w, y), (left + w, y + bar_h), (left, y + bar_h)), colour, colour
            )
        )
        label = f"{clean(row.id, 12)} ({'check' if row.use == 'check' else 'dock'})"
        items.append(Text(left - 4, y + 2, label, 6, "end"))
        items.append(Text(left + w + 3, y + 2, f"{row.length:.1f}", 6))
        tol = tolerances.get(row.id)
        if tol is not None and np.isfinite(tol):
            x = left + tol * scale
            items.append(Line(((x, y - 1), (x, y + bar_h + 1)), INK, 1.2))
    caption = "Bars: ΔL per point (mm); black ticks: each check point's tolerance."
    if len(rows) > len(shown):
        caption += f" The first {len(shown)} of {len(rows)} points are drawn."
    return Figure("Residuals per point", caption, width, height, tuple(items))


def ellipse_outline(covariance_2d, scale: float, n: int = 48) -> np.ndarray:
    """(n, 2) outline of the 95 % ellipse of a 2-D covariance (mm), times ``scale``."""
    k = math.sqrt(stats.chi2.ppf(0.95, 2))
    lam, vec = np.linalg.eigh(np.asarray(covariance_2d, dtype=float))
    axes = k * np.sqrt(np.clip(lam, 0.0, None)) * scale
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return (vec @ (axes[:, None] * np.array([np.cos(t), np.sin(t)]))).T


def error_ellipses(site_points, width: float = 480.0, height: float = 330.0) -> Figure | None:
    """The measured points in plan with their horizontal 95 % error ellipses."""
    if not site_points:
        return None
    east = np.array([p.site[0] for p in site_points])
    north = np.array([p.site[1] for p in site_points])
    area = (44.0, 30.0, width - 60.0, height - 44.0)
    frame = _Frame(east, north, *area)
    k = math.sqrt(stats.chi2.ppf(0.95, 2))
    largest = max(
        float(k * np.sqrt(np.linalg.eigvalsh(p.site_covariance[:2, :2]).max())) for p in site_points
    )
    factor = nice_exaggeration(frame.span, largest, share=0.05)
    items = frame.axes()
    labelled = len(site_points) <= 40
    for p in site_points:
        x, y = frame(p.site[0], p.site[1])
        outline = ellipse_outline(p.site_covariance[:2, :2], factor * frame.scale)
        items.append(Polygon(tuple((x + a, y + b) for a, b in outline), DOCKING, None, 0.8))
        items.append(Circle(x, y, 0.9, INK, INK))
        if labelled:
            items.append(Text(x + 4, y + 4, f"{clean(p.name, 14)}  σZ {p.site_std[2]:.1f}", 5.5))
    semi = nice_step(largest / 2)
    bar = semi * factor * frame.scale
    bx, by = area[0] + 6, area[1] + area[3] - 12
    items.append(Line(((bx, by), (bx + bar, by)), INK, 1.4))
    items.append(Text(bx + bar + 4, by - 2, f"{semi:g} mm", 6))
    caption = (
        f"Horizontal 95 % error ellipses of the site coordinates, exaggerated {factor:g}×; "
        "σZ in mm beside each point."
    )
    if not labelled:
        caption += " Names are left out with more than 40 points."
    return Figure("Error ellipses of the site coordinates", caption, width, height, tuple(items))


def report_figures(report) -> tuple[Figure, ...]:
    """The figures of a :class:`~core.report.content.Report` that it has data for."""
    made = (
        plan_view(report.docking),
        residual_bars(report.docking),
        error_ellipses(report.site_points),
    )
    return tuple(f for f in made if f is not None)
