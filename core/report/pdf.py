"""The report as PDF, drawn with reportlab (pure Python; no system library).

A4 portrait, a header (project, site, file) and a footer (page n of m, the file's SHA-256,
the time of the report) on every page; each section starts on a new page; figures are
vector graphics (reportlab's own drawing), tables split across pages with their header
repeated. The DejaVu Sans fonts shipped in ``resources/fonts`` carry Greek, the symbols
(σ, Δ, ±, ″, χ²) and most scripts, so nothing depends on the fonts of the machine.

User text arrives cleaned (:mod:`core.report.text`) and is escaped here for reportlab's
XML-like paragraph markup, so a name like ``<b>`` or ``&amp;`` prints as typed.
"""

from __future__ import annotations

import io
from pathlib import Path
from xml.sax.saxutils import escape

from bidi import get_display
from reportlab.graphics.shapes import Circle as RLCircle
from reportlab.graphics.shapes import Drawing, Group, PolyLine, String
from reportlab.graphics.shapes import Polygon as RLPolygon
from reportlab.lib import colors
from reportlab.lib.enums import TA_LEFT
from reportlab.lib.pagesizes import A4
from reportlab.lib.styles import ParagraphStyle
from reportlab.lib.units import mm
from reportlab.pdfbase import pdfmetrics
from reportlab.pdfbase.ttfonts import TTFont
from reportlab.pdfgen import canvas as pdfcanvas
from reportlab.platypus import (
    CondPageBreak,
    Flowable,
    KeepTogether,
    PageBreak,
    Paragraph,
    SimpleDocTemplate,
    Spacer,
    TableStyle,
)
from reportlab.platypus import Table as RLTable

from core.errors import InputError
from core.report import figures as fig
from core.report.content import Report
from core.report.layout import (
    Fields,
    FigureBlock,
    Heading,
    Para,
    Signature,
    Table,
    VerdictBox,
    report_sections,
)
from core.report.text import clean, has_right_to_left

FONT_DIR = Path(__file__).resolve().parents[2] / "resources" / "fonts"
FONT = "FieldCalSans"
FONT_BOLD = "FieldCalSans-Bold"
PAGE = A4
MARGIN = 16 * mm
FRAME_WIDTH = PAGE[0] - 2 * MARGIN


def register_fonts() -> None:
    if FONT in pdfmetrics.getRegisteredFontNames():
        return
    regular = FONT_DIR / "DejaVuSansCondensed.ttf"
    bold = FONT_DIR / "DejaVuSansCondensed-Bold.ttf"
    if not (regular.exists() and bold.exists()):
        raise InputError(
            f"The report fonts are missing from {FONT_DIR}.",
            "Reinstall FieldCal: the installation is incomplete.",
        )
    pdfmetrics.registerFont(TTFont(FONT, str(regular)))
    pdfmetrics.registerFont(TTFont(FONT_BOLD, str(bold)))
    pdfmetrics.registerFontFamily(
        FONT, normal=FONT, bold=FONT_BOLD, italic=FONT, boldItalic=FONT_BOLD
    )


def visual(text: str) -> str:
    """Text in the order its glyphs are drawn: right-to-left runs (Hebrew, Arabic) reversed
    by the Unicode bidirectional algorithm (python-bidi), each line on its own — a PDF
    draws glyphs left to right as given. Letters are not shaped: Arabic shows its isolated
    forms."""
    if not has_right_to_left(text):
        return text
    return "\n".join(get_display(line) for line in text.split("\n"))


def paragraph_text(text: str) -> str:
    """Plain text as reportlab paragraph markup: in visual order, &, <, > escaped, line
    breaks as <br/>."""
    return escape(visual(str(text))).replace("\n", "<br/>")


