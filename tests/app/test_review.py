"""Review mode on a real saved project: browsed read-only, every file access on the I/O
thread, re-solved beside the stored results — and the file never touched."""

import hashlib
import threading

import numpy as np
import pytest
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QApplication, QFormLayout, QMessageBox

from app.review import BANNER, ReviewWindow
from app.widgets.tables import cell_texts
from app.workers import IOThread
from core.project import (
    DockingSettings,
    ProjectReview,
    SolveSettings,
    open_project,
    write_project_file,
)
from core.project.solve import solve_docking, solve_posture
from tests.core.project.fixtures import build_project

ARCSEC = np.pi / 648000.0


@pytest.fixture
def project_file(tmp_path):
    project = build_project(np.random.default_rng(5))
    path = tmp_path / "hall3.fieldcal"
    write_project_file(project.snapshot(), path)
    return path


@pytest.fixture
def io(qtbot):
    thread = IOThread()
    yield thread
    thread.shutdown(5000)


@pytest.fixture
def window(qtbot, io):
    w = ReviewWindow(io)
    qtbot.addWidget(w)
    w.resize(1366, 768)
    w.show()
    w.activateWindow()
    qtbot.waitUntil(lambda: QApplication.activeWindow() is w, timeout=5000)
    yield w
    w.close()


def opened(qtbot, w, path):
    with qtbot.waitSignal(w.opened, timeout=10000):
        w.open(path)
    return w.review


def digest(path) -> tuple[str, int]:
    return hashlib.sha256(path.read_bytes()).hexdigest(), path.stat().st_mtime_ns


def tree_texts(w) -> list[str]:
    return [node.text(0) for node in w._items()]


def test_a_project_opens_read_only_on_the_io_thread_and_lists_everything(
    window, qtbot, io, project_file, monkeypatch
):
    threads = []
    original = ProjectReview.open.__func__

    def recording(cls, path):
        threads.append(threading.get_ident())
        return original(cls, path)

    monkeypatch.setattr(ProjectReview, "open", classmethod(recording))
    before = digest(project_file)
    review = opened(qtbot, window, project_file)
    assert threads == [io.thread_ident]
    assert window.banner.text().startswith(BANNER)
    assert "hall3.fieldcal" in window.banner.text()
    assert "nothing here changes the file" in window.banner.text()
    texts = tree_texts(window)
    assert "Points (2)" in texts
    assert "✔ N1 — 2 posture(s)" in texts
    assert sum(t.startswith("posture ") for t in texts) == 4
    assert sum(t.startswith("nest ") for t in texts) == 4  # the probe calibration postures
    assert "morning — 6 points" in texts
    assert "hall" in texts
    assert f"Log ({len(review.summary.log)} entries)" in texts
    assert window.pages.currentWidget() is window.overview
    assert window.overview.title.text() == "Hall 3 — Kalibrierung"
    sites = [
        window.overview.site.itemAt(r, QFormLayout.ItemRole.FieldRole).widget().text()
        for r in range(2)
    ]
    assert sites == ["Werft Süd, Dock 2", "A. Surveyor"]
    assert "None — every record read cleanly." in window.overview.problems.toPlainText()
    assert not window.lock_label.isVisible()
    assert digest(project_file) == before


def first_posture(review):
    point = review.summary.points[0]
    return review.summary.postures_of(point.point_id)[0]


def test_a_posture_and_its_raw_events_are_read_on_demand_on_the_io_thread(
    window, qtbot, io, project_file, monkeypatch
):
    review = opened(qtbot, window, project_file)
    threads = []
    original = ProjectReview.events

    def recording(self, posture_id):
        threads.append(threading.get_ident())
        return original(self, posture_id)

    monkeypatch.setattr(ProjectReview, "events", recording)
    row = first_posture(review)
    window.select("posture", row.posture_id)
    assert "Reading the posture" in window.posture_page.loading.text()
    qtbot.waitUntil(lambda: window.posture_page.posture is not None, timeout=10000)
    assert threads == [io.thread_ident]
    page = window.posture_page
    stored = review.posture(row.posture_id)
    table = dict(cell_texts(page.result_table))
    assert table["Probe X, Y, Z (mm, tx frame)"] == ", ".join(
        f"{v:.3f}" for v in stored.resection.translation
    )
    assert table["Receivers used"] == "6 of 6"
    assert len(threads) == 1
    # Every receiver's sweeps are on the traces, one buffer per receiver.
    events = original(review, row.posture_id).events
    array = review.array(stored.array_id)
    for k, channel in enumerate(array.receiver_ids):
        assert page.traces.buffers[k].count == np.count_nonzero(events["receiver"] == channel)
    assert page.traces.names == list(array.array.names)
    assert f"{len(events):,} sweeps" in page.trace_note.text()
    # Asked again, the posture comes from memory, not the file.
    window.select("overview")
    window.select("posture", row.posture_id)
    assert page.posture is not None
    assert len(threads) == 1


