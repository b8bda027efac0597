"""The tools beside the workflow, opened from the main window: the network calibration
window stores into the open project, the planner opens, review opens the saved file."""

from types import SimpleNamespace

import pytest

from app.review import ReviewWindow
from app.tools.network_tool import NetworkCalibrationWindow
from app.tools.planner import PlannerWindow
from core.errors import InputError
from core.units import ARCSEC
from tests.app.main_window_fixtures import main_window, wait_idle  # noqa: F401 (a fixture)
from tests.app.test_network_tool import checked, solved


@pytest.fixture
def window(main_window):  # noqa: F811
    return main_window


def test_the_network_tool_stores_its_calibration_in_the_open_project(window, qtbot, tmp_path):
    window.session.new_project()
    wait_idle(qtbot, window)
    window.open_network_tool()
    tool = window.tool_windows[-1]
    qtbot.addWidget(tool)
    assert isinstance(tool, NetworkCalibrationWindow)
    assert tool.store_result is not None
    tool.load_table_i()
    checked(qtbot, tool)
    tool.solve()
    solved(qtbot, tool)
    tool.store()
    wait_idle(qtbot, window)
    assert not window.errors, window.errors
    (network,) = window.session.state.networks.values()
    assert network.calibration is tool.calibration
    assert "Stored in the project" in tool.stored_label.text()

    # Saved, the project opens for review with the network in it.
    path = tmp_path / "network.fieldcal"
    window.session.save(path)
    wait_idle(qtbot, window)
    window.open_review(str(path))
    review = window.review_windows[-1]
    qtbot.addWidget(review)
    assert isinstance(review, ReviewWindow)
    qtbot.waitUntil(lambda: review.review is not None, timeout=10000)
    assert len(review.review.summary.networks) == 1


def test_without_a_project_the_network_tool_says_it_cannot_store(window, qtbot):
    window.open_network_tool()
    tool = window.tool_windows[-1]
    qtbot.addWidget(tool)
    assert tool.store_result is None
    assert not tool.store_button.isEnabled()


def test_the_planner_opens_from_the_tools_menu(window, qtbot):
    action = next(
        a for m in window.menuBar().actions() for a in m.menu().actions() if "planner" in a.text()
    )
    action.trigger()
    planner = window.tool_windows[-1]
    qtbot.addWidget(planner)
    assert isinstance(planner, PlannerWindow)
    assert planner.isVisible()
    # Nothing connected: the planner starts from its real-hardware defaults (20.6″).
    assert planner.noise_panel.noise().per_revolution / ARCSEC == pytest.approx(20.6, abs=0.05)


def test_the_planner_opened_beside_the_simulator_starts_from_its_timing(window, qtbot):
    from core.uncertainty.points import AngleNoise

    window.go_to(2)
    window.connection_page.simulator_button.click()
    qtbot.waitUntil(lambda: window.device.tick_hz is not None, timeout=15000)
    window.open_planner()
    planner = window.tool_windows[-1]
    qtbot.addWidget(planner)
    scene = window.device.simulator.scene
    expected = AngleNoise.of_timing(
        scene.timing_jitter_s,
        1.0 / scene.transmitters[0].period_s,
        window.points_page.panel.duration.value(),
        tick_hz=window.device.tick_hz,
    )
    shown = planner.noise_panel.noise()
    assert shown.per_revolution == pytest.approx(expected.per_revolution, rel=0.01)
    assert shown.per_revolution / ARCSEC < 5.0  # the demo's ~1″, not the default's 20.6″


def test_a_removed_point_comes_back_with_undo(window, qtbot):
    session = window.session
    session.new_project()
    wait_idle(qtbot, window)
    session.add_point("CP101")
    wait_idle(qtbot, window)
    (point,) = session.state.points.values()
    session.remove_point(point.id)
    wait_idle(qtbot, window)
    assert not session.state.points
    assert window.undo_action.isEnabled()
    window.undo_action.trigger()
    wait_idle(qtbot, window)
    assert [p.name for p in session.state.points.values()] == ["CP101"]
    assert "Undone: remove point" in window.message_label.text()
    # The log keeps both: the removal and its undoing.
    actions = [e.action for e in session.state.log]
    assert "remove point" in actions
    assert actions[-1].startswith("undo")


def test_storing_a_network_after_the_project_closed_is_refused_at_once(window, qtbot):
    window.session.new_project()
    wait_idle(qtbot, window)
    window.open_network_tool()
    tool = window.tool_windows[-1]
    qtbot.addWidget(tool)
    window.session.close_project()
    # The tool's store callback raises, so the tool can say "Not stored" instead of "Stored".
    with pytest.raises(InputError, match="No project is open"):
        tool.store_result(SimpleNamespace(problem=None, options={}, calibration=None, label="x"))