def _styles() -> dict[str, ParagraphStyle]:
    base = ParagraphStyle("body", fontName=FONT, fontSize=8.5, leading=11, alignment=TA_LEFT)
    return {
        "body": base,
        "small": ParagraphStyle("small", base, fontSize=7.5, leading=9.5),
        "code": ParagraphStyle(
            "code",
            base,
            fontSize=7.5,
            leading=9.5,
            backColor=colors.HexColor("#f2f2f2"),
            borderPadding=3,
        ),
        "fail": ParagraphStyle(
            "fail", base, fontName=FONT_BOLD, textColor=colors.HexColor(fig.FAIL)
        ),
        "good": ParagraphStyle("good", base),
        "cell": ParagraphStyle("cell", base, fontSize=7.5, leading=9),
        "cellbold": ParagraphStyle("cellbold", base, fontName=FONT_BOLD, fontSize=7.5, leading=9),
        "cellright": ParagraphStyle("cellright", base, fontSize=7.5, leading=9, alignment=2),
        "head": ParagraphStyle("head", base, fontName=FONT_BOLD, fontSize=7.5, leading=9),
        "h1": ParagraphStyle("h1", base, fontName=FONT_BOLD, fontSize=15, leading=19, spaceAfter=6),
        "h2": ParagraphStyle("h2", base, fontName=FONT_BOLD, fontSize=13, leading=16, spaceAfter=6),
        "h3": ParagraphStyle(
            "h3", base, fontName=FONT_BOLD, fontSize=10, leading=13, spaceBefore=8, spaceAfter=3
        ),
        "caption": ParagraphStyle(
            "caption", base, fontSize=7, leading=8.5, textColor=colors.HexColor("#333333")
        ),
        "verdict": ParagraphStyle("verdict", base, fontName=FONT_BOLD, fontSize=14, leading=18),
    }


class _NumberedCanvas(pdfcanvas.Canvas):
    """Two passes in one: pages are kept until the end, then each is drawn with its header
    and footer, knowing the page count ("page n of m")."""

    def __init__(self, *args, decorate=None, **kwargs):
        super().__init__(*args, **kwargs)
        self._pages = []
        self._decorate = decorate

    def showPage(self):  # noqa: N802 (reportlab's name)
        self._pages.append(dict(self.__dict__))
        self._startPage()

    def save(self):
        total = len(self._pages)
        for state in self._pages:
            self.__dict__.update(state)
            self._decorate(self, self._pageNumber, total)
            super().showPage()
        super().save()


def _fit(canvas, text: str, font: str, size: float, width: float) -> str:
    """``text`` cut (with an ellipsis) to fit ``width`` points."""
    if pdfmetrics.stringWidth(text, font, size) <= width:
        return text
    while text and pdfmetrics.stringWidth(text + "…", font, size) > width:
        text = text[:-1]
    return text + "…"


def _decorator(report: Report):
    h = report.header
    left = visual(
        " — ".join(x for x in (clean(h.project_name, 120), clean(h.site, 120)) if x)
        or "FieldCal report"
    )
    right = visual(clean(h.file_name, 120))
    footer_left = (
        f"SHA-256 {h.file_sha256[:16]}…  ·  report {h.generated_utc}  ·  "
        f"FieldCal {h.fieldcal_version}"
    )

    def decorate(canvas, number: int, total: int) -> None:
        width, height = PAGE
        canvas.saveState()
        canvas.setFont(FONT, 7.5)
        y = height - MARGIN + 6 * mm
        canvas.drawString(MARGIN, y, _fit(canvas, left, FONT, 7.5, FRAME_WIDTH * 0.62))
        canvas.drawRightString(
            width - MARGIN, y, _fit(canvas, right, FONT, 7.5, FRAME_WIDTH * 0.36)
        )
        canvas.setLineWidth(0.5)
        canvas.line(MARGIN, y - 2.5, width - MARGIN, y - 2.5)
        y = MARGIN - 8 * mm
        canvas.line(MARGIN, y + 9, width - MARGIN, y + 9)
        canvas.drawString(MARGIN, y, _fit(canvas, footer_left, FONT, 7.5, FRAME_WIDTH * 0.78))
        canvas.setFont(FONT_BOLD, 8)
        canvas.drawRightString(width - MARGIN, y, f"page {number} of {total}")
        canvas.restoreState()

    return decorate


# ---------------------------------------------------------------------------- blocks
def _para(text: str, style: ParagraphStyle) -> Paragraph:
    return Paragraph(paragraph_text(text), style)


_CELL_SIZE = 7.5
_PADDING = 2.5


