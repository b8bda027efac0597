"""The uncertainty planner, used as a crew would: maps against core's, the answer at a
clicked or typed point, placements ranked, bad input refused where it was typed."""

import pathlib

import numpy as np
import pytest
from PySide6.QtCore import QPointF, Qt
from PySide6.QtWidgets import QApplication

from app.tools.planner import PlannerWindow
from app.widgets.tables import cell_texts
from core.instruments.files import read_transmitter_file
from core.network import Station
from core.scenes.seed000 import seed000_array, seed000_transmitter
from core.uncertainty import (
    AngleNoise,
    MapGrid,
    expect_at,
    network_map,
    rank_placements,
    resection_map,
    upright_stations,
)
from core.uncertainty.maps import axis_values

RESOURCES = pathlib.Path(__file__).resolve().parents[2] / "resources" / "instruments"
ARCSEC = np.pi / 648000.0


@pytest.fixture
def window(qtbot):
    w = PlannerWindow()
    qtbot.addWidget(w)
    w.resize(1366, 768)
    w.show()
    w.activateWindow()
    qtbot.waitUntil(lambda: QApplication.activeWindow() is w, timeout=5000)
    yield w
    w.close()


def mapped(qtbot, w, timeout=60000):
    qtbot.waitUntil(lambda: w.map is not None and not w.task.busy, timeout=timeout)
    return w.map


def type_into(qtbot, field, text):
    field.clear()
    qtbot.keyClicks(field, text)
    qtbot.keyClick(field, Qt.Key.Key_Return)


def default_station():
    return Station(seed000_transmitter(), np.eye(3), np.zeros(3))


def test_the_default_map_is_cores_map_and_marks_the_station(window, qtbot):
    w = window
    qtbot.keyClick(w, Qt.Key.Key_F5)
    m = mapped(qtbot, w)
    x = axis_values(-12000, 12000, 250)
    direct = resection_map(
        default_station(),
        seed000_array(0.05),
        MapGrid.horizontal(-1130.0, x, x),
        postures=4,
        noise=AngleNoise(),
        array_sigma=0.05,
    )
    np.testing.assert_allclose(m.radius, direct.radius, rtol=1e-12, equal_nan=True)
    # What is drawn is that map (pyqtgraph's images are indexed like the map: x first).
    np.testing.assert_array_equal(w.heatmap.image.image, m.radius)
    s = direct.summary()
    assert f"{s['determined']:,} of {s['points']:,} points covered" in w.summary.text()
    assert f"median {s['radius_median']:.2f} mm" in w.summary.text()
    assert "4 posture(s) combined weighted" in w.assumptions.text()
    assert len(w.heatmap.markers) == 2  # the station's star and its name
    assert w.heatmap.markers[1].toPlainText() == "T1"
    # The components can be shown on their own.
    w.quantity.setCurrentIndex(2)
    assert w.quantity.currentData() == "array calibration"
    np.testing.assert_array_equal(
        w.heatmap.image.image, direct.component_radius["array calibration"]
    )


def click_map(qtbot, w, x_m, y_m):
    plot = w.heatmap.plot
    scene = plot.getPlotItem().vb.mapViewToScene(QPointF(x_m, y_m))
    qtbot.mouseClick(plot.viewport(), Qt.MouseButton.LeftButton, pos=plot.mapFromScene(scene))


def test_clicking_the_map_gives_the_crews_answer_there(window, qtbot):
    w = window
    w.compute()
    mapped(qtbot, w)
    click_map(qtbot, w, 9.559, 1.474)
    assert w.answer is not None
    x, y, z = (f.value for f in w.point_fields)
    pixel = w.heatmap.plot.getPlotItem().vb.viewPixelSize()  # m per screen pixel
    assert x == pytest.approx(9559, abs=1000 * pixel[0])
    assert y == pytest.approx(1474, abs=1000 * pixel[1])
    assert z == -1130.0  # the plane's level
    direct = expect_at(
        default_station(),
        [x, y, z],
        array=seed000_array(0.05),
        noise=AngleNoise(),
        array_sigma=0.05,
        postures=4,
    )
    assert w.answer.radius == pytest.approx(direct.radius, rel=1e-12)
    assert w.answer_number.text() == f"± {direct.radius:.2f} mm"
    assert w.answer_label.text() == f"✔ {direct.message}"
    assert "Array calibration makes up" in w.answer_label.text()
    assert "Per coordinate (95 %)" in w.answer_details.text()
    assert len(w._query_items) == 1  # the point is marked on the map


