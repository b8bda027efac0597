"""The network calibration tool, clicked through as a crew would: real core calls on the
built-in simulator and seeded scenes, checking what is shown and what is stored."""

import dataclasses

import numpy as np
import pytest
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QApplication, QMessageBox

from app.device import DeviceController
from app.tools.network_tool import NetworkCalibrationWindow, NetworkToolResult
from app.widgets.tables import cell_texts
from core.network import calibrate_network
from core.network.model import INTERNAL_NAMES
from core.scenes import seed001 as sc

ARCSEC = np.pi / 648000.0


@pytest.fixture
def window(qtbot):
    stored = []
    w = NetworkCalibrationWindow(None, stored.append)
    w.stored = stored
    qtbot.addWidget(w)
    w.resize(1366, 768)
    w.show()
    activate(qtbot, w)
    yield w
    w.close()


def activate(qtbot, w):
    """Keyboard shortcuts go to the active window."""
    w.activateWindow()
    qtbot.waitUntil(lambda: QApplication.activeWindow() is w, timeout=5000)


def checked(qtbot, w, state=("good",)):
    """Wait for the determinacy check of the current inputs."""
    qtbot.waitUntil(lambda: w.verdict.property("status") in ("good", "warn", "bad"), timeout=10000)
    qtbot.waitUntil(
        lambda: w.determinacy is not None or w.verdict.property("status") == "bad",
        timeout=10000,
    )
    assert w.verdict.property("status") in state, w.verdict.text()


def solved(qtbot, w, timeout=30000):
    qtbot.waitUntil(lambda: w.calibration is not None and not w.task.busy, timeout=timeout)
    return w.calibration


def test_table_i_scene_is_checked_solved_and_every_parameter_shown(window, qtbot):
    w = window
    assert w.store_button.isEnabled() is False
    w.t1_seed.setValue(3)
    qtbot.mouseClick(w.t1_button, Qt.MouseButton.LeftButton)
    assert "Table I" in w.data_label.text()
    checked(qtbot, w)
    assert "39 equations for 24 unknowns" in w.verdict.text()
    assert "001 eq 25 as printed: 39 for 38" in w.counts.text()
    assert w.solve_button.isEnabled()
    qtbot.keyClick(w, Qt.Key.Key_Return, Qt.KeyboardModifier.ControlModifier)
    cal = solved(qtbot, w)
    assert w.tabs.currentWidget() is w.result_view

    # The same problem solved directly gives the numbers the window shows.
    direct = calibrate_network(w.solved_problem)
    np.testing.assert_allclose(cal.receivers, direct.receivers, rtol=0, atol=1e-9)
    view = w.result_view
    assert view.numbers["variance"].text() == f"{direct.variance_factor:.3g}"
    assert view.numbers["redundancy"].text() == "15"
    rows = {r[0]: r for r in cell_texts(view.parameters)}
    t2_x = rows["T2 X"]
    assert t2_x[1] == f"{direct.stations[1].translation[0]:.3f} mm"
    k = direct.parameter_names.index("T2.x")
    assert t2_x[2] == f"{direct.std[k]:.3f} mm"
    assert t2_x[3] == "estimated"
    assert rows["T1 X"][3] == "fixed by the gauge"  # 001's gauge: T1 at the origin
    assert rows["T2 Y"][3] == "fixed by the gauge"  # ... and X towards T2
    assert rows["T1 φ1 (fan 1 inclination)"][1] == "45.00000°"
    assert rows["T1 φ1 (fan 1 inclination)"][3] == "as entered"
    assert len(cell_texts(view.distance_table)) == 15
    check = cell_texts(view.check_table)
    assert [r[0] for r in check] == [f"R{m}" for m in range(1, 7)]
    np.testing.assert_allclose(
        float(check[0][5]), np.linalg.norm(direct.check.differences[0]), atol=6e-4
    )
    assert "No suspect observation" in view.headline.text()
    assert "Iterations" in view.notes.toPlainText()


