"""What the screen says is true now (issue 18): the link's state on every view, a refused
open that keeps the project, results of a replaced instrument marked outdated and re-solved,
the capture key from anywhere on a capture page, the guide and the version."""

import pathlib

import numpy as np
import pytest
from PySide6.QtCore import Qt

from app.main_window import about_text
from core.instruments.files import TransmitterFile
from core.project import model, records
from tests.app.main_window_fixtures import main_window, wait_idle  # noqa: F401 (a fixture)

RESOURCES = pathlib.Path(__file__).resolve().parents[2] / "resources"


@pytest.fixture
def window(main_window):  # noqa: F811
    return main_window


def set_up(qtbot, window, *, simulator=True):
    """A new project with the seed-000 instruments and, optionally, the simulator."""
    window.new_project()
    editors = window.instruments_page
    assert editors.transmitter_editor.import_file(
        str(RESOURCES / "instruments" / "seed000_transmitter.fctx.json")
    )
    assert editors.array_editor.import_file(str(RESOURCES / "instruments" / "seed000_array.json"))
    wait_idle(qtbot, window)
    if simulator:
        start_simulator(qtbot, window)


def start_simulator(qtbot, window):
    window.go_to(2)
    qtbot.mouseClick(window.connection_page.simulator_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: window.connection_page.visible_receivers() == 6, timeout=15000)
    wait_idle(qtbot, window)


def test_disconnect_mid_capture_stops_it_says_why_and_every_view_follows(window, qtbot):
    set_up(qtbot, window)
    session, page = window.session, window.probe_page
    window.go_to(3)
    page.panel.duration.setValue(20.0)
    qtbot.waitUntil(page.panel.capture_button.isEnabled, timeout=5000)
    qtbot.mouseClick(page.panel.capture_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: window.capture.capture is not None, timeout=5000)
    qtbot.waitUntil(lambda: window.capture.capture.count > 0, timeout=10000)
    # The capture shows on every page's status bar, with its Cancel.
    window.go_to(1)
    qtbot.waitUntil(lambda: "to go" in window.capture_status.text(), timeout=5000)
    assert window.capture_status.isVisible()
    assert window.capture_cancel.isVisible()
    window.go_to(2)

    qtbot.mouseClick(window.connection_page.disconnect_button, Qt.MouseButton.LeftButton)
    # At once, not after a timeout: the capture stopped and says why.
    assert window.capture.capture is None
    assert not page.panel.cancel_button.isEnabled()
    assert "Disconnect was pressed" in page.panel.outcome.text()
    assert "transmitter is running" not in page.panel.outcome.text()
    # Every view says disconnected.
    qtbot.wait(100)
    assert "not connected" in window.connection_status.text().lower()
    assert "Not connected" in window.connection_page.banner.text()
    table = window.connection_page.table
    assert all(table.item(r, 2).text() == "✖ no" for r in range(table.rowCount()))
    assert all(table.item(r, 3).text() == "—" for r in range(table.rowCount()))
    assert "events/s" not in window.connection_page.stats.text()
    assert window.navigator.states[2].state == "todo"
    assert "connect" in window.navigator.states[2].detail
    assert not window.capture_status.isVisible()
    assert not window.simulator_dock.isVisible()
    assert window.connection_page.simulator_button.text() == "Start simulator"
    # What was captured is kept aside, not made into a posture unless the crew says so.
    assert window.capture.interrupted is not None
    assert session.array.calibration_postures == ()
    assert not page.panel.keep_button.isHidden()  # (the page is not the one shown)
    assert not window.errors, window.errors

    # Reconnecting lets the crew capture again, without a restart.
    start_simulator(qtbot, window)
    window.go_to(3)
    page.panel.duration.setValue(1.0)
    qtbot.waitUntil(page.panel.capture_button.isEnabled, timeout=5000)
    qtbot.mouseClick(page.panel.capture_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: not page.panel.cancel_button.isEnabled(), timeout=20000)
    wait_idle(qtbot, window)
    assert len(session.array.calibration_postures) == 1, page.panel.outcome.text()
    assert not window.errors, window.errors


