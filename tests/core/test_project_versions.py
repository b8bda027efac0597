"""Schema versions: an older file is migrated in memory and kept; a newer one never written.

Schema 1 is FieldCal's first, so there is no real older file yet. The migration machinery is
tested as a future version will use it: the program is made to be at schema 2, whose one
change is that the log moved from ``/activity`` (schema 1 of this test) to ``/log``.
"""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from core.project import schema, store
from core.project.errors import UnsupportedSchemaError
from core.project.review import ProjectReview
from tests.core.project_fixtures import assert_same, assert_same_state, build_project


def migrate_1_to_2(source: h5py.File, target: h5py.File) -> None:
    schema.copy_for_migration(source, target)
    target.move("activity", "log")


@pytest.fixture
def schema_1_file(tmp_path, monkeypatch):
    """A file in this test's schema 1, with the program at schema 2."""
    project = build_project(np.random.default_rng(21), points=2, postures=2)
    path = tmp_path / "old.fieldcal"
    store.create_project(path, project).close()
    with h5py.File(path, "r+", locking=False) as f:
        f.move("log", "activity")
        f.attrs["schema_version"] = np.int64(1)
    monkeypatch.setattr(schema, "SCHEMA_VERSION", 2)
    monkeypatch.setitem(schema.MIGRATIONS, 1, migrate_1_to_2)
    return path, project.snapshot()


def test_an_older_file_is_migrated_in_memory_and_left_untouched(schema_1_file):
    path, state = schema_1_file
    original = path.read_bytes()
    document = store.open_project(path)
    assert document.migrated_from == 1
    assert any("older project format 1" in n and "unchanged" in n for n in document.notices)
    assert_same_state(state, document.project.state)  # the log came back from /activity
    for raw in document.project.state.raw_event_blocks().values():
        assert raw.load().events.shape == (raw.count,)  # read from the original file
    assert path.read_bytes() == original
    document.close()


def test_saving_a_migrated_file_keeps_the_original_beside_it(schema_1_file):
    path, state = schema_1_file
    original = path.read_bytes()
    document = store.open_project(path)
    document.project.set_metadata(notes="after migration")
    report = document.save()
    kept = path.with_name("old.fieldcal.schema1.bak")
    assert report.backup == kept
    assert kept.read_bytes() == original
    loaded = store.read_project_file(path, deep=True)
    assert loaded.problems == ()
    assert loaded.header.schema_version == 2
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


def test_a_migrated_file_can_be_reviewed(schema_1_file):
    path, state = schema_1_file
    review = ProjectReview.open(path)
    assert len(review.summary.log) == len(state.log)
    posture = next(iter(state.points.values())).postures[0]
    assert_same(posture.resection, review.posture(posture.id).resection)
    assert review.events(posture.id).events.tobytes() == posture.events.load().events.tobytes()


def test_a_file_too_old_for_any_migration_is_refused_clearly(schema_1_file, monkeypatch):
    path, _ = schema_1_file
    monkeypatch.delitem(schema.MIGRATIONS, 1)
    with pytest.raises(UnsupportedSchemaError, match="format 1") as info:
        store.open_project(path)
    assert "intermediate" in info.value.hint