def test_determinacy_says_what_to_add_and_blocks_solving(window, qtbot):
    w = window
    w.t1_random.setValue(0.0)  # Table I's own experiment: 15″ + 0 × randn
    w.t1_distribution.setCurrentIndex(1)
    w.load_table_i()
    checked(qtbot, w)
    # No scale: nothing fixes it, and the panel says what to add.
    w.constraints.distances.use.setChecked(False)
    checked(qtbot, w, ("bad",))
    assert "Not determined" in w.verdict.text()
    assert "No known distance fixes the scale" in w.verdict.text()
    assert "Add at least one known distance" in w.advice.text()
    assert not w.solve_button.isEnabled()
    # The coordinate scheme instead: R1–R5 known.
    w.constraints.points.use.setChecked(True)
    checked(qtbot, w)
    assert "24 equations for 15 unknowns" in w.verdict.text()
    # All internal parameters of both transmitters from this small frame: determined only in
    # theory; solving needs the crew's explicit consent.
    w.constraints.distances.use.setChecked(True)
    w.constraints.points.use.setChecked(False)
    w.transmitters.all_button.click()
    assert w.transmitters.internal_selection() == (INTERNAL_NAMES, INTERNAL_NAMES)
    checked(qtbot, w, ("warn",))
    assert "only in theory" in w.verdict.text()
    assert not w.solve_button.isEnabled()
    w.allow_weak.setChecked(True)
    assert w.solve_button.isEnabled()
    w.solve_button.click()
    cal = solved(qtbot, w)
    assert "T1.phi1" in cal.parameter_names
    rows = {r[0]: r for r in cell_texts(w.result_view.parameters)}
    assert rows["T1 φ1 (fan 1 inclination)"][3] == "estimated"
    assert rows["T1 φ1 (fan 1 inclination)"][2].endswith("″")


def test_bad_rows_are_shown_where_they_were_typed(window, qtbot):
    w = window
    w.load_table_i()
    checked(qtbot, w)
    table = w.constraints.distances
    table.table.item(0, 2).setText("abc")
    table.table.item(1, 1).setText("R9")
    assert "row 1" in table.message.text()
    assert "not a length" in table.message.text()
    assert "no receiver is called “R9”" in table.message.text()
    assert table.table.item(0, 0).toolTip()
    assert "13 of 15 row(s) usable" in table.summary.text()
    checked(qtbot, w, ("bad",))
    assert "Some rows of scale and datum cannot be used" in w.verdict.text()
    assert "Scale and datum tab" in w.advice.text()
    assert not w.solve_button.isEnabled()
    # Removing the bad rows (and undoing it) keeps everything else.
    table.table.selectRow(0)
    table.remove_button.click()
    table.table.selectRow(0)
    table.remove_button.click()
    checked(qtbot, w)
    assert table.table.rowCount() == 13
    assert table.undo_remove()  # the last removal comes back where it was, still flagged
    assert table.table.rowCount() == 14
    assert table.table.item(0, 1).text() == "R9"
    assert "row 1: no receiver is called “R9”" in table.message.text()


def test_distances_imported_from_a_file_with_bad_lines(window, qtbot, tmp_path):
    w = window
    w.load_table_i()
    path = tmp_path / "frame.csv"
    lines = ["# certified frame, units: m", "from;to;distance;sigma"]
    lines += [f"R{i};R{j};{d / 1000:.5f};0,00002" for (i, j), d in sc.TABLE_I_DISTANCES.items()]
    lines += ["R1;R7;0,3", "R2;R3;xyz"]
    path.write_text("\n".join(lines).replace(".", ","), encoding="utf-8")
    assert w.constraints.distances.import_file(str(path))
    table = w.constraints.distances
    assert table.table.rowCount() == 15
    assert table.table.item(0, 2).text() == "400"
    assert table.table.item(0, 3).text() == "0.02"
    assert "15 distance(s) imported from frame.csv" in table.summary.text()
    assert "2 line(s) not imported" in table.summary.text()
    assert "line 18" in table.summary.text()
    assert "R7" in table.summary.text()
    checked(qtbot, w)
    # Garbage is refused with the reason; the table keeps what it had.
    garbage = tmp_path / "garbage.bin"
    garbage.write_bytes(bytes(range(256)) * 4)
    assert not table.import_file(str(garbage))
    assert "not a text file" in table.message.text()
    assert table.table.rowCount() == 15