def test_a_typed_point_out_of_reach_says_so(window, qtbot):
    w = window
    for field, text in zip(w.point_fields, ("0", "0", "-9"), strict=True):
        type_into(qtbot, field, text)
    qtbot.waitUntil(lambda: w.answer is not None, timeout=3000)
    assert not w.answer.determined
    assert w.answer_number.text() == "not covered"
    assert "not covered by this set-up" in w.answer_label.text()
    assert w.answer_label.property("status") == "warn"
    type_into(qtbot, w.point_fields[1], "abc")
    assert w.point_fields[1].property("invalid") is True
    qtbot.waitUntil(lambda: "Type X, Y and Z" in w.answer_label.text(), timeout=3000)
    assert w.answer_number.text() == "—"


def test_network_vertical_plane_is_001s_map_with_station_calibration(window, qtbot):
    w = window
    w.setup_panel.set_transmitter(
        read_transmitter_file(RESOURCES / "seed001_transmitter.fctx.json")
    )
    w.setup_panel.set_mode("network")
    assert w.setup_panel.stations.rowCount() == 2  # a second station is offered
    w.setup_panel.set_stations([["T1", "0", "0", "0", "0"], ["T2", "10", "0", "0", "0"]])
    w.setup_panel.station_rotation_sigma.set_value(2 * ARCSEC)
    w.setup_panel.station_position_sigma.set_value(0.05)
    w.setup_panel.station_position_sigma.value_changed.emit(0.05)
    w.noise_panel.per_revolution.set_value(5 / np.sqrt(12) * ARCSEC)
    w.noise_panel.revolutions.setValue(1)
    w.volume_panel.set_volume("vertical_y", ((0, 10000), (10000, 10000), (-5000, 5000)), 500.0)
    w.compute()
    m = mapped(qtbot, w)
    stations = upright_stations(
        read_transmitter_file(RESOURCES / "seed001_transmitter.fctx.json").transmitter,
        [[0, 0, 0], [10000, 0, 0]],
    )
    covariance = np.repeat(np.diag([(2 * ARCSEC) ** 2] * 3 + [0.05**2] * 3)[None], 2, axis=0)
    x, z = np.linspace(0, 10000, 21), np.linspace(-5000, 5000, 21)
    direct = network_map(
        stations,
        MapGrid.vertical(10000.0, x, z),
        noise=AngleNoise.of_reading(5 / np.sqrt(12) * ARCSEC),
        station_covariances=covariance,
    )
    np.testing.assert_allclose(m.radius, direct.radius, rtol=1e-12, equal_nan=True)
    np.testing.assert_array_equal(w.heatmap.image.image, m.radius)  # (x, z), x first
    assert w.heatmap.image.image.shape == (21, 21)
    keys = [w.quantity.itemData(i) for i in range(w.quantity.count())]
    assert keys == ["radius", "angle noise", "station calibration", "mean_error"]
    assert "2-station network" in w.assumptions.text()
    # The picture's axes are X and Z; the stations are marked at their X and Z.
    assert w.heatmap.plot.getPlotItem().getAxis("bottom").labelText == "X"
    assert w.heatmap.plot.getPlotItem().getAxis("left").labelText == "Z"
    w.ask_at_picture(5000.0, 0.0)
    assert w.point_fields[1].value == 10000.0  # Y of the plane
    assert "station calibration" in w.answer_details.text()


def test_a_box_is_shown_slice_by_slice_or_at_its_worst(window, qtbot):
    w = window
    w.volume_panel.set_volume("box", ((-8000, 8000), (-8000, 8000), (-2000, 0)), 1000.0)
    w.compute()
    m = mapped(qtbot, w)
    assert m.radius.shape == (17, 17, 3)
    assert w.slice.isVisibleTo(w)
    assert (w.slice.minimum(), w.slice.maximum(), w.slice.value()) == (0, 2, 1)
    np.testing.assert_array_equal(w.heatmap.image.image, m.radius[:, :, 1])
    assert "Z = −1 m" in w.slice_label.text() or "Z = -1 m" in w.slice_label.text()
    w.slice.setValue(0)
    np.testing.assert_array_equal(w.heatmap.image.image, m.radius[:, :, 0])
    w.worst.setChecked(True)
    worst = w.heatmap.image.image
    finite = np.isfinite(m.radius).any(axis=2)
    np.testing.assert_array_equal(np.isfinite(worst), finite)
    np.testing.assert_allclose(
        worst[finite], np.nanmax(np.where(np.isfinite(m.radius), m.radius, -1), axis=2)[finite]
    )
    # Asking on a slice uses the slice's height.
    w.worst.setChecked(False)
    w.slice.setValue(2)
    w.ask_at_picture(3000.0, 4000.0)
    assert w.point_fields[2].value == 0.0


