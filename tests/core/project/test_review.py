"""Review: the summary reads no posture and no raw event; postures and events on demand."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from core.project import codecs, records, store
from core.project.codecs import PACK_ATTR
from core.project.errors import ProjectFileError
from core.project.review import ProjectReview
from tests.core.project.fixtures import assert_same, build_project, edit_pack


@pytest.fixture
def saved(tmp_path):
    project = build_project(np.random.default_rng(9), points=3, postures=3)
    path = tmp_path / "review.fieldcal"
    store.create_project(path, project).close()
    return path, project.snapshot()


def test_the_summary_lists_everything_without_reading_postures_or_events(saved, monkeypatch):
    path, state = saved
    visited = []
    real = codecs.Reader._child

    def spy(self, pid, ppath, name):
        visited.append(f"{ppath.rstrip('/')}/{name}")
        return real(self, pid, ppath, name)

    monkeypatch.setattr(codecs.Reader, "_child", spy)
    summary = ProjectReview.open(path).summary
    assert not [v for v in visited if v.startswith(("/points", "/events"))], visited
    assert summary.metadata == state.metadata
    assert [p.name for p in summary.points] == ["N1", "N2", "N3"]
    assert [p.posture_count for p in summary.points] == [3, 3, 3]
    assert summary.event_count == state.event_count
    assert len(summary.postures) == 9 + 4  # and the four probe-calibration postures
    assert [r.owner_kind for r in summary.postures].count("calibration") == 4
    assert len(summary.log) == len(state.log)
    assert summary.locked_by is None
    assert summary.problems == ()
    first = next(iter(state.points.values())).postures[0]
    row = summary.postures_of(next(iter(state.points)))[0]
    assert (row.posture_id, row.owner_name, row.label) == (first.id, "N1", "posture 1")
    np.testing.assert_array_equal([row.probe_x, row.probe_y, row.probe_z], first.resection.probe)
    np.testing.assert_allclose(
        [row.probe_sx, row.probe_sy, row.probe_sz], first.resection.probe_std, rtol=0, atol=0
    )
    assert summary.bytes_per_event > 0


def test_postures_and_events_on_demand_are_the_stored_ones(saved):
    path, state = saved
    review = ProjectReview.open(path)
    for _, posture in state.postures():
        assert_same(posture, review.posture(posture.id))
        assert review.events(posture.id).events.tobytes() == posture.events.load().events.tobytes()
    with pytest.raises(ProjectFileError, match="no posture"):
        review.posture("posture-9999")


def test_a_review_notices_when_the_file_was_saved_meanwhile(saved):
    path, state = saved
    review = ProjectReview.open(path)
    document = store.open_project(path)
    document.project.set_metadata(notes="changed")
    document.save()
    document.close()
    posture_id = next(iter(state.points.values())).postures[0].id
    with pytest.raises(ProjectFileError, match="changed since this review was opened"):
        review.events(posture_id)
    assert ProjectReview.open(path).summary.metadata.notes == "changed"


def test_a_missing_catalog_is_rebuilt_from_the_postures(saved):
    path, _ = saved
    with h5py.File(path, "r+", locking=False) as f:
        del f["catalog"]
    summary = ProjectReview.open(path).summary
    assert len(summary.postures) == 9 + 4
    assert any("catalog" in p.location for p in summary.problems)
    assert all(p.severity == "warning" for p in summary.problems)


def test_full_check_finds_what_the_quick_open_does_not_read(saved):
    path, state = saved
    assert ProjectReview.open(path).full_check() == ()
    block = next(iter(state.raw_event_blocks()))
    with h5py.File(path, "r", locking=False) as f:
        offset = f[f"events/{block}"].id.get_chunk_info(0).byte_offset
    data = bytearray(path.read_bytes())
    data[offset + 10] ^= 0x01
    path.write_bytes(bytes(data))
    review = ProjectReview.open(path)  # the summary does not read events: still opens
    assert review.summary.problems == ()
    assert [p.location for p in review.full_check()] == [f"/events/{block}"]


def test_a_docking_re_solved_from_the_file_reproduces_the_stored_one(saved):
    path, state = saved
    review = ProjectReview.open(path)
    (docking,) = review.summary.dockings
    stored = state.dockings[docking.id]
    assert_same(stored, docking)
    assert_same(stored.estimate, review.resolve_docking(docking.id), rtol=1e-12)
    # Other settings give another answer, and the file is not touched.
    before = path.read_bytes()
    rigid = review.resolve_docking(docking.id, records.DockingSettings(scale=False))
    assert rigid.scale == 1.0
    assert docking.estimate.scale != 1.0
    assert rigid.redundancy == docking.estimate.redundancy + 1
    assert path.read_bytes() == before
    cps = review.record("control_points", docking.control_points_id)
    assert (cps.source_file, cps.source_sha256) == ("site_survey.gsi", "cd" * 32)
    assert docking.estimate.check.ids == ("CP6",)


def test_an_accepted_re_solve_changes_the_stored_docking_only_when_saved(saved):
    path, _ = saved
    document = store.open_project(path)
    docking_id = next(iter(document.project.state.dockings))
    review = ProjectReview.open(path)
    settings = records.DockingSettings(scale=False)
    rigid = review.resolve_docking(docking_id, settings)
    document.project.replace_docking_solution(docking_id, settings=settings, estimate=rigid)
    assert ProjectReview.open(path).record("dockings", docking_id).settings.scale is True
    document.save()
    document.close()
    saved_again = ProjectReview.open(path).record("dockings", docking_id)
    assert saved_again.settings.scale is False
    assert_same(rigid, saved_again.estimate)
    assert (
        store.read_project_file(store.backup_path(path)).state.dockings[docking_id].settings.scale
        is True
    )


def test_a_network_re_solved_from_the_file_reproduces_the_stored_calibration(saved):
    path, state = saved
    review = ProjectReview.open(path)
    (network,) = review.summary.networks
    assert_same(state.networks[network.id], network)
    assert network.calibration.redundancy > 0
    assert_same(network.calibration, review.resolve_network(network.id), rtol=1e-12)
    paper = review.resolve_network(network.id, records.NetworkSettings({"form": "paper"}))
    assert paper.form == "paper"
    assert not np.array_equal(paper.receivers, network.calibration.receivers)


def test_everything_re_solved_from_the_stored_raw_events_gives_the_stored_results(saved):
    """The issue's reproducibility promise, for every kind of result the file holds."""
    path, state = saved
    review = ProjectReview.open(path)
    assert review.check_reproducible() == ()
    # The same code on the same numbers: equal to rounding (1e-12), field by field.
    for _, posture in state.postures():
        again = review.resolve_posture(posture.id)
        assert_same(posture.averaged, again.averaged, rtol=1e-12)
        assert_same(posture.resection, again.resection, rtol=1e-12)
    for point in state.points.values():
        assert_same(point.estimate, review.resolve_point(point.id), rtol=1e-12)
    array = next(iter(state.arrays.values()))
    assert array.calibration_array is not None  # calibration postures used the old geometry
    assert_same(array.probe_calibration, review.resolve_probe_calibration(array.id), rtol=1e-12)


