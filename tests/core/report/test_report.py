"""The report's content, its PDF (read back with pypdf) and its HTML."""

from __future__ import annotations

import io
import re
from datetime import UTC, datetime

import numpy as np
import pytest
from pypdf import PdfReader

from core.docking.checks import CheckTolerance
from core.project.review import ProjectReview
from core.report import build_report
from core.report.html import render_html
from core.report.layout import num
from core.report.pdf import paragraph_text, render_pdf
from core.report.text import NAME_LIMIT, clean
from tests.core.report.projects import (
    TABLE6_AVERAGE,
    TABLE6_DIFFERENCES,
    hostile_project,
    table6_project,
    troubled_project,
)

NOW = datetime(2026, 12, 20, 15, 0, tzinfo=UTC)


def pdf_text(data: bytes) -> tuple[str, list[str]]:
    """The text of the whole PDF and of each page, blanks and line breaks as one blank (the
    extraction puts table cells on lines of their own)."""
    pages = [" ".join(page.extract_text().split()) for page in PdfReader(io.BytesIO(data)).pages]
    return " ".join(pages), pages


@pytest.fixture(scope="module")
def table6(tmp_path_factory):
    return table6_project(tmp_path_factory.mktemp("t6") / "table6.fieldcal")


@pytest.fixture(scope="module")
def troubled(tmp_path_factory):
    return troubled_project(tmp_path_factory.mktemp("tr") / "troubled.fieldcal")


@pytest.fixture(scope="module")
def hostile(tmp_path_factory):
    return hostile_project(tmp_path_factory.mktemp("ho") / "hostile.fieldcal")


# ---------------------------------------------------------------- 000 Table 6, golden
def test_the_report_reproduces_000_table_6(table6):
    report = build_report(
        ProjectReview.open(table6), tolerance=CheckTolerance("fixed", fixed_mm=5.0), now=NOW
    )
    d = report.docking
    assert [c.id for c in d.checks] == [str(k) for k in range(1, 12)]
    differences = np.array([c.difference for c in d.checks])
    lengths = np.array([c.length for c in d.checks])
    # The paper's printed values come from unrounded coordinates (see test_estimate.py).
    assert np.abs(differences - TABLE6_DIFFERENCES[:, :3]).max() < 0.051
    assert np.abs(lengths - TABLE6_DIFFERENCES[:, 3]).max() < 0.101
    assert np.abs(d.check_mean - TABLE6_AVERAGE).max() < 0.06
    assert np.isclose(d.check_max[1], -2.8)
    assert np.isclose(d.check_max[3], np.linalg.norm([1.9, 2.4, -2.4]))
    assert report.verdict.check_verdict == "PASS"
    assert report.verdict.headline == "ACCEPTED — CHECK POINTS PASS"
    # Table 5's transform, position vector, comes out of the three exact docking points.
    pv = d.parameters["position_vector"].values
    assert np.allclose(pv[:3], [113526.6, 97152.5, 8704.9], atol=1e-6)
    assert np.isclose(pv[6], -1200.0, atol=1e-6)

    _text, pages = pdf_text(render_pdf(report))
    docking_page = next(p for p in pages if "Check points (000 Table 6)" in p)
    for c in d.checks:
        row = " ".join([c.id, *(num(v, 1, True) for v in c.difference), num(c.length, 1)])
        assert row in docking_page, row
    assert "Max +2.0 −2.8 −2.4 3.9" in docking_page
    mean = " ".join(num(v, 1, True) for v in d.check_mean[:3])
    assert f"Mean {mean} 2.7" in docking_page
    assert "ACCEPTED — CHECK POINTS PASS" in pages[0]
    assert "Check points PASS: 11 of 11 within ΔL ≤ 5 mm." in pages[0]


def test_a_tighter_tolerance_fails_the_table_6_points_beyond_it(table6):
    report = build_report(
        ProjectReview.open(table6), tolerance=CheckTolerance("fixed", fixed_mm=3.0), now=NOW
    )
    failed = [c.id for c in report.docking.checks if c.verdict == "FAIL"]
    assert failed == ["4", "5", "9"]  # ΔL 3.7, 3.1, 3.9 mm
    assert report.verdict.headline == "ACCEPTED — CHECK POINTS FAIL"
    flagged = [w.subject for w in report.warnings if w.kind == "check point beyond tolerance"]
    assert flagged == failed
    assert all(w.severity == "fail" for w in report.warnings[:3])
    text, pages = pdf_text(render_pdf(report))
    assert "ACCEPTED — CHECK POINTS FAIL" in pages[0]
    assert "Check point 9: ΔL 3.9 mm exceeds its tolerance 3.0 mm" in pages[0]
    assert "4 +2.0 +2.5 +1.9 3.7 3.0 FAIL" in text


def test_a_tolerance_stored_in_the_metadata_is_used(table6, monkeypatch):
    review = ProjectReview.open(table6)
    stored = CheckTolerance("fixed", fixed_mm=3.0)
    meta = review.summary.metadata
    monkeypatch.setattr(type(meta), "check_tolerance", stored, raising=False)
    report = build_report(review, now=NOW)
    assert report.tolerance == stored
    assert report.verdict.check_verdict == "FAIL"


