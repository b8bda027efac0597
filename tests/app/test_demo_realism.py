"""The GUI demo looks like a real day (issue 18): its uncertainties are those the headless
demo and the planner predict for the same set-up, because its simulated array is off by the
calibration error its array file states, and its total station by about a millimetre."""

import pathlib
import re

import numpy as np
import pytest
from PySide6.QtCore import Qt

from app.cli import main
from core.scenes.seed000 import (
    DEMO_ARRAY_SIGMA_MM,
    demo_array_error,
    demo_points_truth,
    seed000_array,
    seed000_nest_postures,
    seed000_site_points,
    seed000_transmitter,
)
from core.uncertainty.planning import expect_at
from core.uncertainty.points import AngleNoise
from tests.app.main_window_fixtures import main_window, wait_idle  # noqa: F401 (a fixture)

RESOURCES = pathlib.Path(__file__).resolve().parents[2] / "resources"
AGREE = 0.25  # the tolerance between the three


@pytest.fixture
def window(main_window):  # noqa: F811
    return main_window


def capture(qtbot, window, panel):
    panel.duration.setValue(2.0)  # as the headless demo
    qtbot.waitUntil(panel.capture_button.isEnabled, timeout=5000)
    qtbot.mouseClick(panel.capture_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: not panel.cancel_button.isEnabled(), timeout=20000)
    wait_idle(qtbot, window)


def headless_sigma(capsys) -> np.ndarray:
    """σX, σY, σZ (mm) of the headless demo's combined nest point."""
    assert main(["demo", "--headless"]) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("Combined"))
    return np.array([float(v) for v in re.findall(r"-?\d+\.\d+", row)[-3:]])


def test_the_demo_errors_are_those_of_a_real_day():
    error = demo_array_error(6)
    assert 0.03 < np.std(error) < 0.2  # 0.05–0.1 mm per axis
    assert np.array_equal(error, demo_array_error(6))  # one error, every demo
    _, _, exact = seed000_site_points()
    total_station = np.linalg.norm(demo_points_truth() - exact, axis=1)
    assert 0.5 < np.sqrt(np.mean(total_station**2)) < 3.0  # about 1 mm per axis


@pytest.mark.slow
def test_the_gui_demo_sigma_agrees_with_the_headless_demo_and_the_planner(window, qtbot, capsys):
    session = window.session
    window.new_project()
    editors = window.instruments_page
    assert editors.transmitter_editor.import_file(
        str(RESOURCES / "instruments" / "seed000_transmitter.fctx.json")
    )
    assert editors.array_editor.import_file(str(RESOURCES / "instruments" / "seed000_array.json"))
    wait_idle(qtbot, window)
    assert session.array.array.position_sigma == pytest.approx(DEMO_ARRAY_SIGMA_MM)
    window.go_to(2)
    qtbot.mouseClick(window.connection_page.simulator_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: window.connection_page.visible_receivers() == 6, timeout=15000)
    # The probe calibration on the nest, then the nest itself measured as a point from the
    # same four 000 Table 3 postures the headless demo uses.
    window.go_to(3)
    for k in range(4):
        window.simulator_panel.choose(0, k)
        capture(qtbot, window, window.probe_page.panel)
    qtbot.waitUntil(lambda: session.calibration_draft is not None, timeout=10000)
    session.accept_calibration()
    wait_idle(qtbot, window)
    window.go_to(4)
    window.points_page.name.setText("nest")
    qtbot.mouseClick(window.points_page.add_button, Qt.MouseButton.LeftButton)
    wait_idle(qtbot, window)
    for k in range(4):
        window.simulator_panel.choose(0, k)
        capture(qtbot, window, window.points_page.panel)
    wait_idle(qtbot, window)
    assert not window.errors, window.errors
    point = next(iter(session.state.points.values()))
    gui = np.sqrt(np.diag(point.estimate.covariance))

    headless = headless_sigma(capsys)
    nest, poses = seed000_nest_postures()
    # The planner told the demo's set-up: its array σ, and its timing noise (10 ns on the
    # strobe and on the crossing, 50 Hz, 2 s = 100 revolutions averaged).
    per_revolution = 2 * np.pi * 50.0 * 10e-9 * np.sqrt(2.0)
    planner = expect_at(
        seed000_transmitter(),
        nest,
        array=seed000_array(position_sigma=DEMO_ARRAY_SIGMA_MM),
        postures=np.array([p.rotation for p in poses]),
        noise=AngleNoise(per_revolution=per_revolution, revolutions=100),
    ).std
    print(f"σ (mm) GUI {gui}, headless {headless}, planner {planner}")
    # The GUI demo and the headless demo: the dominant axis (along the line of sight, X at
    # the nest) and the 3D total agree.
    assert abs(gui[0] - headless[0]) <= AGREE * max(gui[0], headless[0])
    total_gui, total_headless = np.linalg.norm(gui), np.linalg.norm(headless)
    assert abs(total_gui - total_headless) <= AGREE * max(total_gui, total_headless)
    # The planner predicts the plain average of the postures (000 Table 4's "Average"); the
    # program combines them weighted by their covariances, which is never worse and here
    # better by about a quarter. Same scale, same dominant axis.
    assert planner[0] >= 0.95 * gui[0]
    assert planner[0] <= 1.6 * max(gui[0], headless[0])
    assert np.argmax(planner) == np.argmax(gui) == 0
    assert 0.5 < gui[0] < 5.0  # mm-level at 9.7 m, as 000 Table 4
    # The measured nest is where the simulator put it, within that uncertainty.
    error = point.estimate.point - nest
    assert error @ np.linalg.solve(point.estimate.covariance, error) < 25.0