def test_re_solving_a_posture_shows_old_beside_new_and_changes_nothing(window, qtbot, project_file):
    review = opened(qtbot, window, project_file)
    before = digest(project_file)
    row = first_posture(review)
    window.select("posture", row.posture_id)
    qtbot.waitUntil(lambda: window.posture_page.posture is not None, timeout=10000)
    page = window.posture_page
    page.tabs.setCurrentIndex(2)
    # With the stored settings the result is reproduced: every change is zero.
    qtbot.keyClick(window, Qt.Key.Key_F5)
    qtbot.waitUntil(lambda: page.compare.rowCount() > 0, timeout=10000)
    rows = {r[0]: r for r in cell_texts(page.compare)}
    assert rows["Probe X (mm)"][3] == "0.000"
    assert rows["Variance factor σ̂0²"][3] == "0.000"
    # A fixed σ of 2″ for every angle instead of the capture's standard errors.
    page.form.sigma_source.setCurrentIndex(1)
    page.form.sigma.set_value(2 * ARCSEC)
    page.compare.setRowCount(0)
    page.resolve_button.click()
    qtbot.waitUntil(lambda: page.compare.rowCount() > 0, timeout=10000)
    stored = review.posture(row.posture_id)
    settings = SolveSettings(
        sigma_source="fixed",
        sigma=2 * ARCSEC,
        averaging={
            **dict(stored.settings.averaging),
            "outlier_threshold": 4.0,
            "min_revolutions": 5,
            "period_source": "strobes",
        },
    )
    direct = solve_posture(
        review.events(row.posture_id),
        review.transmitter(stored.transmitter_id),
        review.array(stored.array_id),
        settings,
    )
    rows = {r[0]: r for r in cell_texts(page.compare)}
    assert rows["Angle weights"][1:] == ["capture σ", "σ 2.00″", "changed"]
    assert rows["Probe X (mm)"][1] == f"{stored.resection.translation[0]:.3f}".replace("-", "−")
    assert rows["Probe X (mm)"][2] == f"{direct.resection.translation[0]:.3f}".replace("-", "−")
    assert rows["Variance factor σ̂0²"][2] == f"{direct.resection.variance_factor:.3f}"
    assert "stored result is unchanged" in page.compare_note.text()
    # The stored result on the first tab is still the stored one, and the file is untouched.
    table = dict(cell_texts(page.result_table))
    assert table["Variance factor σ̂0²"] == f"{stored.resection.variance_factor:.3f}"
    assert digest(project_file) == before
    assert ProjectReview.open(project_file).posture(row.posture_id).settings == stored.settings


def test_a_bad_setting_is_refused_where_it_was_typed(window, qtbot, project_file):
    review = opened(qtbot, window, project_file)
    window.select("posture", first_posture(review).posture_id)
    qtbot.waitUntil(lambda: window.posture_page.posture is not None, timeout=10000)
    page = window.posture_page
    page.form.sigma.setText("-3")
    page.form.sigma.editingFinished.emit()
    page.resolve_button.click()
    assert "fixed σ must be a positive angle" in page.form.message.text()
    assert not window.task.busy


def test_re_solving_a_docking_with_fixed_scale(window, qtbot, project_file):
    review = opened(qtbot, window, project_file)
    record = review.summary.dockings[0]
    window.select("docking", record.id)
    page = window.docking_page
    assert window.pages.currentWidget() is page
    params = {r[0]: r for r in cell_texts(page.parameters)}
    stored = record.estimate.parameters()
    assert params["tX (m)"][1] == f"{stored.values[0] / 1000:.4f}"
    assert params["dS (ppm)"][1] == f"{stored.values[6]:.2f}"
    points = cell_texts(page.points)
    assert [p[1] for p in points].count("check") == 1
    assert len(page.plan.plot.listDataItems()) > 0
    page.tabs.setCurrentIndex(1)
    page.scale.setCurrentIndex(1)  # rigid: scale held at 1
    page.resolve_button.click()
    qtbot.waitUntil(lambda: page.compare.rowCount() > 0, timeout=10000)
    settings = DockingSettings(
        False, {**dict(record.settings.options), "robust": False, "alpha": 0.001}
    )
    direct = solve_docking(
        record, review.record("control_points", record.control_points_id).points, settings
    )
    rows = {r[0]: r for r in cell_texts(page.compare)}
    assert rows["Settings"][2].startswith("scale False")
    assert rows["dS (ppm)"][2].startswith("0.00")
    assert rows["tX (m)"][2].startswith(f"{direct.parameters().values[0] / 1000:.4f}")
    assert rows["dS (ppm)"][3] == f"{-stored.values[6]:+.2f} ppm".replace("-", "−")


