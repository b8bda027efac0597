"""Render one page of each report section to docs/screenshots/report-*.png (60 dpi).

Run from the repository root: ``.venv/bin/python docs/screenshots/report_pages.py``. Needs
``pdftoppm`` (poppler-utils). The summary and warnings pages come from a troubled day (a
rejected docking point, a failing check point, an excluded posture: see
tests/core/report/projects.py), the others from 12 points spread over a hall
(bench/bench_report.py).
"""

from __future__ import annotations

import io
import pathlib
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_report import build  # noqa: E402
from pypdf import PdfReader  # noqa: E402

from core.project.review import ProjectReview  # noqa: E402
from core.report import build_report  # noqa: E402
from core.report.pdf import render_pdf  # noqa: E402
from tests.core.report.projects import troubled_project  # noqa: E402

SECTIONS = {
    "summary": ("troubled", "Control-point calibration report"),
    "instruments": ("troubled", "Instruments"),
    "points": ("hall", "Measured points"),
    "docking": ("hall", "Docking"),
    "figures": ("hall", "Figures"),
    "site": ("hall", "Final site coordinates"),
    "warnings": ("troubled", "Warnings"),
}


def main() -> int:
    out = ROOT / "docs" / "screenshots"
    with tempfile.TemporaryDirectory() as folder:
        folder = pathlib.Path(folder)
        hall = folder / "hall.fieldcal"
        build(hall, 12, 60_000)
        pdfs = {}
        for key, path in (("hall", hall), ("troubled", troubled_project(folder / "day.fieldcal"))):
            pdf = folder / f"{key}.pdf"
            render_pdf(build_report(ProjectReview.open(path)), pdf)
            pdfs[key] = pdf
        for section, (key, title) in SECTIONS.items():
            pages = PdfReader(io.BytesIO(pdfs[key].read_bytes())).pages
            lines = [p.extract_text().splitlines() for p in pages]
            # The title is the first line after the page header (project — site, file).
            number = next(k for k, text in enumerate(lines, 1) if title in text[:4])
            target = out / f"report-{section}"
            subprocess.run(
                [
                    "pdftoppm",
                    "-r",
                    "60",
                    "-png",
                    "-singlefile",
                    "-f",
                    str(number),
                    "-l",
                    str(number),
                    str(pdfs[key]),
                    str(target),
                ],
                check=True,
            )
            print(f"{target}.png  (page {number} of the {key} report)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