def test_the_interrupted_capture_becomes_a_posture_only_when_the_crew_keeps_it(window, qtbot):
    set_up(qtbot, window)
    session, page = window.session, window.probe_page
    window.go_to(3)
    page.panel.duration.setValue(20.0)
    qtbot.mouseClick(page.panel.capture_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: window.capture.capture is not None, timeout=5000)
    qtbot.waitUntil(lambda: window.capture.capture.count > 500, timeout=10000)
    window.disconnect()
    assert session.array.calibration_postures == ()
    qtbot.mouseClick(page.panel.keep_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: len(session.array.calibration_postures) == 1, timeout=20000)
    wait_idle(qtbot, window)
    assert session.array.calibration_postures[0].events.count > 500
    assert page.panel.keep_button.isHidden()


def test_a_refused_open_keeps_the_current_project_exactly(window, qtbot, tmp_path):
    set_up(qtbot, window, simulator=False)
    session = window.session
    window.project_page.fields["project_name"].setText("Hall 4")
    window.project_page.fields["project_name"].editingFinished.emit()
    wait_idle(qtbot, window)
    project, state, title = session.project, session.state, window.windowTitle()
    recovery = session.recovery
    not_a_project = tmp_path / "notes.fieldcal"
    not_a_project.write_text("this is a text file, not a project\n", encoding="utf-8")
    window.open_project(str(not_a_project))
    wait_idle(qtbot, window)
    assert len(window.errors) == 1  # refused, with a message
    assert session.project is project
    assert session.state is state
    assert session.recovery is recovery
    assert window.windowTitle() == title
    assert window.navigator.states[1].state == "done"  # not "start or open a project"
    assert "Hall 4" in window.windowTitle()


def _measured_project():
    from tests.core.project.test_model import _measured_project

    return _measured_project(np.random.default_rng(18))


def test_an_instrument_edit_outdates_results_and_one_action_re_solves_them(
    window, qtbot, screenshot
):
    session = window.session
    window.new_project()
    wait_idle(qtbot, window)
    measured = _measured_project()
    session.project = model.Project(measured.state, user="tester", spool=session.recovery.spool)
    session.changed.emit("project")
    before = session.state
    assert window.navigator.states[3].state == "done"
    old = session.transmitter
    # The crew re-enters the transmitter (a sheet's values): a new version, nothing lost.
    session.set_transmitter(
        TransmitterFile(old.transmitter, serial=old.serial), "entered", source_file=""
    )
    wait_idle(qtbot, window)
    assert session.transmitter.version == 2
    assert old.id in session.state.transmitters
    states = window.navigator.states
    assert [states[k].state for k in (1, 3, 4, 5)] == ["outdated"] * 4
    assert not window.probe_page.outdated_label.isHidden()
    assert "Outdated" in window.points_page.outdated_label.text()
    assert "outdated" in window.message_label.text()
    resolve = window.instruments_page.resolve_button
    assert not resolve.isHidden()
    window.go_to(1)
    screenshot(window, "instruments-outdated")  # the user guide shows it
    assert resolve.isVisible()
    assert "Outdated" in window.instruments_page.versions_label.text()
    qtbot.mouseClick(resolve, Qt.MouseButton.LeftButton)
    wait_idle(qtbot, window)
    assert not session.outdated
    assert resolve.isHidden()
    assert window.points_page.outdated_label.isHidden()
    assert window.navigator.states[4].state != "outdated"
    assert window.navigator.states[3].state == "done"
    after = session.state
    assert after.log[-1].action == "re-solve with new instruments"
    # Equal parameters: the re-solve reproduces the stored numbers.
    point_before, point_after = (next(iter(s.points.values())) for s in (before, after))
    np.testing.assert_allclose(point_after.estimate.point, point_before.estimate.point, atol=1e-9)
    # Undo takes the re-solve back, Redo makes it again.
    window.undo_action.trigger()
    wait_idle(qtbot, window)
    assert session.outdated
    assert window.redo_action.isEnabled()
    window.redo_action.trigger()
    wait_idle(qtbot, window)
    assert not session.outdated
    assert session.state.log[-1].action == "redo"
    assert not window.errors, window.errors