def test_a_network_is_shown_and_re_solved(window, qtbot, project_file):
    review = opened(qtbot, window, project_file)
    record = review.summary.networks[0]
    window.select("network", record.id)
    page = window.network_page
    assert page.view.calibration is record.calibration
    assert page.view.numbers["redundancy"].text() == str(record.calibration.redundancy)
    page.tabs.setCurrentIndex(1)
    page.algorithm.setCurrentIndex(1)  # 001's plane residuals
    page.resolve_button.click()
    qtbot.waitUntil(lambda: page.compare.rowCount() > 0, timeout=30000)
    rows = {r[0]: r for r in cell_texts(page.compare)}
    assert "'form': 'paper'" in rows["Settings"][2]
    assert rows["T1 position (mm)"][1] == "0.00, 0.00, 0.00"  # 001's gauge


def test_the_point_page_shows_table_4(window, qtbot, project_file):
    review = opened(qtbot, window, project_file)
    point = review.summary.points[1]
    window.select("point", point.point_id)
    page = window.point_page
    qtbot.waitUntil(lambda: page.title.text() == f"Point {point.name}", timeout=10000)
    est = review.point(point.point_id).estimate
    rows = cell_texts(page.table)
    assert [r[0] for r in rows] == ["posture 1", "posture 2", "Average", "Combined"]
    assert rows[-1][1] == f"{est.point[0]:.2f}"
    assert page.estimate.text().startswith(f"X {est.point[0]:.2f} ± {est.std[0]:.2f}")


def test_the_log_can_be_filtered(window, qtbot, project_file):
    review = opened(qtbot, window, project_file)
    window.select("log")
    page = window.log_page
    assert page.table.rowCount() == len(review.summary.log)
    qtbot.keyClicks(page.filter, "docking")
    rows = cell_texts(page.table)
    assert 0 < len(rows) < len(review.summary.log)
    assert all("docking" in " ".join(r).lower() for r in rows)


def test_garbage_is_refused_with_a_message_not_a_traceback(window, qtbot, tmp_path):
    path = tmp_path / "broken.fieldcal"
    path.write_bytes(b"\x89HDF\r\n" + bytes(range(256)) * 20)
    with qtbot.waitSignal(window.failed, timeout=10000) as signal:
        window.open(path)
    error = signal.args[0]
    assert "broken.fieldcal" in str(error)
    (box,) = [b for b in window.findChildren(QMessageBox) if b.isVisible()]
    assert "Traceback" not in box.text() + box.informativeText()
    assert box.text() == error.message
    assert "could not be opened" in window.banner.text()
    assert window.review is None


def test_a_save_elsewhere_is_noticed_and_read_again(window, qtbot, project_file):
    review = opened(qtbot, window, project_file)
    row = first_posture(review)
    # Somebody saves a newer version while the review is open.
    document = open_project(project_file)
    document.project.set_metadata(notes="changed on site")
    document.save()
    document.close()
    window.select("posture", row.posture_id)
    qtbot.waitUntil(
        lambda: any(b.isVisible() for b in window.findChildren(QMessageBox)), timeout=10000
    )
    (box,) = [b for b in window.findChildren(QMessageBox) if b.isVisible()]
    assert "was changed since this review was opened" in box.text()
    box.close()
    window.activateWindow()
    qtbot.waitUntil(lambda: QApplication.activeWindow() is window, timeout=5000)
    with qtbot.waitSignal(window.opened, timeout=10000):
        qtbot.keyClick(window, Qt.Key.Key_F9)
    assert window.review.summary.metadata.notes == "changed on site"


def test_a_project_open_for_editing_elsewhere_is_reported(window, qtbot, project_file):
    document = open_project(project_file)  # holds the lock
    try:
        opened(qtbot, window, project_file)
        assert window.lock_label.isVisible()
        assert "Open for editing by" in window.lock_label.text()
    finally:
        document.close()


def test_screenshots(window, qtbot, project_file, screenshot):
    review = opened(qtbot, window, project_file)
    screenshot(window, "review-overview")
    assert "nothing here changes the file" in window.banner.text()
    assert window.banner.isVisible()
    row = first_posture(review)
    window.select("posture", row.posture_id)
    qtbot.waitUntil(lambda: window.posture_page.posture is not None, timeout=10000)
    window.posture_page.tabs.setCurrentIndex(1)
    screenshot(window, "review-posture-traces")
    page = window.posture_page
    page.tabs.setCurrentIndex(2)
    page.form.sigma_source.setCurrentIndex(1)
    page.resolve_button.click()
    qtbot.waitUntil(lambda: page.compare.rowCount() > 0, timeout=10000)
    screenshot(window, "review-posture-resolve")
    window.select("docking", review.summary.dockings[0].id)
    screenshot(window, "review-docking")
    # The rotations in the project's angle unit, with that unit in their names.
    unit = {"deg": "°", "gon": "gon", "arcsec": "″"}[review.summary.metadata.angle_unit]
    table = window.docking_page.parameters
    names = [table.item(r, 0).text() for r in range(table.rowCount())]
    assert any(n.endswith(f"({unit})") for n in names), names
    assert table.isVisible()
