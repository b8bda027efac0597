"""The report as one self-contained HTML file (Jinja2, autoescaped; figures as inline SVG).

The page carries the same sections and blocks as the PDF (:mod:`core.report.layout`). Every
piece of text goes through Jinja2's autoescape (or :func:`markupsafe.escape` inside the SVG),
and user text sits in ``<bdi>`` so that right-to-left names cannot reorder the rest of a
line. ``figures=False`` leaves the SVG out, for Qt's rich-text preview, which cannot draw it.
"""

from __future__ import annotations

from pathlib import Path

from jinja2 import Environment, FileSystemLoader, StrictUndefined
from markupsafe import Markup, escape

from core.errors import InputError
from core.report import figures as fig
from core.report.content import Report
from core.report.layout import report_sections
from core.report.text import clean

TEMPLATES = Path(__file__).resolve().parent / "templates"
_ANCHORS = {"start": "start", "middle": "middle", "end": "end"}


def _environment() -> Environment:
    env = Environment(
        loader=FileSystemLoader(str(TEMPLATES)),
        autoescape=True,
        undefined=StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    env.globals["kind_of"] = lambda block: type(block).__name__
    return env


def _n(value: float) -> str:
    return f"{value:.2f}"


def svg(figure: fig.Figure) -> Markup:
    """A report figure as inline SVG (y flipped: the figure's y axis points up)."""
    h = figure.height

    def point(x, y):
        return f"{_n(x)},{_n(h - y)}"

    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {_n(figure.width)} {_n(h)}" '
        f'width="{_n(figure.width * 1.4)}" height="{_n(h * 1.4)}" role="img" '
        f'aria-label="{escape(figure.title)}" font-family="DejaVu Sans, Arial, sans-serif">'
    ]
    for item in figure.items:
        if isinstance(item, fig.Line):
            dash = ' stroke-dasharray="2 2"' if item.dashed else ""
            pts = " ".join(point(*p) for p in item.points)
            parts.append(
                f'<polyline points="{pts}" fill="none" stroke="{item.colour}" '
                f'stroke-width="{_n(item.width)}"{dash}/>'
            )
        elif isinstance(item, fig.Circle):
            parts.append(
                f'<circle cx="{_n(item.x)}" cy="{_n(h - item.y)}" r="{_n(item.r)}" '
                f'stroke="{item.colour}" stroke-width="{_n(item.width)}" '
                f'fill="{item.fill or "none"}"/>'
            )
        elif isinstance(item, fig.Polygon):
            pts = " ".join(point(*p) for p in item.points)
            parts.append(
                f'<polygon points="{pts}" stroke="{item.colour}" '
                f'stroke-width="{_n(item.width)}" fill="{item.fill or "none"}"/>'
            )
        elif isinstance(item, fig.Text):
            weight = ' font-weight="bold"' if item.bold else ""
            parts.append(
                f'<text x="{_n(item.x)}" y="{_n(h - item.y)}" font-size="{_n(item.size)}" '
                f'text-anchor="{_ANCHORS.get(item.anchor, "start")}" fill="{item.colour}"'
                f"{weight}>{escape(item.text)}</text>"
            )
    parts.append("</svg>")
    return Markup("".join(parts))


def render_html(report: Report, path=None, *, figures: bool = True) -> str:
    """The report as HTML text; also written to ``path`` (UTF-8) when given."""
    env = _environment()
    sections = report_sections(report)
    if not figures:
        sections = tuple(s for s in sections if s.key != "figures")
    h = report.header
    title = " — ".join(x for x in (clean(h.project_name, 120), clean(h.site, 120)) if x)
    text = env.get_template("report.html.j2").render(
        sections=sections,
        header=h,
        title=title or "FieldCal report",
        file_name=clean(h.file_name, 120),
        svg=svg,
    )
    if path is not None:
        try:
            Path(path).write_text(text, encoding="utf-8", newline="\n")
        except OSError as error:
            raise InputError(
                f"Cannot write {path}: {error.strerror or error}.",
                "Choose another folder or file name.",
            ) from None
    return text
