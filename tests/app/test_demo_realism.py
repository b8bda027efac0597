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


HEADLESS_SEEDS = (2020, 2021, 2022, 2023, 2024)  # 2020: the command's default
# An axis whose σ is a small part of the dominant one (Z at the nest, ~0.1 mm against σX
# ~1.4 mm) is compared to within this share of the dominant σ instead: a difference that
# small changes the point's 3D σ (and the planner's 95 % radius) by < 0.2 %, and on Z the
# GUI demo carries its probe calibration's tip uncertainty (~0.13 mm per axis, seen as R_i δ)
# which the headless demo, solving with the nominal array and no probe calibration, lacks.
FLOOR_OF_DOMINANT = 0.05


def agree(a, b) -> np.ndarray:
    """Per axis: a and b within AGREE of the larger of the two, or within FLOOR_OF_DOMINANT
    of the largest σ of either (for the minor axes, see above)."""
    a, b = np.asarray(a), np.asarray(b)
    floor = FLOOR_OF_DOMINANT * max(a.max(), b.max())
    return np.abs(a - b) <= np.maximum(AGREE * np.maximum(a, b), floor)


def headless_run(monkeypatch, capsys, seed: int):
    """``fieldcal demo --headless --seed S``: its printed settings, and the σX, σY, σZ (mm) of
    its combined nest point at full precision (its table prints 0.1 mm)."""
    import core.station.postures as postures

    combined = []
    original = postures.combine_postures

    def spy(*args, **kwargs):
        combined.append(original(*args, **kwargs))
        return combined[-1]

    monkeypatch.setattr(postures, "combine_postures", spy)
    assert main(["demo", "--headless", "--seed", str(seed)]) == 0
    monkeypatch.setattr(postures, "combine_postures", original)
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("Combined"))
    printed = np.array([float(v) for v in re.findall(r"-?\d+\.\d+", row)[-3:]])
    (result,) = combined
    np.testing.assert_allclose(printed, result.std, atol=0.051)  # the table's 0.1 mm
    return out, result.std


def test_the_demo_errors_are_those_of_a_real_day():
    error = demo_array_error(6)
    assert 0.03 < np.std(error) < 0.2  # 0.05–0.1 mm per axis
    assert np.array_equal(error, demo_array_error(6))  # one error, every demo
    _, _, exact = seed000_site_points()
    total_station = np.linalg.norm(demo_points_truth() - exact, axis=1)
    assert 0.5 < np.sqrt(np.mean(total_station**2)) < 3.0  # about 1 mm per axis


@pytest.mark.slow
def test_the_gui_demo_sigma_agrees_with_the_headless_demo_and_the_planner(
    window, qtbot, capsys, monkeypatch
):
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

    # The headless demo, on its own seeds. One capture's σ scatters by about ±12 % in σX
    # from run to run: the program weights each reading by the standard error the capture
    # estimates from 100 revolutions (±7 %), and the weighted combination's cancellation of
    # the shared array error is sensitive to those weights (the planner's weight_draws).
    # One run against one run would compare two draws; the mean of five is its σ.
    runs = [headless_run(monkeypatch, capsys, seed) for seed in HEADLESS_SEEDS]
    headless = np.mean([sigma for _, sigma in runs], axis=0)
    # The planner told the demo's set-up from the demo's own sources: the array file's σ,
    # the running simulator's timing jitter, head rate and clock, the capture's duration, the
    # simulator's postures, and (the GUI only) the probe calibration's tip.
    scene, device = window.device.simulator.scene, window.device
    noise = AngleNoise.of_timing(
        scene.timing_jitter_s,
        1.0 / scene.transmitters[0].period_s,
        window.points_page.panel.duration.value(),
        tick_hz=device.tick_hz,
    )
    settings = runs[0][0]
    assert f"timing jitter {scene.timing_jitter_s * 1e9:g} ns" in settings
    assert f"at {1.0 / scene.transmitters[0].period_s:g} Hz" in settings
    assert f"array calibration error {session.array.array.position_sigma:g} mm" in settings
    nest, poses = seed000_nest_postures()
    rotations = np.array([p.rotation for p in poses])

    def planner(array, **kwargs):
        return expect_at(
            seed000_transmitter(), nest, array=array, postures=rotations, noise=noise, **kwargs
        ).std

    # The GUI's point is solved with the array re-expressed about its calibrated tip; the
    # headless demo's with the array file's nominal geometry (and its σ).
    calibrated, tip = session.array.array, session.probe_calibration.offset_covariance
    nominal = seed000_array(position_sigma=calibrated.position_sigma)
    weighted = planner(calibrated, tip_covariance=tip)
    weighted_nominal = planner(nominal)
    average = planner(calibrated, tip_covariance=tip, combination="average")  # 000 Table 4
    print(
        f"σ (mm) GUI {gui}, headless {headless} (mean of {len(runs)}: "
        f"{[np.round(s, 3).tolist() for _, s in runs]}), planner weighted {weighted} "
        f"(nominal array {weighted_nominal}), planner plain average {average}"
    )
    # The criterion: every axis of the GUI demo's σ within 25 % of the planner's and
    # of the headless demo's (relative to the larger; minor axes within 5 % of the dominant).
    assert agree(gui, weighted).all(), (gui, weighted)
    assert agree(gui, headless).all(), (gui, headless)
    assert agree(headless, weighted_nominal).all(), (headless, weighted_nominal)
    # The plain average is what the papers' tables report; the program's weighted
    # combination is never worse, and here the plain average would overstate σX by ~50 %.
    assert np.all(weighted <= average * (1 + 1e-9))
    assert average[0] > 1.3 * weighted[0]
    assert np.argmax(weighted) == np.argmax(gui) == 0  # along the line of sight
    assert 0.5 < gui[0] < 5.0  # mm-level at 9.7 m, as 000 Table 4
    # The measured nest is where the simulator put it, within that uncertainty.
    error = point.estimate.point - nest
    assert error @ np.linalg.solve(point.estimate.covariance, error) < 25.0