def test_a_retyped_displayed_value_does_not_change_the_stored_one(window, qtbot):
    set_up(qtbot, window, simulator=False)
    editor = window.instruments_page.transmitter_editor
    stored = window.session.transmitter
    field = editor.phi1
    field.setFocus()
    field.editingFinished.emit()  # focus passes through, or Enter on the shown text
    wait_idle(qtbot, window)
    assert window.session.transmitter is stored
    assert window.session.state.transmitters[stored.id].transmitter is stored.transmitter


def test_space_captures_from_anywhere_on_a_capture_page(window, qtbot):
    set_up(qtbot, window)
    window.go_to(3)
    panel = window.probe_page.panel
    panel.duration.setValue(1.0)
    qtbot.waitUntil(panel.capture_button.isEnabled, timeout=5000)
    # Focus on the navigator (not in the capture panel), as after clicking a step.
    window.navigator.setFocus()
    qtbot.waitUntil(window.navigator.hasFocus, timeout=2000)
    qtbot.keyClick(window.navigator, Qt.Key.Key_Space)
    qtbot.waitUntil(lambda: window.capture.active, timeout=3000)
    qtbot.waitUntil(lambda: not panel.cancel_button.isEnabled(), timeout=20000)
    wait_idle(qtbot, window)
    assert len(window.session.array.calibration_postures) == 1
    # The simulator's Move button never takes the Space key from the capture.
    assert window.simulator_panel.move_button.focusPolicy() == Qt.FocusPolicy.NoFocus
    # Space typed into a text field stays a space there.
    window.go_to(4)
    window.points_page.name.setFocus()
    qtbot.keyClicks(window.points_page.name, "CP 1")
    assert window.points_page.name.text() == "CP 1"
    assert not window.capture.active


def test_help_opens_the_guide_at_the_current_page_and_about_says_the_version(window, qtbot):
    from core.project.schema import program_version

    window.go_to(3)
    guide = window.help_for_page()
    qtbot.waitUntil(guide.isVisible, timeout=2000)
    assert any(h.startswith("4. Probe calibration") for h in guide.headings())
    assert guide.top_heading.startswith("4. Probe calibration")
    assert program_version() in about_text()
    guide.close()


def test_a_port_that_goes_away_mid_capture_stops_it_and_says_so(window, qtbot):
    set_up(qtbot, window)
    page = window.probe_page
    window.go_to(3)
    page.panel.duration.setValue(20.0)
    qtbot.waitUntil(page.panel.capture_button.isEnabled, timeout=5000)
    qtbot.mouseClick(page.panel.capture_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: window.capture.capture is not None, timeout=5000)
    qtbot.waitUntil(lambda: window.capture.capture.count > 0, timeout=10000)
    window.device.simulator.unplug()  # the cable is pulled
    # The link notices (socket closed, or silence after 3 s) and the capture stops with it,
    # blaming the link — not the transmitter.
    qtbot.waitUntil(lambda: window.capture.capture is None, timeout=10000)
    outcome = page.panel.outcome.text()
    assert "port is gone" in outcome or "went silent" in outcome, outcome
    assert "transmitter is running" not in outcome
    assert window.session.array.calibration_postures == ()
    qtbot.waitUntil(lambda: window.navigator.states[2].state == "todo", timeout=5000)
    window.device.simulator.plug()


def test_saving_puts_the_file_in_the_recent_list_at_once(window, qtbot, tmp_path):
    window.new_project()
    wait_idle(qtbot, window)
    path = tmp_path / "recent.fieldcal"
    window.session.save(path)
    wait_idle(qtbot, window)
    recent = window.project_page.recent
    assert recent.count() >= 1
    assert recent.item(0).data(256) == str(path.absolute())