def _cell(text: str, width: float, style: ParagraphStyle, bold: bool = False):
    """A table cell: the plain string when it fits on one line (reportlab draws those
    without parsing markup, some fifty times faster), a wrapping Paragraph otherwise."""
    font = FONT_BOLD if bold else FONT
    if "\n" not in text and pdfmetrics.stringWidth(text, font, _CELL_SIZE) <= width - 2 * _PADDING:
        return visual(text)
    return _para(text, style)


def _base_style(header: bool) -> list:
    return [
        ("FONT", (0, 0), (-1, -1), FONT, _CELL_SIZE, 9),
        *([("FONT", (0, 0), (-1, 0), FONT_BOLD, _CELL_SIZE, 9)] if header else []),
        ("VALIGN", (0, 0), (-1, -1), "TOP"),
        ("TOPPADDING", (0, 0), (-1, -1), 1.2),
        ("BOTTOMPADDING", (0, 0), (-1, -1), 1.2),
        ("LEFTPADDING", (0, 0), (-1, -1), _PADDING),
        ("RIGHTPADDING", (0, 0), (-1, -1), _PADDING),
    ]


def _fields(block: Fields, s) -> RLTable:
    widths = [FRAME_WIDTH * 0.3, FRAME_WIDTH * 0.7]
    data = [
        [_cell(k, widths[0], s["head"], True), _cell(v, widths[1], s["cell"])]
        for k, v in block.rows
    ]
    table = RLTable(data, colWidths=widths, hAlign="LEFT")
    styles = _base_style(False)
    styles += [
        ("FONT", (0, 0), (0, -1), FONT_BOLD, _CELL_SIZE, 9),
        ("LINEBELOW", (0, 0), (-1, -1), 0.25, colors.HexColor("#bbbbbb")),
    ]
    table.setStyle(TableStyle(styles))
    return table


def _table(block: Table, s) -> list:
    n = len(block.header)
    weights = block.widths or (1.0,) * n
    total = sum(weights)
    widths = [FRAME_WIDTH * w / total for w in weights]
    right = [
        ParagraphStyle("r", s["cell"], alignment=2),
        ParagraphStyle("rb", s["cellbold"], alignment=2),
    ]
    data = [[_cell(h, widths[c], s["head"], True) for c, h in enumerate(block.header)]]
    styles = _base_style(True)
    styles += [
        ("LINEBELOW", (0, 0), (-1, 0), 0.8, colors.black),
        ("LINEBELOW", (0, 1), (-1, -1), 0.2, colors.HexColor("#bbbbbb")),
    ]
    for c, align in enumerate(block.align):
        if align == "r":
            styles.append(("ALIGN", (c, 0), (c, -1), "RIGHT"))
    for k, row in enumerate(block.rows, start=1):
        mark = block.mark(k - 1)
        bold = mark in ("bold", "fail")
        cells = []
        for c, value in enumerate(row):
            left = s["cellbold"] if bold else s["cell"]
            style = right[bold] if block.align[c] == "r" else left
            cells.append(_cell(value, widths[c], style, bold))
        data.append(cells)
        if bold:
            styles.append(("FONT", (0, k), (-1, k), FONT_BOLD, _CELL_SIZE, 9))
        if mark == "fail":
            styles.append(("BACKGROUND", (0, k), (-1, k), colors.HexColor("#f8d7d7")))
        elif mark == "muted":
            styles.append(("TEXTCOLOR", (0, k), (-1, k), colors.HexColor("#666666")))
        elif mark == "bold":
            styles.append(("BACKGROUND", (0, k), (-1, k), colors.HexColor("#eeeeee")))
    if all(isinstance(cell, str) for row in data for cell in row):
        table = _FastTable(
            data, widths, block.align, [""] + [block.mark(k) for k in range(len(block.rows))]
        )
    else:
        table = RLTable(data, colWidths=widths, repeatRows=1, hAlign="LEFT")
        table.setStyle(TableStyle(styles))
    out = [table]
    if block.caption:
        out.append(_para(block.caption, s["caption"]))
    out.append(Spacer(1, 4))
    return out


_ROW_HEIGHT = 11.4
_BACKGROUNDS = {"fail": colors.HexColor("#f8d7d7"), "bold": colors.HexColor("#eeeeee")}
_RULE = colors.HexColor("#bbbbbb")
_MUTED = colors.HexColor("#666666")


