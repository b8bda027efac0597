"""The Receivers page shows the live pose scatter of every transmitter while the simulator
streams, with σ in mm and every revolution that could not be resected counted."""

import re
from dataclasses import replace

import numpy as np
import pytest
from PySide6.QtCore import Qt

from tests.app.main_window_fixtures import main_window, wait_idle  # noqa: F401 (a fixture)
from tests.app.test_truthful_state import set_up

SIGMA = re.compile(r"^σ (\d+\.\d+) mm$")


@pytest.fixture
def window(main_window):  # noqa: F811
    return main_window


def sigma_mm(cell) -> float | None:
    match = SIGMA.match(cell.sigma.text())
    return float(match.group(1)) if match else None


def test_pose_scatter_per_transmitter_with_sigma_in_mm(window, qtbot):
    set_up(qtbot, window, simulator=False)
    page = window.connection_page
    window.go_to(2)
    page.sim_transmitters.setValue(2)
    qtbot.mouseClick(page.simulator_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: len(page.poses.cells) == 2, timeout=20000)
    cells = page.poses.cells
    # Two seconds of poses or more from each transmitter, then their σ.
    qtbot.waitUntil(
        lambda: all(
            len(c.scatter.getData()[0]) >= 100 and sigma_mm(c) is not None for c in cells.values()
        ),
        timeout=30000,
    )
    for tx, cell in cells.items():
        x, y = cell.scatter.getData()
        assert np.isfinite(x).all()
        assert np.isfinite(y).all()
        # Deviations from their mean: centred on zero, a fraction of a millimetre at 9.7 m
        # with the simulator's 10 ns timing jitter per revolution.
        assert abs(np.mean(x)) < 0.2
        assert abs(np.mean(y)) < 0.2
        sigma = sigma_mm(cell)
        assert 0.05 < sigma < 3.0, (tx, cell.sigma.text())
        assert "mm" in cell.plot.getAxis("bottom").labelText
        assert "mm" in cell.plot.getAxis("left").labelText
        assert "none failed" in cell.failed.text()
    # Channel 0 is the project's transmitter; channel 1 only the simulator defines: said.
    assert "project's transmitter" in cells[0].source.text()
    assert "simulator's model" in cells[1].source.text()
    assert "not the project's" in cells[1].source.text()
    assert "project's array" in page.pose_note.text()

    # Disconnected: nothing on the page still reads as live.
    qtbot.mouseClick(page.disconnect_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: not page.poses.cells, timeout=5000)
    assert "not connected" in page.pose_note.text()
    wait_idle(qtbot, window)


def test_revolutions_that_cannot_be_resected_are_counted(window, qtbot):
    set_up(qtbot, window, simulator=False)
    page = window.connection_page
    window.go_to(2)
    qtbot.mouseClick(page.simulator_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: 0 in page.poses.cells, timeout=20000)
    qtbot.waitUntil(lambda: page.poses.state.trace(0).solved > 50, timeout=20000)
    # Four of the six receivers are covered (someone walks through the beams): the
    # revolutions keep coming, with two receivers each — too few to resect.
    simulator = window.device.simulator
    now = simulator.now_s()
    blocked = {k: (now, now + 1e6) for k in range(4)}
    simulator.scene = replace(simulator.scene, blocked=blocked)
    qtbot.waitUntil(
        lambda: page.poses.state.trace(0).failures["too_few_receivers"] > 20, timeout=20000
    )
    cell = page.poses.cells[0]
    qtbot.waitUntil(lambda: "too few receivers" in cell.failed.text(), timeout=5000)
    assert "failed" in cell.failed.text()
    trace = page.poses.state.trace(0)
    assert trace.epochs == trace.solved + trace.failed
    window.device.disconnect()
    wait_idle(qtbot, window)