def test_without_an_accepted_docking_the_report_says_so_first(tmp_path):
    path = table6_project(tmp_path / "open.fieldcal", accepted=False)
    report = build_report(ProjectReview.open(path), now=NOW)
    assert not report.accepted
    assert report.verdict.headline == "NOT ACCEPTED"
    assert report.warnings[0].kind == "no accepted docking"
    text, pages = pdf_text(render_pdf(report))
    assert "NOT ACCEPTED" in pages[0]
    assert "NOT CERTIFIED" not in text  # no measured points, so no site table
    assert "No docking was accepted" in pages[0]


# ---------------------------------------------------------------- a troubled day
def test_a_rejected_point_a_failing_check_and_an_excluded_posture_are_all_warned(troubled):
    report = build_report(ProjectReview.open(troubled), now=NOW)
    kinds = {(w.kind, w.subject) for w in report.warnings}
    assert ("rejected point", "CP3") in kinds
    assert ("check point beyond tolerance", "CP8") in kinds
    assert ("excluded posture", "N1 / posture 2") in kinds
    assert any(w.kind == "solver note" and "CP3" in w.message for w in report.warnings)
    # Failing first, then warnings, then notes.
    order = [w.severity for w in report.warnings]
    assert order == sorted(order, key=["fail", "warning", "note"].index)
    assert report.docking.rejected == ("CP3",)
    n1 = next(p for p in report.points if p.name == "N1")
    assert [q.used for q in n1.postures] == [True, False, True]
    assert n1.postures[1].reason == "excluded by the operator"
    site = {p.name: p for p in report.site_points}
    assert site["N1"].postures == 2
    assert site["N2"].postures == 3

    text, pages = pdf_text(render_pdf(report, None))
    summary = pages[0]
    assert "ACCEPTED — CHECK POINTS FAIL" in summary
    assert "FAIL · check point beyond tolerance · CP8" in summary
    assert "WARNING · rejected point · CP3" in summary
    warnings_page = pages[-1]
    assert "Warnings" in warnings_page
    for word in ("rejected point", "check point beyond tolerance", "excluded posture"):
        assert word in warnings_page
    assert re.search(r"CP3 docking .*rejected \(weight 0\)", text)
    assert f"page {len(pages)} of {len(pages)}" in pages[-1]
    assert "page 1 of" in pages[0]


def test_the_pdf_carries_the_final_site_coordinates_with_their_uncertainty(troubled):
    report = build_report(ProjectReview.open(troubled), now=NOW)
    _, pages = pdf_text(render_pdf(report))
    page = next(p for p in pages if "Final site coordinates Point" in p)
    for p in report.site_points:
        s = p.site_std
        row = " ".join(
            [
                p.name,
                num(p.site[1] / 1000, 4),
                num(p.site[0] / 1000, 4),
                num(p.site[2] / 1000, 4),
                num(s[1], 2),
                num(s[0], 2),
                num(s[2], 2),
                num(p.radius95, 2),
                str(p.postures),
            ]
        )
        assert row in page, row
        assert 1.5 < p.radius95 / np.sqrt(np.trace(p.site_covariance)) < 2.0


def test_every_page_has_the_header_and_footer(troubled):
    report = build_report(ProjectReview.open(troubled), now=NOW)
    _, pages = pdf_text(render_pdf(report))
    for k, page in enumerate(pages, start=1):
        assert "Hall 3 — Kalibrierung — Werft Süd, Dock 2" in page
        assert f"page {k} of {len(pages)}" in page
        assert report.header.file_sha256[:16] in page


def test_the_header_names_the_file_by_its_sha256_and_the_instruments(troubled):
    import hashlib

    report = build_report(ProjectReview.open(troubled), now=NOW)
    h = report.header
    assert h.file_sha256 == hashlib.sha256(troubled.read_bytes()).hexdigest()
    assert h.generated_utc == "2026-12-20 15:00:00 UTC"
    assert h.transmitter_serials == ("TX-0042",)
    _text, pages = pdf_text(render_pdf(report))
    assert h.file_sha256 in pages[0]
    for word in ("TX-0042", "ARR-7", "TS16 1234567", "A. Surveyor", "Signature", "Remarks"):
        assert word in pages[0]


def test_html_carries_the_same_sections_and_numbers(troubled):
    report = build_report(ProjectReview.open(troubled), now=NOW)
    html = render_html(report)
    for key in ("summary", "instruments", "points", "docking", "figures", "site", "warnings"):
        assert f'<section id="{key}">' in html
    assert html.count("<svg") == 3
    assert "ACCEPTED — CHECK POINTS FAIL" in html
    for p in report.site_points:
        assert num(p.radius95, 2) in html
    assert "CP8" in html
    assert "rejected point" in html
    preview = render_html(report, figures=False)
    assert "<svg" not in preview
    assert "Final site coordinates" in preview


