"""The whole guided workflow, driven as a crew would drive it, with the built-in simulator.

New project → instruments → connect → probe calibration (4 postures) → four points with three
postures each → import control points → dock → export → save → reopen read-only. What the
user sees is asserted at every step, and what lands in the file at the end.
"""

import pathlib

import numpy as np
import pytest
from PySide6.QtCore import Qt

from core.docking.control_points import read_control_points
from core.project import ProjectReview
from core.scenes.seed000 import demo_points_truth, seed000_site_points
from tests.app.main_window_fixtures import main_window, wait_idle  # noqa: F401 (a fixture)

RESOURCES = pathlib.Path(__file__).resolve().parents[2] / "resources"
CAPTURE_S = 1.0
POINTS = ("1", "5", "7", "10")  # Table 6 points: three dock, one checks


@pytest.fixture
def window(main_window):  # noqa: F811 (the imported fixture, under the name the steps use)
    return main_window


def capture(qtbot, window, panel, while_capturing=None):
    panel.duration.setValue(CAPTURE_S)
    qtbot.waitUntil(lambda: panel.capture_button.isEnabled(), timeout=5000)
    qtbot.mouseClick(panel.capture_button, Qt.MouseButton.LeftButton)
    if while_capturing is not None:
        qtbot.waitUntil(lambda: panel.progress.value() > 300, timeout=10000)
        assert "to go" in panel.progress.format()  # the countdown
        while_capturing()
    qtbot.waitUntil(lambda: not panel.cancel_button.isEnabled(), timeout=20000)
    wait_idle(qtbot, window)


