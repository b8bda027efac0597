"""A posture whose resection fails its global test is left out by default (issue 17): of its
point, and of the probe calibration, in the same step that adds it, so that the stored
calibration is what a re-solve of the saved file computes."""

from __future__ import annotations

import numpy as np
import pytest

from app.capture_flow import CapturedPosture, PostureCaptureRunner
from core.capture import PostureCapture
from core.instruments.files import TransmitterFile
from core.project import records
from core.project.solve import solve_capture, solve_probe_calibration
from core.scenes.seed000 import (
    seed000_array,
    seed000_nest_postures,
    seed000_transmitter,
    simulate_sweep_events,
)
from tests.app.main_window_fixtures import main_window, wait_idle  # noqa: F401

RECEIVER_IDS = (0, 1, 2, 3, 4, 5)


@pytest.fixture
def window(main_window):  # noqa: F811
    session = main_window.session
    session.new_project({"project_name": "Failed postures"})
    session.set_transmitter(TransmitterFile(seed000_transmitter()), source="factory file")
    session.set_array(seed000_array(), RECEIVER_IDS)
    return main_window


def captured_at(session, posture: int, seed: int, fail: bool = False) -> CapturedPosture:
    """A capture of the nest in one of 000's postures, solved as the GUI solves it; with
    ``fail`` solved with a stated σ of 1 ns of a revolution, which its residuals exceed."""
    tx, array = session.transmitter.transmitter, session.array.array
    _, poses = seed000_nest_postures()
    events = simulate_sweep_events(
        tx,
        poses[posture].apply(array.positions),
        np.random.default_rng(seed),
        revolutions=100,
        tick_hz=100e6,
        timing_jitter_s=10e-9,
        receiver_ids=RECEIVER_IDS,
    )
    capture = PostureCapture(RECEIVER_IDS, 100e6, duration_s=2.0)
    capture.add(events)
    captured = PostureCaptureRunner._solve(capture, tx, array, {})
    if not fail:
        assert not captured.failed_test
        return captured
    settings = records.SolveSettings(sigma_floor=1e-9, sigma_source="fixed", sigma=1e-9)
    transmitter = session.state.transmitters[session.transmitter.id]
    _, solution = solve_capture(capture, transmitter, session.array, settings)
    failed = CapturedPosture(
        captured.events, captured.averaged, solution.resection, None, captured.gates,
        captured.captured_utc, settings,
    )  # fmt: skip
    assert failed.failed_test
    return failed


def test_a_failed_calibration_posture_is_left_out_and_the_stored_calibration_re_solves(
    window, qtbot
):
    session, page = window.session, window.probe_page
    wait_idle(qtbot, window)
    for k in range(4):
        session.add_calibration_posture(captured_at(session, k, seed=10 + k))
        wait_idle(qtbot, window)
    good = session.calibration_draft
    assert good is not None
    assert good.posture_count == 4

    session.add_calibration_posture(captured_at(session, 0, seed=99, fail=True))
    wait_idle(qtbot, window)
    postures = session.array.calibration_postures
    assert [p.excluded for p in postures] == [False] * 4 + [True]
    draft = session.calibration_draft
    assert draft.posture_count == 4  # the failed posture is not in it
    np.testing.assert_allclose(draft.offset, good.offset, rtol=0, atol=1e-9)

    window.go_to(3)
    page.refresh()
    assert "left out" in page.table.item(4, 5).text()
    assert "accept" in page.table.item(3, 5).text()
    assert page.table.item(4, 5).toolTip()  # says what to do

    page.accept_button.click()
    wait_idle(qtbot, window)
    assert not window.errors, window.errors
    record = session.array
    stored = record.probe_calibration
    assert stored is not None
    assert stored.posture_count == 4
    # The exclusion is stored with the posture: the re-solve computes the same calibration.
    again = solve_probe_calibration(session.state, record.id)
    np.testing.assert_allclose(again.offset, stored.offset, rtol=0, atol=1e-9)
    np.testing.assert_allclose(again.covariance, stored.covariance, rtol=1e-9)


def test_a_failed_point_posture_is_added_excluded_in_the_same_step(window, qtbot):
    session = window.session
    session.add_point("N1")
    wait_idle(qtbot, window)
    point_id = next(iter(session.state.points))
    session.add_point_posture(point_id, captured_at(session, 1, seed=5, fail=True))
    wait_idle(qtbot, window)
    (posture,) = session.state.points[point_id].postures
    assert posture.excluded
    assert session.state.points[point_id].included == ()
    # Added and left out in one step: no separate "exclude" edit to undo (or to miss).
    actions = [action for _, action in session.history]
    assert "capture posture" in actions
    assert "exclude" not in " ".join(actions)