# ---------------------------------------------------------------- hostile user text
def test_hostile_names_are_escaped_cut_and_cleaned(hostile):
    report = build_report(ProjectReview.open(hostile), now=NOW)
    data = render_pdf(report)
    text, _pages = pdf_text(data)
    # Markup is printed as typed, never interpreted.
    assert "<b>bold</b> & <script>alert(1)</script> ]]>" in text
    # 10,000 characters are cut to a name's length with an ellipsis, and nothing runs off.
    joined = "".join(text.split())  # a long name wraps over lines in its cell
    assert "W" * (NAME_LIMIT - 1) + "…" in joined
    assert text.count("W") < 10_000 // 2
    assert "\x00" not in text
    assert "\u202e" not in text
    assert "PQevil" in text
    html = render_html(report)
    assert "<script>" not in html
    assert "<b>bold" not in html
    assert "&lt;b&gt;bold&lt;/b&gt; &amp; &lt;script&gt;" in html
    assert "\x00" not in html
    assert "\u202e" not in html
    assert "<bdi>נקודה שלום 7</bdi>" in html
    assert "W" * 1500 not in html


def test_clean_removes_controls_and_bidi_overrides_and_cuts():
    assert clean("a\x00b\u202ec\td\n e") == "abc d e"
    assert clean("x" * 50, 10) == "x" * 9 + "…"
    assert clean("line 1\r\n\r\nline 2", keep_lines=True) == "line 1\nline 2"
    assert paragraph_text('<font size="40">&amp;') == '&lt;font size="40"&gt;&amp;amp;'


def test_the_review_reads_every_estimate_without_decoding_postures(troubled):
    from tests.core.project.fixtures import assert_same

    review = ProjectReview.open(troubled)
    points = review.points()
    assert [p.name for p in points] == ["N1", "N2"]
    for point in points:
        full = review.point(point.id)
        assert point.postures == ()
        assert len(full.postures) == 3
        assert_same(point.estimate, full.estimate)
        assert point.description == full.description


def test_with_reproduce_a_stored_result_that_does_not_solve_again_is_a_failure(tmp_path):
    import h5py

    from tests.core.project.fixtures import edit_pack

    path = troubled_project(tmp_path / "day.fieldcal")
    report = build_report(ProjectReview.open(path), reproduce=True, now=NOW)
    assert not [w for w in report.warnings if w.kind == "not reproducible"]
    with h5py.File(path, "r+") as file:
        node = file["/points/point-0001/postures/0"]
        stored = node.attrs["fieldcal.arrays"]["resection/translation"].copy()
        edit_pack(node, "resection/translation", stored + 5.0)  # 5 mm off, as damage would
    report = build_report(ProjectReview.open(path), reproduce=True, now=NOW)
    failures = [w for w in report.warnings if w.kind == "not reproducible"]
    assert failures
    assert all(w.severity == "fail" for w in failures)
    assert report.warnings[0].kind == "not reproducible" or report.warnings[0].severity == "fail"


def test_right_to_left_text_is_drawn_in_visual_order():
    from core.report.pdf import visual

    assert visual("נקודה שלום 7") == "7 םולש הדוקנ"
    assert visual("Point נקודה-2 ok") == "Point 2-הדוקנ ok"
    assert visual("P001 <b>") == "P001 <b>"
    # Brackets in a right-to-left run are mirrored, and still escaped.
    assert paragraph_text("נקודה <1>") == "&gt;1&lt; הדוקנ"


def test_an_instrument_changed_after_measuring_warns_every_result_it_outdates(tmp_path):
    """A project with a rejected point, a failing check *and* an outdated instrument: the
    transmitter's parameters were retyped after the postures were solved with them."""
    import dataclasses

    from core.project import model, store

    path = troubled_project(tmp_path / "day.fieldcal")
    handle = store.open_project(path)
    project: model.Project = handle.project
    tx_record = next(iter(project.state.transmitters.values()))
    tx = tx_record.transmitter
    changed = dataclasses.replace(tx, offsets=tx.offsets + 0.5)
    project.update_transmitter(tx_record.id, transmitter=changed)
    handle.save()
    handle.close()
    report = build_report(ProjectReview.open(path), now=NOW)
    outdated = [w for w in report.warnings if w.kind == "outdated"]
    assert {w.subject for w in outdated} >= {"N1", "N2"}
    assert all(w.severity == "fail" for w in outdated)
    assert any(w.kind == "rejected point" for w in report.warnings)
    assert any(w.kind == "check point beyond tolerance" for w in report.warnings)


def test_a_docking_accepted_over_a_failing_check_shows_the_recorded_reason(tmp_path):
    import dataclasses

    from core.project import store

    path = troubled_project(tmp_path / "day.fieldcal")
    handle = store.open_project(path)
    project = handle.project
    docking = next(d for d in project.state.dockings.values() if d.label == "accepted")
    note = "CP8 was knocked by a forklift; re-staked tomorrow"
    project.replace_record(
        "dockings", dataclasses.replace(docking, acceptance_note=note), "accept over FAIL"
    )
    handle.save()
    handle.close()
    report = build_report(ProjectReview.open(path), now=NOW)
    accepted = [w for w in report.warnings if w.kind == "accepted over a failing check"]
    assert len(accepted) == 1
    assert note in accepted[0].message
    assert accepted[0].severity == "fail"
