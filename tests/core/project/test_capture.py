"""From a live capture to the project file and back: what the crew captured is what a later
review re-solves, gaps the transport noted included."""

from __future__ import annotations

import numpy as np

from core.capture import PostureCapture
from core.project import model, records, store
from core.project.review import ProjectReview
from core.project.solve import solve_capture, solve_probe_calibration
from core.project.spool import EventSpool
from core.scenes.seed000 import (
    seed000_array,
    seed000_nest_postures,
    seed000_transmitter,
    simulate_sweep_events,
)
from tests.core.project.fixtures import assert_same, build_project


def test_a_live_capture_is_stored_and_re_solved_with_the_gaps_it_noted(tmp_path, monkeypatch):
    # Spooled in several records (as an hour's capture is), read back whole.
    monkeypatch.setattr(model, "SPOOL_RECORD_EVENTS", 100)
    rng = np.random.default_rng(31)
    spool = EventSpool.create(tmp_path / "session.spool")
    project = model.Project.new(records.Metadata("Capture"), spool=spool)
    tx = project.add_transmitter(seed000_transmitter(), "factory file")
    array = project.add_array(seed000_array(), receiver_ids=(3, 4, 5, 6, 7, 8))
    point = project.add_point("N1")
    _, poses = seed000_nest_postures()
    events = simulate_sweep_events(
        tx.transmitter,
        poses[0].apply(array.array.positions),
        rng,
        revolutions=120,
        receiver_ids=array.receiver_ids,
        blocked={2: (1.5, 1.8)},
    )
    capture = PostureCapture(array.receiver_ids, 100e6, duration_s=2.0)
    for chunk in np.array_split(events, 30):  # as the reader thread hands them over
        capture.add(chunk)
    capture.note_gap(1.5, 1.8)  # the cable was pulled for a moment
    block, solution = solve_capture(capture, tx, array, records.SolveSettings())
    assert solution.settings.averaging["noted_gaps"] == ((1.5, 1.8),)
    assert_same(capture.result().angles, solution.averaged.angles)
    posture = project.add_posture(
        point.id,
        transmitter_id=tx.id,
        array_id=array.id,
        events=block,
        settings=solution.settings,
        averaged=solution.averaged,
        resection=solution.resection,
    )
    assert posture.events.location.path == str(spool.path)  # raw events left RAM
    assert len(posture.events.location.segments) > 1
    np.testing.assert_array_equal(posture.events.load().events, capture.events)
    path = tmp_path / "capture.fieldcal"
    store.create_project(path, project).close()
    review = ProjectReview.open(path)
    again = review.resolve_posture(posture.id)
    assert_same(solution.averaged, again.averaged, rtol=1e-12)
    assert_same(solution.resection, again.resection, rtol=1e-12)
    assert review.check_reproducible() == ()
    spool.close()


def test_an_accepted_probe_re_calibration_reaches_the_file_on_save(tmp_path):
    project = build_project(np.random.default_rng(5), points=1, postures=1)
    path = tmp_path / "probe.fieldcal"
    document = store.create_project(path, project)
    array_id = next(iter(project.state.arrays))
    before = project.state.arrays[array_id].probe_calibration
    unweighted = solve_probe_calibration(project.state, array_id, {"weighted": False})
    assert not unweighted.weighted
    project.replace_probe_calibration(array_id, unweighted, {"weighted": False})
    assert store.read_project_file(path).state.arrays[array_id].probe_calibration.weighted
    document.save()
    stored = store.read_project_file(path).state.arrays[array_id]
    assert not stored.probe_calibration.weighted
    assert dict(stored.calibration_options) == {"weighted": False}
    assert before.weighted
    assert ProjectReview.open(path).check_reproducible() == ()
    document.close()
