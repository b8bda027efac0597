"""The Report page and review mode's export on a saved project: preview, every export off
the GUI thread, the PDF opened when written, buttons big enough for gloves."""

from __future__ import annotations

import io

import pytest
from pypdf import PdfReader
from PySide6.QtCore import Qt

from app.review import ReviewWindow
from core.docking.control_points import read_control_points
from tests.app.main_window_fixtures import main_window, wait_idle  # noqa: F401 (a fixture)
from tests.core.report.projects import table6_project, troubled_project


@pytest.fixture
def opened(main_window, qtbot, tmp_path, monkeypatch):  # noqa: F811 (the fixture)
    path = troubled_project(tmp_path / "day.fieldcal")
    opened_urls = []
    monkeypatch.setattr(
        "app.pages.report.QDesktopServices.openUrl", lambda url: opened_urls.append(url)
    )
    main_window.session.open_project(str(path))
    wait_idle(qtbot, main_window)
    main_window.go_to(6)
    main_window.opened_urls = opened_urls
    return main_window


def test_the_report_page_previews_and_exports_every_format(opened, qtbot, tmp_path):
    page = opened.report_page
    assert page.make_button.height() >= 50
    qtbot.mouseClick(page.make_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: page.report is not None, timeout=20000)
    preview = page.preview.toPlainText()
    assert "ACCEPTED — CHECK POINTS FAIL" in preview
    assert "rejected point" in preview
    assert "check point beyond tolerance" in preview
    assert "warning(s)" in page.status.text()
    # The live table and the report state the same site coordinates and uncertainties.
    page.refresh()
    for r, p in enumerate(page.report.site_points):
        assert page.table.item(r, 0).text() == p.name
        assert page.table.item(r, 7).text() == f"{p.radius95:.2f}"
        assert page.table.item(r, 4).text() == f"{p.site_std[1]:.2f}"
    for kind, button in page.export_buttons.items():
        assert button.isEnabled(), kind
        assert button.height() >= 50, kind
    suffixes = {
        "pdf": "pdf",
        "html": "html",
        "csv": "csv",
        "json": "json",
        "proj": "proj",
        "gsi": "gsi",
        "landxml": "xml",
    }
    for kind, suffix in suffixes.items():
        page.export(kind, str(tmp_path / f"out.{suffix}"))
        wait_idle(qtbot, opened)
        assert (tmp_path / f"out.{suffix}").stat().st_size > 0, kind
    assert opened.errors == []
    first = PdfReader(io.BytesIO((tmp_path / "out.pdf").read_bytes())).pages[0].extract_text()
    assert "CP8" in first
    assert [u.toLocalFile() for u in opened.opened_urls] == [str(tmp_path / "out.pdf")]
    assert read_control_points(tmp_path / "out.csv").ids == ("N1", "N2")
    assert page.step_state().state == "done"
    actions = [e.action for e in opened.session.state.log]
    assert actions.count("export report") == len(suffixes)


def test_the_report_page_asks_for_a_save_and_marks_an_outdated_report(opened, qtbot):
    page = opened.report_page
    qtbot.mouseClick(page.make_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: page.report is not None, timeout=20000)
    opened.session.set_metadata({"notes": "changed after the report"})
    wait_idle(qtbot, opened)
    page.refresh()
    assert "unsaved changes" in page.status.text()
    qtbot.mouseClick(page.make_button, Qt.MouseButton.LeftButton)  # saves, then makes it
    wait_idle(qtbot, opened)
    qtbot.waitUntil(
        lambda: page.report is not None and not opened.session.project.dirty, timeout=20000
    )
    assert page.report.header.notes == "changed after the report"


def test_review_mode_exports_the_report_of_the_saved_file(qtbot, tmp_path, monkeypatch):
    path = troubled_project(tmp_path / "t6.fieldcal")
    before = path.read_bytes()
    opened_urls, errors = [], []
    monkeypatch.setattr(
        "app.review.window.QDesktopServices.openUrl", lambda url: opened_urls.append(url)
    )
    monkeypatch.setattr(
        "app.review.window.show_error", lambda parent, error, *a: errors.append(error)
    )
    window = ReviewWindow()
    qtbot.addWidget(window)
    with qtbot.waitSignal(window.opened, timeout=10000):
        window.open(path)
    assert window.report_button.isEnabled()
    window.export_report(tmp_path / "t6.pdf")
    qtbot.waitUntil(lambda: window.last_export is not None, timeout=20000)
    text = " ".join(PdfReader(str(tmp_path / "t6.pdf")).pages[0].extract_text().split())
    assert "ACCEPTED" in text
    assert [u.toLocalFile() for u in opened_urls] == [str(tmp_path / "t6.pdf")]
    window.last_export = None
    window.export_report(tmp_path / "t6.xml")
    qtbot.waitUntil(lambda: window.last_export is not None, timeout=20000)
    assert b"CgPoints" in (tmp_path / "t6.xml").read_bytes()
    assert path.read_bytes() == before
    assert errors == []
    window.export_report(tmp_path / "t6.docx")
    assert "cannot export .docx" in str(errors[0])


def test_review_mode_refuses_exports_without_an_accepted_docking(qtbot, tmp_path, monkeypatch):
    path = table6_project(tmp_path / "open.fieldcal", accepted=False)
    errors = []
    monkeypatch.setattr(
        "app.review.window.show_error", lambda parent, error, *a: errors.append(error)
    )
    window = ReviewWindow()
    qtbot.addWidget(window)
    with qtbot.waitSignal(window.opened, timeout=10000):
        window.open(path)
    window.export_report(tmp_path / "points.csv")
    qtbot.waitUntil(lambda: bool(errors), timeout=20000)
    assert "no accepted docking" in str(errors[0])
    assert not (tmp_path / "points.csv").exists()