def test_bad_volumes_are_refused_before_computing(window, qtbot):
    w = window
    type_into(qtbot, w.volume_panel.step, "0")
    qtbot.waitUntil(lambda: w.problem.isVisible(), timeout=3000)
    assert "grid step must be positive" in w.problem.text()
    assert not w.compute_button.isEnabled()
    type_into(qtbot, w.volume_panel.step, "0.001")
    qtbot.waitUntil(lambda: "larger grid step" in w.problem.text(), timeout=3000)
    type_into(qtbot, w.volume_panel.step, "0.5")
    type_into(qtbot, w.volume_panel.extents[0][1], "-20")  # X to −20 m: backwards
    qtbot.waitUntil(lambda: "runs backwards" in w.problem.text(), timeout=3000)
    type_into(qtbot, w.volume_panel.extents[0][1], "12")
    qtbot.waitUntil(lambda: w.compute_button.isEnabled(), timeout=3000)
    assert not w.problem.isVisible()


def test_a_bad_station_is_named_and_a_removed_one_comes_back(window, qtbot):
    w = window
    panel = w.setup_panel
    panel.set_mode("network")
    panel.stations.item(1, 1).setText("ten")
    qtbot.waitUntil(lambda: w.problem.isVisible(), timeout=3000)
    assert "Row 2 (T2)" in w.problem.text()
    assert "“ten” is not a length" in w.problem.text()
    assert not w.compute_button.isEnabled()
    panel.stations.selectRow(1)
    panel.remove_station.click()
    qtbot.waitUntil(lambda: "at least two stations" in w.problem.text(), timeout=3000)
    panel.undo_station.click()
    assert panel.stations.rows()[1] == ["T2", "ten", "0", "0", "0"]
    panel.stations.item(1, 1).setText("10")
    qtbot.waitUntil(lambda: w.compute_button.isEnabled(), timeout=3000)


def test_a_long_map_can_be_cancelled(window, qtbot):
    w = window
    w.volume_panel.set_volume("box", ((-12000, 12000), (-12000, 12000), (-2000, 2000)), 200.0)
    w.compute()
    assert w.task.busy
    qtbot.waitUntil(lambda: w.task.bar.value() > 0, timeout=30000)
    assert "points" in w.task.status.text()
    qtbot.keyClick(w, Qt.Key.Key_Escape)
    assert not w.task.busy
    assert "cancelled" in w.task.status.text()
    qtbot.wait(500)
    assert w.map is None


def test_placements_are_ranked_and_the_best_goes_on_the_map(window, qtbot):
    w = window
    w.tabs.setCurrentIndex(1)
    targets = [
        ["N1", "9.559", "1.474", "-1.127"],
        ["N2", "5", "6", "-1.1"],
        ["N3", "-3", "8", "-1.1"],
    ]
    candidates = [
        ["C1", "0", "0", "0", "0"],
        ["C2", "5", "-3", "0", "30"],
        ["C3", "2", "14", "0", "0"],
        ["above", "4", "4", "30", "0"],
    ]
    w.targets.targets.set_rows(targets)
    w.targets.candidates.set_rows(candidates)
    qtbot.keyClick(w, Qt.Key.Key_F7)
    qtbot.waitUntil(lambda: w.ranking is not None and not w.task.busy, timeout=30000)
    tx = seed000_transmitter()
    stations = [
        upright_stations(tx, [[float(v) * 1000 for v in c[1:4]]], np.radians(float(c[4])))[0]
        for c in candidates
    ]
    direct = rank_placements(
        stations,
        [[float(v) * 1000 for v in t[1:]] for t in targets],
        names=[c[0] for c in candidates],
        array=seed000_array(0.05),
        noise=AngleNoise(),
        array_sigma=0.05,
        postures=4,
    )
    rows = cell_texts(w.ranking_table)
    assert [r[1] for r in rows] == [direct.names[c] for c in direct.order]
    assert rows[0][0] == "★ 1"
    assert rows[0][3] == f"{direct.worst[direct.best]:.2f}"
    assert rows[-1][1] == "above"
    assert rows[-1][2] == "0 of 3"  # 31 m above the targets: beyond the fans
    assert w.ranking_message.text() == f"✔ {direct.message}"
    # The best placement becomes the station of the map.
    w.use_best.click()
    assert w.tabs.currentIndex() == 0
    m = mapped(qtbot, w)
    best = direct.names[direct.best]
    assert w.map_setup.station_names == (best,)
    np.testing.assert_allclose(
        w.map_setup.stations[0].translation, stations[direct.best].translation
    )
    assert m is w.map