class _FastTable(Flowable):
    """A table of one-line cells drawn straight onto the canvas in one text object: the
    same look as the styled reportlab Table, a fraction of its time (a report of 200 points
    has 15,000 cells). Splits between rows and repeats its header row on the next page."""

    def __init__(self, rows, widths, align, marks):
        super().__init__()
        self.rows, self.widths, self.align, self.marks = rows, widths, align, marks
        self.hAlign = "LEFT"

    def wrap(self, available_width, available_height):
        self.width = sum(self.widths)
        self.height = len(self.rows) * _ROW_HEIGHT
        return self.width, self.height

    def split(self, available_width, available_height):
        fits = int(available_height // _ROW_HEIGHT) - 1  # data rows below the header
        body = len(self.rows) - 1
        if fits < 1 or body <= fits:
            return [] if fits < 1 else [self]
        head = [self.rows[0]], [self.marks[0]]
        first = _FastTable(self.rows[: fits + 1], self.widths, self.align, self.marks[: fits + 1])
        rest = _FastTable(
            head[0] + self.rows[fits + 1 :],
            self.widths,
            self.align,
            head[1] + self.marks[fits + 1 :],
        )
        return [first, rest]

    def draw(self):
        canvas = self.canv
        top = self.height
        for k, mark in enumerate(self.marks):
            if mark in _BACKGROUNDS:
                canvas.setFillColor(_BACKGROUNDS[mark])
                canvas.rect(
                    0, top - (k + 1) * _ROW_HEIGHT, self.width, _ROW_HEIGHT, stroke=0, fill=1
                )
        canvas.setStrokeColor(colors.black)
        canvas.setLineWidth(0.8)
        canvas.line(0, top - _ROW_HEIGHT, self.width, top - _ROW_HEIGHT)
        canvas.setStrokeColor(_RULE)
        canvas.setLineWidth(0.2)
        for k in range(2, len(self.rows) + 1):
            y = top - k * _ROW_HEIGHT
            canvas.line(0, y, self.width, y)
        text = canvas.beginText()
        edges = [0.0]
        for w in self.widths:
            edges.append(edges[-1] + w)
        for k, (row, mark) in enumerate(zip(self.rows, self.marks, strict=True)):
            font = FONT_BOLD if k == 0 or mark in ("bold", "fail") else FONT
            text.setFont(font, _CELL_SIZE)
            text.setFillColor(_MUTED if mark == "muted" else colors.black)
            baseline = top - k * _ROW_HEIGHT - 1.2 - _CELL_SIZE
            for c, cell in enumerate(row):
                if not cell:
                    continue
                if self.align[c] == "r":
                    x = edges[c + 1] - _PADDING - pdfmetrics.stringWidth(cell, font, _CELL_SIZE)
                else:
                    x = edges[c] + _PADDING
                text.setTextOrigin(x, baseline)
                text.textOut(cell)
        canvas.drawText(text)


def _verdict(block: VerdictBox, s) -> RLTable:
    colour = colors.HexColor("#1b7a1b") if block.passed else colors.HexColor(fig.FAIL)
    data = [[_para(block.headline, ParagraphStyle("v", s["verdict"], textColor=colour))]]
    for severity, text in block.lines:
        style = s["fail"] if severity == "fail" else s["body"]
        data.append([_para(text, style)])
    table = RLTable(data, colWidths=[FRAME_WIDTH], hAlign="LEFT")
    table.setStyle(
        TableStyle(
            [
                ("BOX", (0, 0), (-1, -1), 2.0, colour),
                ("LINEBELOW", (0, 0), (-1, 0), 0.8, colour),
                ("LEFTPADDING", (0, 0), (-1, -1), 6),
                ("TOPPADDING", (0, 0), (-1, -1), 2),
                ("BOTTOMPADDING", (0, 0), (-1, -1), 2),
            ]
        )
    )
    return table


def _signature(block: Signature, s) -> RLTable:
    rows = [[_para(label, s["head"]), ""] for label in block.fields]
    heights = [22] * (len(rows) - 1) + [60]
    table = RLTable(
        rows, colWidths=[FRAME_WIDTH * 0.25, FRAME_WIDTH * 0.75], rowHeights=heights, hAlign="LEFT"
    )
    table.setStyle(
        TableStyle(
            [
                ("BOX", (0, 0), (-1, -1), 1.0, colors.black),
                ("INNERGRID", (0, 0), (-1, -1), 0.5, colors.black),
                ("VALIGN", (0, 0), (-1, -1), "TOP"),
            ]
        )
    )
    return KeepTogether([Spacer(1, 8), _para("Inspection", s["h3"]), table])


def drawing(figure: fig.Figure) -> Drawing:
    """A report figure as a reportlab vector drawing."""
    d = Drawing(figure.width, figure.height)
    group = Group()
    for item in figure.items:
        if isinstance(item, fig.Line):
            shape = PolyLine(
                [v for p in item.points for v in p],
                strokeColor=colors.HexColor(item.colour),
                strokeWidth=item.width,
            )
            if item.dashed:
                shape.strokeDashArray = [2, 2]
        elif isinstance(item, fig.Circle):
            shape = RLCircle(
                item.x,
                item.y,
                item.r,
                strokeColor=colors.HexColor(item.colour),
                strokeWidth=item.width,
                fillColor=colors.HexColor(item.fill) if item.fill else None,
            )
        elif isinstance(item, fig.Polygon):
            shape = RLPolygon(
                [v for p in item.points for v in p],
                strokeColor=colors.HexColor(item.colour),
                strokeWidth=item.width,
                fillColor=colors.HexColor(item.fill) if item.fill else None,
            )
        elif isinstance(item, fig.Text):
            shape = String(
                item.x,
                item.y,
                visual(item.text),
                fontName=FONT_BOLD if item.bold else FONT,
                fontSize=item.size,
                fillColor=colors.HexColor(item.colour),
                textAnchor=item.anchor,
            )
        else:
            continue
        group.add(shape)
    d.add(group)
    return d


def _figure(block: FigureBlock, s) -> KeepTogether:
    f = block.figure
    return KeepTogether(
        [_para(f.title, s["h3"]), drawing(f), _para(f.caption, s["caption"]), Spacer(1, 6)]
    )


def render_pdf(report: Report, path=None) -> bytes:
    """The PDF's bytes; also written to ``path`` when given."""
    register_fonts()
    s = _styles()
    story: list = []
    for number, section in enumerate(report_sections(report)):
        if number:
            story.append(PageBreak())
        story.append(_para(section.title, s["h1" if number == 0 else "h2"]))
        for block in section.blocks:
            if isinstance(block, Heading):
                story.append(CondPageBreak(60))
                story.append(_para(block.text, s["h3"]))
            elif isinstance(block, Para):
                story.append(_para(block.text, s.get(block.kind, s["body"])))
                story.append(Spacer(1, 3))
            elif isinstance(block, Fields):
                story.append(_fields(block, s))
                story.append(Spacer(1, 4))
            elif isinstance(block, Table):
                story.extend(_table(block, s))
            elif isinstance(block, VerdictBox):
                story.append(Spacer(1, 6))
                story.append(_verdict(block, s))
            elif isinstance(block, FigureBlock):
                story.append(_figure(block, s))
            elif isinstance(block, Signature):
                story.append(_signature(block, s))
    buffer = io.BytesIO()
    h = report.header
    doc = SimpleDocTemplate(
        buffer,
        pagesize=PAGE,
        leftMargin=MARGIN,
        rightMargin=MARGIN,
        topMargin=MARGIN + 4 * mm,
        bottomMargin=MARGIN + 2 * mm,
        title=f"FieldCal report — {clean(h.project_name, 120)}",
        author=clean(h.operator, 120),
        subject=f"{clean(h.file_name, 120)} SHA-256 {h.file_sha256}",
        creator=f"FieldCal {h.fieldcal_version}",
        invariant=1,
    )
    decorate = _decorator(report)
    doc.build(story, canvasmaker=lambda *a, **k: _NumberedCanvas(*a, decorate=decorate, **k))
    data = buffer.getvalue()
    if path is not None:
        write_bytes(path, data)
    return data


def write_bytes(path, data: bytes) -> None:
    try:
        Path(path).write_bytes(data)
    except OSError as error:
        raise InputError(
            f"Cannot write {path}: {error.strerror or error}.",
            "Choose another folder or file name, or close the file if another program has it open.",
        ) from None
