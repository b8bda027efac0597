"""One solving path: a live capture is solved by the same core function, with the same
settings, as every later re-solve of the stored posture — also with a 1 GHz clock, whose
standard errors fall below the σ floor."""

from __future__ import annotations

import numpy as np

from app.capture_flow import CapturedPosture, PostureCaptureRunner, capture_settings
from app.session import _settings as session_settings
from core.capture import PostureCapture
from core.project import model, records, store
from core.project.review import ProjectReview
from core.project.solve import angle_sigmas, solve_capture
from core.scenes.seed000 import (
    seed000_array,
    seed000_nest_postures,
    seed000_transmitter,
    simulate_sweep_events,
)


def live_capture(tick_hz: float, jitter_s: float, seed: int = 3):
    rng = np.random.default_rng(seed)
    project = model.Project.new(records.Metadata("Clock"))
    tx = project.add_transmitter(seed000_transmitter(), "factory file")
    array = project.add_array(seed000_array(), receiver_ids=(3, 4, 5, 6, 7, 8))
    _, poses = seed000_nest_postures()
    events = simulate_sweep_events(
        tx.transmitter,
        poses[1].apply(array.array.positions),
        rng,
        revolutions=100,
        tick_hz=tick_hz,
        timing_jitter_s=jitter_s,
        receiver_ids=array.receiver_ids,
    )
    capture = PostureCapture(array.receiver_ids, tick_hz, duration_s=2.0)
    capture.add(events)
    captured = PostureCaptureRunner._solve(capture, tx.transmitter, array.array, {})
    return project, tx, array, capture, captured


def test_a_1_ghz_capture_is_stored_as_it_was_solved_and_re_solves_to_the_digit(tmp_path):
    project, tx, array, capture, captured = live_capture(1e9, 1e-9)
    assert isinstance(captured, CapturedPosture)
    assert captured.problem is None
    # The fast clock's standard errors fall below the floor: the floor changes the numbers.
    assert np.nanmin(captured.averaged.standard_errors) < captured.settings.sigma_floor
    floored = angle_sigmas(captured.averaged, captured.settings)
    assert np.nanmin(floored) == captured.settings.sigma_floor
    # What the session stores is what the capture was solved with.
    assert session_settings(captured) == captured.settings
    assert capture_settings(captured.averaged) == captured.settings
    # Core's capture path gives the same numbers bit for bit.
    _, solution = solve_capture(capture, tx, array, captured.settings)
    np.testing.assert_array_equal(solution.resection.translation, captured.resection.translation)
    assert solution.resection.variance_factor == captured.resection.variance_factor

    point = project.add_point("N1")
    posture = project.add_posture(
        point.id,
        transmitter_id=tx.id,
        array_id=array.id,
        events=captured.events,
        settings=session_settings(captured),
        averaged=captured.averaged,
        resection=captured.resection,
    )
    path = tmp_path / "clock.fieldcal"
    store.create_project(path, project).close()
    review = ProjectReview.open(path)
    again = review.resolve_posture(posture.id)
    assert again.resection.variance_factor == captured.resection.variance_factor
    np.testing.assert_array_equal(again.resection.covariance, captured.resection.covariance)
    assert review.check_reproducible() == ()
    stored = review.posture(posture.id)
    assert stored.settings.sigma_floor == records.CAPTURE_SIGMA_FLOOR
    assert stored.resection.global_test_passed == captured.resection.global_test_passed


def test_without_the_floor_the_same_capture_gives_other_numbers():
    """The floor is a setting that changes a number, so it must be (and is) stored."""
    _, tx, array, capture, captured = live_capture(1e9, 1e-9)
    unfloored = records.SolveSettings(sigma_floor=0.0)
    _, solution = solve_capture(capture, tx, array, unfloored)
    ratio = solution.resection.variance_factor / captured.resection.variance_factor
    assert ratio > 1.5


def test_a_posture_that_fails_its_global_test_says_why_and_what_to_do():
    _, tx, array, capture, captured = live_capture(100e6, 10e-9)
    assert captured.resection.global_test_passed
    assert captured.failure_text() == ""
    settings = records.SolveSettings(sigma_floor=1e-9, sigma_source="fixed", sigma=1e-9)
    _, solution = solve_capture(capture, tx, array, settings)
    failed = CapturedPosture(
        captured.events, captured.averaged, solution.resection, None, captured.gates,
        captured.captured_utc, settings,
    )  # fmt: skip
    assert failed.failed_test
    text = failed.failure_text()
    assert "failed its global test" in text
    assert "capture it again" in text
