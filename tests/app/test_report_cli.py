"""``fieldcal report``: headless, read-only, every output, a clear refusal."""

from __future__ import annotations

import io

from pypdf import PdfReader

from app.cli import main
from core.docking.control_points import read_control_points
from tests.core.report.projects import table6_project, troubled_project


def test_report_writes_every_output_without_changing_the_project(tmp_path, capsys):
    project = troubled_project(tmp_path / "day.fieldcal")
    before = project.read_bytes()
    out = {k: tmp_path / f"out.{k}" for k in ("pdf", "html", "csv", "json", "proj", "gsi", "xml")}
    code = main(
        [
            "report",
            str(project),
            "-o",
            str(out["pdf"]),
            "--html",
            str(out["html"]),
            "--csv",
            str(out["csv"]),
            "--json",
            str(out["json"]),
            "--proj",
            str(out["proj"]),
            "--gsi",
            str(out["gsi"]),
            "--landxml",
            str(out["xml"]),
        ]
    )
    printed = capsys.readouterr().out
    assert code == 0
    assert "ACCEPTED — CHECK POINTS FAIL" in printed
    assert all(path.stat().st_size > 0 for path in out.values())
    assert project.read_bytes() == before  # read-only: not even the log changes
    assert not list(tmp_path.glob("*.lock"))
    first = PdfReader(io.BytesIO(out["pdf"].read_bytes())).pages[0].extract_text()
    assert "CP8" in first
    assert read_control_points(out["csv"]).ids == ("N1", "N2")
    assert read_control_points(out["gsi"]).ids == ("N1", "N2")


def test_report_refuses_a_project_without_an_accepted_docking(tmp_path, capsys):
    project = table6_project(tmp_path / "open.fieldcal", accepted=False)
    code = main(["report", str(project), "-o", str(tmp_path / "r.pdf")])
    error = capsys.readouterr().err
    assert code == 3
    assert "has no accepted docking" in error
    assert "accept a docking on the Docking page" in error
    assert not (tmp_path / "r.pdf").exists()


def test_report_without_an_output_says_what_to_give(tmp_path, capsys):
    project = table6_project(tmp_path / "t6.fieldcal")
    assert main(["report", str(project)]) == 2
    assert "give -o REPORT.pdf" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "missing.fieldcal"), "-o", "x.pdf"]) == 2
    assert "missing.fieldcal" in capsys.readouterr().err
