"""The docking page's verdicts, ID proposals and the confirmation a failing docking needs.

The page runs against a small stand-in for the session that edits a real project
synchronously, so what the page stores (settings, log, acceptance note) is asserted.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from PySide6.QtCore import QObject, Qt, Signal

from app.pages.docking import DockingPage
from app.session import Session
from core.docking.control_points import ControlPointSet
from core.project import model, records
from core.scenes.seed000 import seed000_site_from_tx
from core.units import DisplayUnits

TRUTH = seed000_site_from_tx()


class StandInSession(QObject):
    """What the docking page uses of app.session.Session, over a real project."""

    changed = Signal(str)
    failed = Signal(object)

    def __init__(self, project: model.Project, coordinates: dict[str, np.ndarray]):
        super().__init__()
        self.project = project
        self.coordinates = coordinates  # measured point name → tx-frame coordinates
        self.read_only = False
        self.units = DisplayUnits()

    @property
    def state(self):
        return self.project.state

    @property
    def control_points(self):
        return next(reversed(self.state.control_points.values()), None)

    @property
    def accepted_docking(self):
        return next((d for d in self.state.dockings.values() if d.label == "accepted"), None)

    def measured_points(self):
        points = list(self.state.points.values())
        by_id = {pt.id: self.coordinates[pt.id] for pt in points}
        return ControlPointSet(
            tuple(pt.name for pt in points),
            np.array([by_id[pt.id] for pt in points]),
            frame="tx",
            covariance=np.tile(np.eye(3) * 0.25, (len(points), 1, 1)),
        )

    def _edit(self, action, topic, fn, *, on_done=None):
        result = fn(self.project)
        self.changed.emit(topic)
        if on_done is not None:
            on_done(result)

    def accept_docking(self, docking_id):
        record = self.state.dockings[docking_id]
        self.project.replace_record("dockings", replace(record, label="accepted"), "accept docking")
        self.changed.emit("docking")

    # The session's own edits, run here without its threads (they use only _edit).
    set_check_tolerance = Session.set_check_tolerance
    accept_failing_docking = Session.accept_failing_docking
    rename_points = Session.rename_points

    def dock(self, use, scale=True, robust=False, on_done=None, control_sigma_mm=None):
        options = {"robust": "igg"} if robust else {}
        if control_sigma_mm is not None and self.control_points.points.covariance is None:
            options["target_covariance"] = control_sigma_mm
        record = self.project.add_docking(
            self.control_points.id,
            self.measured_points(),
            use=use,
            settings=records.DockingSettings(scale=scale, options=options),
        )
        if on_done:
            on_done(record)


def site(seed: int, n: int = 8, wrong_mark: int | None = None, check_off_mm: float = 0.0):
    """n measured points 1..n and n + 1 control points; measured ``wrong_mark`` (1-based)
    sits on control point n + 1; the last measured point is moved by ``check_off_mm``."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-12000.0, 12000.0, (n + 1, 3))
    x[:, 2] = rng.uniform(-1500.0, 2500.0, n + 1)
    ids = tuple(str(k + 1) for k in range(n + 1))
    control = ControlPointSet(
        ids,
        TRUTH.apply(x) + rng.normal(scale=1.0, size=x.shape),
        frame="site",
        covariance=np.tile(np.eye(3), (n + 1, 1, 1)),
    )
    project = model.Project.new(records.Metadata("Docking page"))
    project.add_control_points(control, source_file="site.csv")
    measured = x[:n] + rng.normal(scale=0.5, size=(n, 3))
    if wrong_mark is not None:
        measured[wrong_mark - 1] = x[n] + rng.normal(scale=0.5, size=3)
    measured[n - 1, 0] += check_off_mm
    coordinates = {}
    for k in range(n):
        point = project.add_point(ids[k])
        coordinates[point.id] = measured[k]
    return StandInSession(project, coordinates)


@pytest.fixture
def make_page(qtbot):
    def make(session):
        page = DockingPage(session)
        qtbot.addWidget(page)
        page.resize(1366, 768)
        page.show()
        session.changed.connect(lambda _topic: page.refresh())
        page.refresh()
        return page

    return make