def test_a_gross_error_is_named_as_the_suspect(window, qtbot):
    w = window
    w.hall_transmitters.setValue(4)
    w.hall_bars.setValue(12)
    w.load_hall()
    obs = w.observations
    angles = obs.angles.copy()
    seen = np.argwhere(np.isfinite(angles[2, :, 0]))
    m = int(seen[3, 0])
    angles[2, m, 0] += 60 * ARCSEC  # a reflection on T3's fan 1 at one receiver
    w.set_observations(dataclasses.replace(obs, angles=angles))
    checked(qtbot, w)
    w.solve()
    cal = solved(qtbot, w)
    assert cal.suspect == (2, m, 0)
    headline = w.result_view.headline.text()
    assert w.result_view.headline.property("status") == "warn"
    assert f"Suspect observation: T3 → {obs.receiver_names[m]}, fan 1" in headline
    assert w.result_view.residual_station.currentText() == "T3"
    flagged = [r for r in cell_texts(w.result_view.residual_table) if r[0].startswith("⚠")]
    assert flagged
    assert flagged[0][0] == f"⚠ {obs.receiver_names[m]}"


def test_a_solve_that_does_not_converge_says_what_to_do(window, qtbot):
    w = window
    w.t1_seed.setValue(3)
    w.load_table_i()
    w.transmitters.all_button.click()
    w.allow_weak.setChecked(True)
    w.max_evaluations.setValue(30)
    checked(qtbot, w, ("warn",))
    w.solve()
    qtbot.waitUntil(lambda: not w.task.busy, timeout=30000)
    assert w.calibration is None
    assert w.task.status.property("status") == "bad"
    (box,) = [b for b in w.findChildren(QMessageBox) if b.isVisible()]
    assert "did not converge" in box.text()
    assert "allow more evaluations" in box.informativeText()
    assert "Traceback" not in box.text() + box.informativeText()
    box.close()
    w.max_evaluations.setValue(20000)
    w.solve()
    assert solved(qtbot, w, 60000).evaluations > 30


def test_pso_reports_progress_and_cancel_stops_it(window, qtbot):
    w = window
    w.load_table_i()
    checked(qtbot, w)
    w.algorithm.setCurrentIndex(2)
    assert w.seed.isVisibleTo(w)
    w.solve()
    assert w.task.busy
    assert w.task.bar.isVisible()
    qtbot.waitUntil(lambda: w.task.bar.value() > 60, timeout=20000)  # past the checks
    assert "PSO generation" in w.task.status.text()
    qtbot.keyClick(w, Qt.Key.Key_Escape)
    assert not w.task.busy
    assert "cancelled" in w.task.status.text()
    assert w.calibration is None
    qtbot.wait(300)
    assert w.calibration is None  # nothing arrives late
    # Run to the end: the PSO result with 001's residuals.
    w.solve()
    cal = solved(qtbot, w, 60000)
    assert cal.algorithm == "pso"
    assert "particle swarm" in w.result_view.headline.text()
    assert "lower bound" in w.result_view.notes.toPlainText()


def test_store_hands_problem_options_and_result_to_the_project(window, qtbot):
    w = window
    w.load_table_i()
    checked(qtbot, w)
    w.solve()
    cal = solved(qtbot, w)
    assert w.store_button.isEnabled()
    w.store_button.click()
    (result,) = w.stored
    assert isinstance(result, NetworkToolResult)
    assert result.calibration is cal
    assert result.problem is w.solved_problem
    assert result.options == {
        "algorithm": "lm",
        "form": "angle",
        "allow_weak": False,
        "max_evaluations": 200,
    }
    again = calibrate_network(result.problem, **result.options)
    np.testing.assert_allclose(again.receivers, cal.receivers, atol=1e-9)
    assert "Stored in the project" in w.stored_label.text()


def test_refused_store_is_shown_and_nothing_claimed(qtbot):
    from core.errors import FieldCalError

    def refuse(result):
        raise FieldCalError("The project is open read-only.", "Open it for editing.")

    w = NetworkCalibrationWindow(None, refuse)
    qtbot.addWidget(w)
    w.load_table_i()
    checked(qtbot, w)
    w.solve()
    solved(qtbot, w)
    w.store()
    assert "Not stored: The project is open read-only." in w.stored_label.text()
    assert w.stored_label.property("status") == "bad"
    w.close()


def test_transmitters_without_parameters_block_until_entered(window, qtbot):
    w = window
    w.load_table_i()
    obs = w.observations
    w.set_observations(dataclasses.replace(obs, nominal=(obs.nominal[0], None)))
    checked(qtbot, w, ("bad",))
    assert "internal parameters of T2 are not entered" in w.verdict.text()
    assert "T2" in w.transmitters.message.text()
    w.transmitters.table.setCurrentCell(0, 0)
    w.transmitters.copy_button.click()
    checked(qtbot, w)
    assert w.transmitters.missing() == []