def test_network_candidates_are_added_to_the_network(window, qtbot):
    w = window
    w.setup_panel.set_mode("network")
    w.setup_panel.set_stations([["T1", "0", "0", "0", "0"], ["T2", "10", "0", "0", "0"]])
    w.targets.targets.set_rows([["P", "5", "3", "0"], ["Q", "5", "-3", "0"]])
    w.targets.candidates.set_rows([["north", "5", "8", "0", "0"], ["east", "20", "0", "0", "0"]])
    assert "one more station" in w.targets.candidate_hint.text()
    w.rank()
    qtbot.waitUntil(lambda: w.ranking is not None and not w.task.busy, timeout=30000)
    assert all(len(layout) == 3 for layout in w.ranking.layouts)
    w.use_best.click()
    mapped(qtbot, w)
    assert len(w.map_setup.stations) == 3
    assert w.map_setup.station_names[-1] == w.ranking.names[w.ranking.best]


def test_targets_are_imported_from_a_point_file_and_bad_rows_named(window, qtbot, tmp_path):
    w = window
    path = tmp_path / "targets.csv"
    path.write_text("P,X [m],Y [m],Z [m]\nA,1.5,2,0\nB,3,4,-1\nC,x,4,-1\n", encoding="utf-8")
    assert w.targets.import_file(str(path))
    assert w.targets.targets.rows() == [["A", "1.5", "2", "0"], ["B", "3", "4", "-1"]]
    assert "2 point(s) imported" in w.targets.targets_message.text()
    assert "line 4" in w.targets.targets_message.text()
    w.targets.targets.append(["D", "1", "one", "0"])
    w.targets.candidates.set_rows([["C1", "0", "0", "0", "0"]])
    w.rank()
    assert "Row 3 (D)" in w.ranking_message.text()
    assert w.ranking_message.property("status") == "bad"
    assert not w.task.busy


def test_screenshots(window, qtbot, screenshot):
    w = window
    w.compute()
    mapped(qtbot, w)
    w.ask_at_picture(9559.0, 1474.0)
    screenshot(w, "planner-map")
    assert "mm" in w.answer_number.text()  # the answer shown, with its unit
    assert w.answer_number.isVisible()
    w.tabs.setCurrentIndex(1)
    w.targets.targets.set_rows(
        [["N1", "9.559", "1.474", "-1.127"], ["N2", "5", "6", "-1.1"], ["N3", "-3", "8", "-1.1"]]
    )
    w.targets.candidates.set_rows(
        [["C1", "0", "0", "0", "0"], ["C2", "5", "-3", "0", "30"], ["C3", "2", "14", "0", "0"]]
    )
    w.rank()
    qtbot.waitUntil(lambda: w.ranking is not None and not w.task.busy, timeout=30000)
    screenshot(w, "planner-placement")
    w.tabs.setCurrentIndex(0)
    w.setup_panel.set_transmitter(
        read_transmitter_file(RESOURCES / "seed001_transmitter.fctx.json")
    )
    w.setup_panel.set_mode("network")
    w.volume_panel.set_volume("vertical_y", ((0, 10000), (10000, 10000), (-5000, 5000)), 250.0)
    w.compute()
    qtbot.waitUntil(lambda: w.map_setup is not None and not w.map_setup.single, timeout=30000)
    w.ask_at_picture(4600.0, 700.0)
    screenshot(w, "planner-network")


def test_the_postures_combine_as_the_program_does_or_as_000s_plain_average(window, qtbot):
    w = window
    # The demo's set-up instead of the real-hardware defaults: its simulator's timing and
    # its array file's σ.
    noise = AngleNoise.of_timing(10e-9, 50.0, 2.0, tick_hz=100e6)
    w.preset(noise=noise, array=seed000_array(0.1), source="demo array")
    assert w.noise_panel.noise().per_revolution == pytest.approx(noise.per_revolution, rel=1e-3)
    assert w.noise_panel.revolutions.value() == 100
    assert w.setup_panel.array_sigma.value == pytest.approx(0.1)
    nest = np.array([9558.6, 1474.0, -1126.5])
    answers = {}
    for index, key in enumerate(("weighted", "average")):
        w.setup_panel.combination.setCurrentIndex(index)
        answers[key] = w.ask(nest)
        direct = expect_at(
            default_station(),
            nest,
            array=seed000_array(0.1),
            noise=w.noise_panel.noise(),
            array_sigma=0.1,
            postures=4,
            combination=key,
        )
        assert answers[key].radius == pytest.approx(direct.radius, rel=1e-12)
    assert "as the program does" in answers["weighted"].assumptions
    assert "000 Table 4's Average" in answers["average"].assumptions
    assert answers["weighted"].radius < answers["average"].radius