def test_a_failing_check_point_turns_the_headline_red_and_acceptance_needs_a_reason(
    make_page, qtbot
):
    session = site(1, check_off_mm=4500.0)
    page = make_page(session)
    page.role_boxes["8"].setCurrentText("check")
    qtbot.mouseClick(page.compute_button, Qt.MouseButton.LeftButton)
    assert page.verdict.property("status") == "bad"
    assert "FAIL" in page.verdict.text()
    assert "✔" not in page.verdict.text()
    row = page.residual_table.rowCount() - 1
    assert page.residual_table.item(row, 0).text() == "8"
    test_text = page.residual_table.item(row, 6).text()
    assert test_text.startswith("FAIL (ΔL ≤ ")
    # The test column is as wide as its text: never cut off.
    metrics = page.residual_table.fontMetrics()
    assert page.residual_table.columnWidth(6) >= metrics.horizontalAdvance(test_text)

    # Without a reason nothing is accepted: the button waits for one.
    assert page.acceptance_reason.isVisible()
    assert "FAILED its checks" in page.acceptance_prompt.text()
    assert not page.accept_button.isEnabled()
    qtbot.mouseClick(page.accept_button, Qt.MouseButton.LeftButton)
    assert session.accepted_docking is None
    page.acceptance_reason.setText("client's tolerance")
    assert page.accept_button.isEnabled()
    assert "despite FAIL" in page.accept_button.text()
    qtbot.mouseClick(page.accept_button, Qt.MouseButton.LeftButton)
    accepted = session.accepted_docking
    assert accepted is not None
    assert accepted.acceptance_note == "client's tolerance"
    entry = next(e for e in session.state.log if e.action == "accept failing docking")
    assert "client's tolerance" in entry.detail
    assert "Check points FAIL" in entry.detail
    assert "client's tolerance" in page.verdict.text()


def test_a_fixed_check_tolerance_is_stored_with_the_docking(make_page, qtbot):
    session = site(2, check_off_mm=30.0)
    page = make_page(session)
    page.role_boxes["8"].setCurrentText("check")
    page.check_fixed.setChecked(True)
    page.check_fixed_mm.setValue(50.0)
    qtbot.mouseClick(page.compute_button, Qt.MouseButton.LeftButton)
    record = session.state.dockings[page.current_docking_id]
    assert record.settings.tolerance().kind == "fixed"
    assert record.settings.check_fixed_mm == 50.0
    assert page.verdict.property("status") == "good", page.verdict.text()
    assert "PASS" in page.verdict.text()


def test_a_wrong_id_is_proposed_and_fixed_with_one_click(make_page, qtbot):
    session = site(3, wrong_mark=3)
    page = make_page(session)
    qtbot.mouseClick(page.compute_button, Qt.MouseButton.LeftButton)
    assert page.verdict.property("status") == "bad"
    assert "Measured 3 fits control point 9 within" in page.proposal_text.text()
    button = page.proposal_buttons[0]
    assert button.isVisible()
    assert "3 → 9" in button.text()
    qtbot.mouseClick(button, Qt.MouseButton.LeftButton)
    names = {pt.name for pt in session.state.points.values()}
    assert "9" in names
    assert "3" not in names
    assert any(e.action == "apply ID proposal" for e in session.state.log)
    # Computed again with the corrected ID: it passes.
    assert page.verdict.property("status") == "good"
    assert not page.proposal_buttons[0].isVisible()


def test_rotations_follow_the_projects_angle_unit(make_page, qtbot):
    """Issue 18: the page showed ″ whatever the project's unit, Review showed °."""
    session = site(2)
    session.units = DisplayUnits(angle="gon")
    page = make_page(session)
    qtbot.mouseClick(page.compute_button, Qt.MouseButton.LeftButton)
    rows = {page.parameters.item(r, 0).text(): r for r in range(page.parameters.rowCount())}
    rz = next(r for name, r in rows.items() if name.startswith("rZ") or name.startswith("rz"))
    assert page.parameters.item(rz, 1).text().endswith(" gon")
    assert page.parameters.item(rz, 2).text().endswith("″")
