"""Schema versions: an older file is migrated in memory and kept; a newer one never written.

Two kinds of test. A real schema-1 file (``tests/data/projects/schema1-2points.fieldcal``,
written by FieldCal at commit 1e01c30, before records were packed) must open, review, re-solve
to its stored results and save in the current schema. And the machinery is tested as a
future version will use it: the program is made to be at the next schema, whose one change
is that the log moved from ``/activity`` (the current schema, in this test) to ``/log``.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from core.project import schema, store
from core.project.codecs import PACK_ATTR
from core.project.errors import UnsupportedSchemaError
from core.project.review import ProjectReview
from tests.core.project.fixtures import assert_same, assert_same_state, build_project

SCHEMA_1_FILE = Path(__file__).parents[2] / "data" / "projects" / "schema1-2points.fieldcal"
OLD = schema.SCHEMA_VERSION  # the made-up older schema of the machinery tests
NEW = OLD + 1


def test_a_real_schema_1_file_opens_re_solves_and_saves_in_the_current_schema(tmp_path):
    path = tmp_path / "site.fieldcal"
    path.write_bytes(SCHEMA_1_FILE.read_bytes())
    original = path.read_bytes()
    with h5py.File(path, "r") as f:  # the fixture really is the old layout
        assert f.attrs["schema_version"] == 1
        posture = f[f"points/{next(iter(f['points']))}/postures/0"]
        assert sorted(posture) == ["averaged", "events", "resection", "settings"]
    assert ProjectReview.open(path).check_reproducible() == ()
    document = store.open_project(path)
    assert document.migrated_from == 1
    assert sum(len(p.postures) for p in document.project.state.points.values()) == 4
    document.project.set_metadata(notes="saved in the current schema")
    state = document.project.state
    report = document.save()
    document.close()
    assert path.with_name("site.fieldcal.schema1.bak").read_bytes() == original
    assert report.backup == path.with_name("site.fieldcal.schema1.bak")
    loaded = store.read_project_file(path, deep=True)
    assert loaded.problems == ()
    assert loaded.header.schema_version == schema.SCHEMA_VERSION
    assert_same_state(state, loaded.state)
    with h5py.File(path, "r") as f:
        posture = f[f"points/{next(iter(f['points']))}/postures/0"]
        assert list(posture) == ["events"]
        assert PACK_ATTR in posture.attrs


def migrate_to_new(source: h5py.File, target: h5py.File) -> None:
    schema.copy_for_migration(source, target)
    target.move("activity", "log")


@pytest.fixture
def older_file(tmp_path, monkeypatch):
    """A file in this test's older schema (the current one), with the program one newer."""
    project = build_project(np.random.default_rng(21), points=2, postures=2)
    path = tmp_path / "old.fieldcal"
    store.create_project(path, project).close()
    with h5py.File(path, "r+", locking=False) as f:
        f.move("log", "activity")
    monkeypatch.setattr(schema, "SCHEMA_VERSION", NEW)
    monkeypatch.setitem(schema.MIGRATIONS, OLD, migrate_to_new)
    return path, project.snapshot()


def test_an_older_file_is_migrated_in_memory_and_left_untouched(older_file):
    path, state = older_file
    original = path.read_bytes()
    document = store.open_project(path)
    assert document.migrated_from == OLD
    assert any(f"older project format {OLD}" in n and "unchanged" in n for n in document.notices)
    assert_same_state(state, document.project.state)  # the log came back from /activity
    for raw in document.project.state.raw_event_blocks().values():
        assert raw.load().events.shape == (raw.count,)  # read from the original file
    assert path.read_bytes() == original
    document.close()


def test_saving_a_migrated_file_keeps_the_original_beside_it(older_file):
    path, state = older_file
    original = path.read_bytes()
    document = store.open_project(path)
    document.project.set_metadata(notes="after migration")
    report = document.save()
    kept = path.with_name(f"old.fieldcal.schema{OLD}.bak")
    assert report.backup == kept
    assert kept.read_bytes() == original
    loaded = store.read_project_file(path, deep=True)
    assert loaded.problems == ()
    assert loaded.header.schema_version == NEW
    assert loaded.migrated_from is None
    kept.unlink()  # the new file holds its own raw events
    for block_id, raw in state.raw_event_blocks().items():
        events = loaded.state.raw_event_blocks()[block_id].load().events
        assert events.tobytes() == raw.load().events.tobytes()
    # A second save makes an ordinary backup and leaves no second migration copy.
    document.project.set_metadata(notes="again")
    assert document.save().backup == store.backup_path(path)
    assert not kept.exists()
    document.close()


def test_a_migrated_file_can_be_reviewed(older_file):
    path, state = older_file
    review = ProjectReview.open(path)
    assert len(review.summary.log) == len(state.log)
    posture = next(iter(state.points.values())).postures[0]
    assert_same(posture.resection, review.posture(posture.id).resection)
    assert review.events(posture.id).events.tobytes() == posture.events.load().events.tobytes()


def test_a_file_too_old_for_any_migration_is_refused_clearly(older_file, monkeypatch):
    path, _ = older_file
    monkeypatch.delitem(schema.MIGRATIONS, OLD)
    with pytest.raises(UnsupportedSchemaError, match=f"format {OLD}") as info:
        store.open_project(path)
    assert "intermediate" in info.value.hint
