"""The in-memory project: every change is logged, snapshots never change, and any sequence of
changes survives a save and an open unchanged."""

from __future__ import annotations

import tempfile
import threading
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.errors import InputError
from core.project import model, records, store
from core.project.spool import EventSpool
from tests.core.project.fixtures import assert_same_state, build_project, raw_block

OPERATIONS = st.lists(
    st.one_of(
        st.tuples(st.just("add point"), st.text(min_size=1, max_size=8)),
        st.tuples(st.just("rename point"), st.integers(0, 5), st.text(min_size=1, max_size=8)),
        st.tuples(st.just("remove point"), st.integers(0, 5)),
        st.tuples(st.just("add posture"), st.integers(0, 5), st.integers(1, 30)),
        st.tuples(st.just("exclude posture"), st.integers(0, 20), st.booleans()),
        st.tuples(st.just("remove posture"), st.integers(0, 20)),
        st.tuples(st.just("metadata"), st.text(max_size=30)),
        st.tuples(st.just("log"), st.text(max_size=30)),
    ),
    max_size=25,
)


def apply(project: model.Project, operation, rng) -> None:
    kind = operation[0]
    points = list(project.state.points.values())
    postures = [
        (owner, p) for owner, p in project.state.postures() if owner in project.state.points
    ]
    try:
        if kind == "add point":
            project.add_point(operation[1])
        elif kind == "rename point" and points:
            project.rename_point(points[operation[1] % len(points)].id, operation[2])
        elif kind == "remove point" and points:
            project.remove_point(points[operation[1] % len(points)].id)
        elif kind == "add posture" and points:
            project.add_posture(
                points[operation[1] % len(points)].id,
                transmitter_id=next(iter(project.state.transmitters)),
                array_id=next(iter(project.state.arrays)),
                events=raw_block(rng, revolutions=operation[2]),
            )
        elif kind == "exclude posture" and postures:
            owner, posture = postures[operation[1] % len(postures)]
            project.set_posture_excluded(owner, posture.id, operation[2])
        elif kind == "remove posture" and postures:
            owner, posture = postures[operation[1] % len(postures)]
            project.remove_posture(owner, posture.id)
        elif kind == "metadata":
            project.set_metadata(notes=operation[1])
        elif kind == "log":
            project.log("export report", "", operation[1])
    except InputError:
        pass  # a refused change (a duplicate or blank name) must leave the project as it was


@pytest.mark.slow
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(OPERATIONS, st.integers(0, 1000), st.booleans())
def test_any_sequence_of_changes_survives_save_and_open(operations, seed, spooled):
    rng = np.random.default_rng(seed)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        spool = EventSpool.create(folder / "s.spool") if spooled else None
        project = build_project(rng, points=1, postures=1, revolutions=10, spool=spool)
        document = store.create_project(folder / "p.fieldcal", project)
        for i, operation in enumerate(operations):
            before = project.snapshot()
            revision = project.revision
            apply(project, operation, rng)
            if project.revision != revision:
                assert project.revision == revision + 1
                assert len(project.state.log) == len(before.log) + 1
                assert project.dirty
            else:
                assert project.snapshot() is before
            if i % 7 == 3:
                document.save()
                assert not project.dirty
        document.save()
        document.close()
        loaded = store.read_project_file(folder / "p.fieldcal", deep=True)
        assert loaded.problems == ()
        assert_same_state(project.snapshot(), loaded.state)
        if spool is not None:
            spool.close()


def test_snapshots_are_immutable_and_changes_are_logged_with_who_and_when():
    project = build_project(np.random.default_rng(1), points=1, postures=1, user="alice")
    snapshot = project.snapshot()
    point = project.add_point("N9", description="corner")
    assert point.id not in snapshot.points
    assert point.id in project.state.points
    entry = project.state.log[-1]
    assert (entry.user, entry.action, entry.target, entry.detail) == (
        "alice",
        "add point",
        point.id,
        "N9",
    )
    assert entry.time_utc.endswith("Z")
    assert entry.host
    with pytest.raises(TypeError):
        snapshot.points["x"] = point  # a read-only mapping
    with pytest.raises(AttributeError):
        snapshot.metadata.site = "elsewhere"  # frozen


def test_ids_are_never_reused_even_after_deleting_and_reopening(tmp_path):
    project = build_project(np.random.default_rng(1), points=2, postures=1)
    last = list(project.state.points)[-1]
    project.remove_point(last)
    path = tmp_path / "p.fieldcal"
    store.create_project(path, project).close()
    document = store.open_project(path)
    new = document.project.add_point("N5")
    assert new.id != last
    assert int(new.id.split("-")[1]) > int(last.split("-")[1])
    document.close()


def test_refused_changes_say_why_and_change_nothing():
    project = build_project(np.random.default_rng(1), points=1, postures=1)
    before = project.snapshot()
    point = next(iter(before.points.values()))
    with pytest.raises(InputError, match="already a point named"):
        project.add_point(point.name)
    with pytest.raises(InputError, match="needs a name"):
        project.add_point("   ")
    with pytest.raises(InputError, match=r"used by \d+ posture"):
        project.remove_transmitter(next(iter(before.transmitters)))
    with pytest.raises(InputError, match="unknown transmitter"):
        project.add_posture(
            point.id,
            transmitter_id="tx-0404",
            array_id=next(iter(before.arrays)),
            events=raw_block(np.random.default_rng(2)),
        )
    with pytest.raises(InputError, match="already in the project"):
        project.add_posture(point.id, point.postures[0])
    assert project.snapshot() is before


def test_snapshots_taken_while_another_thread_changes_the_project_are_consistent(tmp_path):
    project = build_project(np.random.default_rng(3), points=1, postures=1)
    stop = threading.Event()

    def crew():
        for k in range(300):  # a busy crew, bounded so the project stays small
            if stop.is_set():
                return
            project.add_point(f"T{k}")
            stop.wait(0.002)

    worker = threading.Thread(target=crew)
    worker.start()
    try:
        for i in range(5):
            snapshot = project.snapshot()
            path = tmp_path / f"s{i}.fieldcal"
            store.write_project_file(snapshot, path)
            loaded = store.read_project_file(path).state
            assert_same_state(snapshot, loaded)
    finally:
        stop.set()
        worker.join()


def test_display_units_are_those_the_gui_knows():
    metadata = records.Metadata(length_unit="mm", angle_unit="gon")
    assert metadata.display_units.angle == "gon"
    with pytest.raises(InputError, match="angle unit"):
        records.Metadata(angle_unit="rad")  # core's unit, not one to show a crew
    with pytest.raises(InputError, match="length unit"):
        records.Metadata(length_unit="ft")