@pytest.mark.slow
def test_the_whole_workflow_with_the_simulator(window, qtbot, tmp_path, screenshot):
    session = window.session
    # 1. Project.
    window.go_to(0)
    qtbot.mouseClick(window.project_page.new_button, Qt.MouseButton.LeftButton)
    page = window.project_page
    page.fields["project_name"].setText("Hall 4 docking")
    page.fields["site"].setText("Shipyard, hall 4")
    page.fields["operator"].setText("A. Surveyor")
    page.fields["operator"].editingFinished.emit()
    wait_idle(qtbot, window)
    assert session.state.metadata.project_name == "Hall 4 docking"
    assert window.navigator.states[0].state == "done"
    screenshot(window, "01-project")

    # 2. Instruments, from the factory file and the array file.
    window.go_to(1)
    editors = window.instruments_page
    assert editors.transmitter_editor.import_file(
        str(RESOURCES / "instruments" / "seed000_transmitter.fctx.json")
    )
    # The array file with its calibration σ: the simulated array is off by that much.
    assert editors.array_editor.import_file(str(RESOURCES / "instruments" / "seed000_array.json"))
    wait_idle(qtbot, window)
    assert session.array.array.position_sigma == pytest.approx(0.1)
    assert session.transmitter.source == "factory file"
    assert session.array.receiver_ids == (0, 1, 2, 3, 4, 5)
    assert window.navigator.states[1].state == "done"
    screenshot(window, "02-instruments")

    # 3. Receivers: the built-in simulator.
    window.go_to(2)
    qtbot.mouseClick(window.connection_page.simulator_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: window.connection_page.visible_receivers() == 6, timeout=15000)
    qtbot.waitUntil(window.simulator_dock.isVisible, timeout=5000)
    assert "Connected" in window.connection_page.banner.text()
    qtbot.wait(1500)  # let the live traces fill
    assert window.navigator.states[2].state == "done"
    screenshot(window, "03-receivers")

    # 4. Probe calibration: four postures in the nest.
    window.go_to(3)
    probe = window.probe_page
    assert window.navigator.states[3].state == "todo"
    for k in range(4):
        window.simulator_panel.choose(0, k)
        during = (lambda: screenshot(window, "04-probe-capturing")) if k == 2 else None
        capture(qtbot, window, probe.panel, while_capturing=during)
        assert not window.errors, window.errors
        assert len(session.array.calibration_postures) == k + 1, probe.panel.outcome.text()
    qtbot.waitUntil(lambda: session.calibration_draft is not None, timeout=10000)
    probe.refresh()
    assert probe.accept_button.isEnabled()
    assert (
        "agree" in probe.verdict.text()
        or "PASS" in probe.verdict.text()
        or "Good" in probe.verdict.text()
    )
    # The tip comes out at the array origin (the simulated array is the calibrated one).
    np.testing.assert_allclose(session.calibration_draft.offset, 0.0, atol=3.0)
    assert probe.views.currentWidget() is probe.residuals  # the last capture's residuals
    probe.views.setCurrentWidget(probe.table)  # the crew looks at the postures' verdicts
    screenshot(window, "05-probe-solved")
    qtbot.mouseClick(probe.accept_button, Qt.MouseButton.LeftButton)
    wait_idle(qtbot, window)
    assert not window.errors, window.errors
    assert session.probe_calibration is not None
    assert session.array.source == "calibrated"
    assert window.navigator.states[3].state == "done"

    # 5. Points: four of 000 Table 6's points, two postures each.
    window.go_to(4)
    points_page = window.points_page
    ids, _, _ = seed000_site_points()
    tx_points = demo_points_truth()  # where the simulator puts the probe
    for name in POINTS:
        points_page.name.setText(name)
        qtbot.mouseClick(points_page.add_button, Qt.MouseButton.LeftButton)
        wait_idle(qtbot, window)
        index = ids.index(name) + 1  # the simulator panel's targets: nest, then the points
        for k in (0, 1, 2):
            window.simulator_panel.choose(index, k)
            capture(qtbot, window, points_page.panel)
        wait_idle(qtbot, window)
        point = next(p for p in session.state.points.values() if p.name == name)
        assert len(point.postures) == 3
        truth = tx_points[ids.index(name)]
        # The measured point is where it is, within its uncertainty — which includes the
        # probe tip's (a calibration error moves every point measured with the array).
        error = point.estimate.point - truth
        assert error @ np.linalg.solve(point.estimate.covariance, error) < 25.0
        assert np.linalg.norm(error) < 10.0  # mm, at 9.7 m: a real day's, 000 Table 4
    points_page.refresh()
    assert "X" in points_page.estimate.text()
    assert points_page.table.rowCount() == 3 + 2  # three postures, Average, Combined
    assert window.navigator.states[4].state == "done"
    screenshot(window, "06-points")

    # 6. Docking to the total station's coordinates (000 Table 6, from its CSV).
    window.go_to(5)
    session.import_control_points(str(RESOURCES / "demo" / "control_points_000_table6.csv"))
    wait_idle(qtbot, window)
    dock = window.docking_page
    dock.refresh()
    assert set(dock.role_boxes) == set(POINTS)
    # The file's coordinates are previewed beside each point (000 Table 6, point 1's N).
    rows = {dock.match_table.item(r, 0).text(): r for r in range(dock.match_table.rowCount())}
    assert dock.match_table.item(rows["1"], 2).text().startswith("103.5")
    dock.role_boxes["10"].setCurrentText("check")
    screenshot(window, "07-docking-points")
    qtbot.mouseClick(dock.compute_button, Qt.MouseButton.LeftButton)
    wait_idle(qtbot, window)
    qtbot.waitUntil(lambda: dock.residual_table.rowCount() == 4, timeout=10000)
    docking = session.state.dockings[dock.current_docking_id]
    estimate = docking.estimate
    assert abs(estimate.angles("position_vector")[2] - 0.889006) < 0.01  # Table 5's 51° about Z
    assert estimate.check.ids == ("10",)
    # The file states no σ: the total station's 1 mm entered on the page is what docked,
    # and it is stored with the docking (a re-solve uses it too).
    assert dock.control_sigma_mm.isEnabled()
    assert docking.settings.options["target_covariance"] == pytest.approx(1.0)
    screenshot(window, "07-docking")
    # The demo's day is realistic: with 2 degrees of freedom its docking may fail its own
    # test (p < α by chance in α of the runs). Then accepting waits for a reason on the page.
    if dock.acceptance_reason.isVisible():
        assert not dock.accept_button.isEnabled()
        dock.acceptance_reason.setText("demo: within the total station's own error")
        assert dock.accept_button.isEnabled()
    qtbot.mouseClick(dock.accept_button, Qt.MouseButton.LeftButton)
    wait_idle(qtbot, window)
    assert session.accepted_docking is not None
    assert window.navigator.states[5].state == "done"

    # 7. Report: saved first (the report names the file by its SHA-256), previewed, and
    # exported as PDF and CSV off the GUI thread.
    window.go_to(6)
    report = window.report_page
    report.open_written_pdf = False
    report.refresh()
    assert report.table.rowCount() == 4
    path = tmp_path / "hall4.fieldcal"
    session.save(path)
    wait_idle(qtbot, window)
    qtbot.mouseClick(report.make_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: report.report is not None, timeout=20000)
    assert report.report.accepted
    assert "Final site coordinates" in report.preview.toPlainText()
    assert "1 mm per axis (entered at docking)" in report.preview.toPlainText()
    assert all(b.isEnabled() for b in report.export_buttons.values())
    exported = tmp_path / "site.csv"
    report.export("csv", str(exported))
    wait_idle(qtbot, window)
    assert read_control_points(exported).ids == tuple(
        report.report.site_points[k].name for k in range(4)
    )
    assert {p.name for p in report.report.site_points} == set(POINTS)
    report.export("pdf", str(tmp_path / "hall4.pdf"))
    wait_idle(qtbot, window)
    assert (tmp_path / "hall4.pdf").read_bytes().startswith(b"%PDF")
    assert report.last_export == str(tmp_path / "hall4.pdf")
    screenshot(window, "08-report")

    # Save again (the exports are logged), then reopen the file for review.
    session.save()
    wait_idle(qtbot, window)
    assert path.exists()
    assert not session.project.dirty
    review = ProjectReview.open(path)
    summary = review.summary
    assert not summary.problems
    assert summary.metadata.project_name == "Hall 4 docking"
    assert [p.name for p in summary.points] == list(POINTS)
    assert all(p.posture_count == 3 and p.has_estimate for p in summary.points)
    assert len(summary.postures) == 4 + 3 * len(POINTS)  # the nest's four, then the points'
    assert summary.arrays[0].probe_calibration is not None
    assert summary.arrays[0].source == "calibrated"
    assert len(summary.dockings) == 1
    assert summary.control_points
    assert {"calibrate probe", "export report"} <= {e.action for e in summary.log}
    # Re-solving a stored posture from its raw events gives the stored result.
    first = summary.postures_of(summary.points[0].point_id)[0]
    stored = session.state.points[summary.points[0].point_id].postures[0]
    again = review.resolve_posture(first.posture_id)
    np.testing.assert_allclose(again.resection.translation, stored.resection.translation, atol=1e-6)
    # And so does everything else the crew captured and solved in the GUI: every posture,
    # point, probe calibration and docking re-solves to its stored numbers (issue 17).
    assert review.check_reproducible() == ()