@pytest.mark.slow
def test_live_capture_from_the_simulator_calibrates_three_transmitters(qtbot, screenshot):
    device = DeviceController()
    device.start_simulator(transmitters=3, receivers=8)
    stored = []
    w = NetworkCalibrationWindow(device, stored.append)
    qtbot.addWidget(w)
    try:
        w.resize(1366, 768)
        w.show()
        activate(qtbot, w)
        qtbot.waitUntil(lambda: w.capture_button.isEnabled(), timeout=10000)
        assert w.frame_editor.array is not None  # the simulator's frame
        assert w.frame_editor.receiver_ids == tuple(range(8))
        w.tabs.setCurrentIndex(1)
        qtbot.keyClick(w, Qt.Key.Key_F6)
        qtbot.waitUntil(lambda: w.capture_table.rowCount() == 3, timeout=10000)
        qtbot.waitUntil(lambda: w.observations is not None, timeout=20000)
        obs = w.observations
        assert obs.source == "live"
        assert obs.transmitter_names == ("T0", "T1", "T2")
        assert obs.angles.shape == (3, 8, 2)
        assert np.isfinite(obs.angles).all()
        assert obs.capture is not None
        assert len(obs.capture.events) > 3 * 8 * 80
        assert [r[1] for r in cell_texts(w.angles_table)] == ["3 of 3"] * 8
        # Transmitter parameters: the simulator's own model; scale from the frame geometry.
        assert w.transmitters.missing() == []
        w.tabs.setCurrentIndex(2)
        w.constraints.distances.frame_button.click()
        assert w.constraints.distances.table.rowCount() == 28
        checked(qtbot, w)
        w.solve()
        cal = solved(qtbot, w)
        # The simulated jitter is 10 ns: the frame is positioned again to well under 0.1 mm.
        assert cal.check.rms < 0.05
        assert 0.1 < cal.variance_factor < 3.0
        screenshot(w, "network-tool-result")
        w.store()
        (result,) = stored
        assert result.capture is obs.capture
        assert result.problem.receiver_names == tuple(f"P{k}" for k in range(8))
        w.tabs.setCurrentIndex(1)
        screenshot(w, "network-tool-live-capture")
        # Capturing the same frame again keeps the distances the crew entered.
        w.capture()
        qtbot.waitUntil(lambda: w.observations is not obs, timeout=20000)
        assert w.constraints.distances.table.rowCount() == 28
        checked(qtbot, w)
    finally:
        w.close()
        device.shutdown()


def test_without_a_connection_live_capture_says_why(window, qtbot):
    w = window
    w.source_buttons.button(0).setChecked(True)
    assert not w.capture_button.isEnabled()
    assert "opened without a receiver connection" in w.live_message.text()
    w.capture()  # F6 anyway: refused with a message, nothing started
    assert not w.frame_capture.active


def test_screenshots(window, qtbot, screenshot):
    w = window
    w.load_table_i()
    checked(qtbot, w)
    w.tabs.setCurrentIndex(2)
    screenshot(w, "network-tool-scale-and-datum")
    w.tabs.setCurrentIndex(0)
    screenshot(w, "network-tool-transmitters")
    w.solve()
    solved(qtbot, w)
    w.result_view.tabs.setCurrentIndex(1)
    screenshot(w, "network-tool-residuals")
    assert w.result_view.tabs.currentWidget().isVisible()
    assert w.result_view.tabs.tabText(1)  # the residuals' tab, named on screen


def test_the_stored_result_goes_into_a_project_file_and_re_solves_the_same(window, qtbot, tmp_path):
    from core.project import NetworkSettings, Project, ProjectReview, write_project_file

    w = window
    w.load_table_i()
    checked(qtbot, w)
    w.solve()
    solved(qtbot, w)
    w.store()
    (result,) = w.stored
    project = Project.new()
    record = project.add_network(
        result.problem,
        settings=NetworkSettings(result.options),
        calibration=result.calibration,
        label=result.label,
    )
    path = tmp_path / "network.fieldcal"
    write_project_file(project.snapshot(), path)
    review = ProjectReview.open(path)
    (stored,) = review.summary.networks
    assert stored.label == result.label
    np.testing.assert_array_equal(stored.problem.angles, result.problem.angles)
    again = review.resolve_network(record.id)
    np.testing.assert_allclose(again.receivers, result.calibration.receivers, atol=1e-9)
    np.testing.assert_allclose(again.covariance, result.calibration.covariance, rtol=1e-6)