def test_re_solving_with_other_settings_changes_results_not_the_file(saved):
    path, state = saved
    before = path.read_bytes()
    review = ProjectReview.open(path)
    posture = next(iter(state.points.values())).postures[0]
    fixed = records.SolveSettings(
        sigma_source="fixed", sigma=5e-5, averaging={"min_revolutions": 5}
    )
    again = review.resolve_posture(posture.id, fixed)
    assert again.settings is fixed
    np.testing.assert_allclose(again.resection.sigma, 5e-5)
    assert not np.array_equal(again.resection.covariance, posture.resection.covariance)
    paper = review.resolve_posture(
        posture.id, records.SolveSettings(method="paper", averaging={"min_revolutions": 5})
    )
    assert paper.resection.method == "paper"
    assert path.read_bytes() == before
    assert review.check_reproducible() == ()


def test_a_result_that_no_longer_matches_its_raw_events_is_reported(saved):
    path, state = saved
    point = next(iter(state.points.values()))
    with h5py.File(path, "r+", locking=False) as f:
        posture = f[f"points/{point.id}/postures/0"]
        translation = posture.attrs[PACK_ATTR]["resection/translation"]
        edit_pack(posture, "resection/translation", translation + np.array([0.5, 0.0, 0.0]))
    differences = ProjectReview.open(path).check_reproducible()
    # The tampered posture, and the point estimate combined from the stored postures.
    assert differences[0] == f"posture {point.postures[0].id}: translation differs"
    assert f"point {point.name}: point differs" in differences
    assert all(
        d.startswith((f"posture {point.postures[0].id}:", f"point {point.name}:"))
        for d in differences
    )