def test_a_recovered_session_keeps_its_file_and_save_writes_back_there(window, qtbot, tmp_path):
    from core.project import model, store
    from core.project.recovery import RecoverySession
    from tests.core.project.test_recovery import pretend_the_program_ended

    # A project saved to its file, then edited in a session that crashed after an autosave.
    path = tmp_path / "site.fieldcal"
    saved = model.Project.new(records.Metadata("site, as saved"), user="tester")
    store.create_project(path, saved).close()
    crashed = RecoverySession.start(
        window.session.recovery_root, project_path=path, project_name="site"
    )
    document = store.open_project(path, read_only=True)
    edited = model.Project(document.project.state, user="tester")
    document.close()
    edited.set_metadata(project_name="site, edited before the crash")
    crashed.autosave(edited.snapshot())
    pretend_the_program_ended(crashed.directory)

    window._offer_recovery()
    assert window.project_page.recovery_box.isVisibleTo(window.project_page)
    window._recover(str(crashed.directory))
    wait_idle(qtbot, window)
    session = window.session
    assert session.recovered_path == path
    assert str(path) in window.windowTitle()  # not "not saved yet" with no file
    assert window.save()
    wait_idle(qtbot, window)
    assert session.path == path.absolute()
    assert session.recovered_path is None
    again = store.open_project(path, read_only=True)
    assert again.project.state.metadata.project_name == "site, edited before the crash"
    again.close()
    assert not window.errors, window.errors


def _postures_in_file(path, array_id):
    """The probe-calibration postures of array ``array_id`` as the saved project file has them."""
    from core.project import store

    document = store.open_project(path, read_only=True)
    try:
        return document.project.state.arrays[array_id].calibration_postures
    finally:
        document.close()


def test_a_receiver_that_goes_silent_mid_capture_stops_it_and_says_so(window, qtbot, tmp_path):
    set_up(qtbot, window)
    session, page = window.session, window.probe_page
    window.go_to(3)
    page.panel.duration.setValue(20.0)
    qtbot.waitUntil(page.panel.capture_button.isEnabled, timeout=5000)
    qtbot.mouseClick(page.panel.capture_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: window.capture.capture is not None, timeout=5000)
    qtbot.waitUntil(lambda: window.capture.capture.count > 0, timeout=10000)
    # The line dies behind a port that stays open (an RS-422 cable pulled behind its USB
    # adapter): no error from the port, just no more bytes. The link calls it silent after
    # its silence timeout and the capture stops on it, blaming the receiver's line — not
    # the transmitter, not the port, not the crew.
    window.device.simulator.go_silent()
    qtbot.waitUntil(lambda: window.capture.capture is None, timeout=30000)
    outcome = page.panel.outcome.text()
    assert "went silent" in outcome, outcome
    for wrong in ("transmitter is running", "port is gone", "Disconnect was pressed"):
        assert wrong not in outcome, outcome
    assert not page.panel.cancel_button.isEnabled()
    qtbot.waitUntil(lambda: "silent" in window.navigator.states[2].detail, timeout=10000)
    # What was captured is kept aside and offered, not made into a posture: not in the
    # session, not in the project file.
    assert window.capture.interrupted is not None
    assert not page.panel.keep_button.isHidden()
    assert "Keep the interrupted capture as a posture" in page.panel.keep_button.text()
    assert session.array.calibration_postures == ()
    path = tmp_path / "silent.fieldcal"
    session.save(path)
    wait_idle(qtbot, window)
    assert _postures_in_file(path, session.array.id) == ()
    # Only when the crew presses Keep does it become a posture (and reach the file).
    captured = window.capture.interrupted[0].count
    qtbot.mouseClick(page.panel.keep_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: len(session.array.calibration_postures) == 1, timeout=30000)
    wait_idle(qtbot, window)
    assert session.array.calibration_postures[0].events.count == captured
    session.save(path)
    wait_idle(qtbot, window)
    assert len(_postures_in_file(path, session.array.id)) == 1
    # The line comes back: the link says so by itself, no restart.
    window.device.simulator.speak_again()
    qtbot.waitUntil(lambda: window.navigator.states[2].state != "todo", timeout=30000)
    assert not window.errors, window.errors
