"""Control-point reports and exports: the content in :mod:`core.report.content`, laid out by
:mod:`core.report.layout`, drawn by :mod:`core.report.pdf` (reportlab) and
:mod:`core.report.html` (Jinja2); the files for the office in :mod:`core.report.exports`.

    review = ProjectReview.open(path)
    report = build_report(review)
    render_pdf(report, "report.pdf"); write_export("landxml", report, "points.xml")
"""

from core.report.content import (
    WARNING_KINDS,
    Report,
    ReportWarning,
    accepted_docking,
    build_report,
    check_tolerance_of,
)
from core.report.exports import EXPORT_KINDS, export_text, read_transform_json, write_export

__all__ = [
    "EXPORT_KINDS",
    "WARNING_KINDS",
    "Report",
    "ReportWarning",
    "accepted_docking",
    "build_report",
    "check_tolerance_of",
    "export_text",
    "read_transform_json",
    "write_export",
]
