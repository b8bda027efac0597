"""Instruments page: the three parametrizations stay in step; bad input is shown inline."""

import math
import pathlib

import numpy as np
import pytest
from PySide6.QtCore import Qt

from app.pages.instruments import InstrumentsPage
from core.scenes.seed000 import seed000_array, seed000_transmitter

RESOURCES = pathlib.Path(__file__).resolve().parents[2] / "resources" / "instruments"


@pytest.fixture
def page(qtbot):
    page = InstrumentsPage()
    qtbot.addWidget(page)
    return page


def type_into(qtbot, field, text):
    field.clear()
    qtbot.keyClicks(field, text)
    qtbot.keyClick(field, Qt.Key.Key_Return)


def test_factory_file_fills_all_three_forms(page, qtbot):
    editor = page.transmitter_editor
    with qtbot.waitSignal(page.transmitter_changed):
        assert editor.import_file(str(RESOURCES / "seed000_transmitter.fctx.json"))
    np.testing.assert_allclose(
        editor.transmitter.normals, seed000_transmitter().normals, atol=1e-12
    )
    assert editor.normal_fields[0][1].text() == "-0.432757"
    inc = seed000_transmitter().to_inclinations()
    assert editor.phi1.value == pytest.approx(inc.phi1)
    assert "seed000_transmitter.fctx.json" in editor.source_label.text()
    # d2 ≠ 0: the 003 form (planes through the origin) does not exist, and the page says so.
    assert "No 003 form" in editor.alpha_note.text()
    assert "±25.64°" in editor.summary.text()


def test_editing_inclinations_updates_the_normals(page, qtbot):
    editor = page.transmitter_editor
    editor.tabs.setCurrentIndex(1)
    for field, text in ((editor.phi1, "45"), (editor.phi2, "-45"), (editor.theta_off, "-90")):
        type_into(qtbot, field, text)
    with qtbot.waitSignal(page.transmitter_changed):
        type_into(qtbot, editor.delta_z, "0.1 mm")
    s = math.sqrt(0.5)
    assert editor.normal_fields[0][1].value == pytest.approx(-s)
    assert editor.normal_fields[1][0].value == pytest.approx(-s)
    # The 003 form does not exist for Δz ≠ 0 either; with Δz = 0 it appears.
    type_into(qtbot, editor.delta_z, "0")
    assert editor.alpha1.value == pytest.approx(math.radians(135))


def test_bad_numbers_are_shown_where_they_were_typed(page, qtbot):
    editor = page.transmitter_editor
    editor.import_file(str(RESOURCES / "seed000_transmitter.fctx.json"))
    before = editor.transmitter
    type_into(qtbot, editor.normal_fields[0][2], "abc")
    assert editor.normal_fields[0][2].property("invalid") is True
    assert "not a number" in editor.normal_fields[0][2].toolTip()
    assert editor.transmitter is before  # nothing downstream saw the bad value
    type_into(qtbot, editor.normal_fields[0][2], "0.5")  # no longer a unit vector
    assert "unit vectors" in editor.message.text()
    assert editor.message.isVisibleTo(page)


def test_array_table_validates_and_draws(page, qtbot):
    editor = page.array_editor
    with qtbot.waitSignal(page.array_changed):
        assert editor.import_file(str(RESOURCES / "seed000_array.csv"))
    np.testing.assert_allclose(editor.array.positions, seed000_array().positions)
    assert page.step_state().state == "todo"  # transmitter still missing
    # Make the array collinear: the editor refuses it and says why.
    for row in range(editor.table.rowCount()):
        for col in (2, 3, 4):
            editor.table.item(row, col).setText(str(100 * row))
    assert editor.array is None
    assert "one line" in editor.message.text()
    editor.table.item(1, 2).setText("x")
    assert "row 2 (P1)" in editor.message.text()
    editor.import_file(str(RESOURCES / "seed000_array.csv"))
    assert editor.receiver_ids == (0, 1, 2, 3, 4, 5)
    editor.table.item(2, 1).setText("1")
    assert "same channel" in editor.message.text()


def test_removed_receivers_can_be_put_back(page, qtbot):
    editor = page.array_editor
    editor.import_file(str(RESOURCES / "seed000_array.csv"))
    editor.table.selectRow(2)
    editor.remove_button.click()
    assert len(editor.array) == 5
    assert editor.undo_remove()
    assert editor.array.names == seed000_array().names


def test_reframe_to_table2(page, qtbot):
    editor = page.array_editor
    editor.import_file(str(RESOURCES / "seed000_array.csv"))
    editor.reframe(1, 0)  # z from P1, x through P0
    p = editor.array.positions
    assert abs(p[1, 0]) < 1e-9
    assert abs(p[1, 1]) < 1e-9
    assert p[1, 2] < 0


def test_instruments_page_renders(page, qtbot, screenshot):
    page.transmitter_editor.import_file(str(RESOURCES / "seed000_transmitter.fctx.json"))
    page.array_editor.import_file(str(RESOURCES / "seed000_array.csv"))
    assert page.step_state().state == "done"
    page.tabs.setCurrentIndex(1)
    screenshot(page, "instruments-page-array", size=(1100, 700))
    page.tabs.setCurrentIndex(0)
    screenshot(page, "instruments-page", size=(1100, 700))
