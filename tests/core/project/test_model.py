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


# ---------------------------------------------------------------------------- instrument versions
def _measured_project(rng, revolutions=20):
    """Seed 000 as the app measures it: a probe calibration from the four Table 3 postures
    (the array then re-expressed by the calibration, as the app accepts it), one point from
    two postures, and a docking of that point with three more to control points."""
    from core.capture.events import EventBlock
    from core.docking.control_points import ControlPointSet
    from core.project.solve import solve_point, solve_posture
    from core.scenes.seed000 import (
        seed000_array,
        seed000_nest_postures,
        seed000_transmitter,
        simulate_sweep_events,
    )
    from core.station.probe import calibrate_probe

    tx, array = seed000_transmitter(), seed000_array(position_sigma=0.02)
    _, poses = seed000_nest_postures()
    project = model.Project.new(records.Metadata("versions"), user="tester")
    tx_record = project.add_transmitter(tx, "factory file")
    array_record = project.add_array(array)
    settings = records.SolveSettings(averaging={"min_revolutions": 5})

    def capture(pose, label):
        events = simulate_sweep_events(
            tx, pose.apply(array.positions), rng, revolutions=revolutions
        )
        block = EventBlock(events, 100e6, "simulator")
        current = project.state.arrays[array_record.id]
        solved = solve_posture(block, tx_record, current, settings)
        return project.new_posture(
            transmitter_id=tx_record.id,
            array_id=array_record.id,
            events=block,
            settings=settings,
            averaged=solved.averaged,
            resection=solved.resection,
            label=label,
        )

    nest = [capture(pose, f"nest {j + 1}") for j, pose in enumerate(poses)]
    calibration = calibrate_probe([p.resection for p in nest], tx=tx, array=array)
    project.set_probe_calibration(
        array_record.id, calibration, nest, calibrated_array=calibration.calibrated_array(array)
    )
    point = project.add_point("N1")
    for j in range(2):
        project.add_posture(point.id, capture(poses[j], f"posture {j + 1}"))
    project.set_point_estimate(point.id, solve_point(project.state, point.id))
    estimate = project.state.points[point.id].estimate
    others = np.array([[5000.0, 0, 0], [0, 5000.0, 0], [0, 0, 3000.0]]) + estimate.point
    coordinates = np.vstack([estimate.point, others])
    shift = np.array([1000.0, 2000.0, 3000.0])
    cov = np.broadcast_to(np.eye(3) * 0.25, (4, 3, 3))
    cps = project.add_control_points(
        ControlPointSet(("N1", "A", "B", "C"), coordinates + shift, covariance=cov)
    )
    source = ControlPointSet(("N1", "A", "B", "C"), coordinates, frame="tx", covariance=cov)
    project.add_docking(cps.id, source, point_ids={"N1": point.id}, label="accepted")
    return project


@pytest.fixture(scope="module")
def measured_project():
    return _measured_project(np.random.default_rng(18))


def test_an_instrument_edit_after_measuring_makes_a_new_version_and_outdates_its_results(
    measured_project,
):
    project = model.Project(measured_project.state, user="tester")
    old_tx = next(iter(project.state.transmitters.values()))
    before = project.state
    assert not before.outdated()
    changed = project.update_transmitter(old_tx.id, serial="TX-9")  # naming only: in place
    assert changed.id == old_tx.id
    assert not project.state.outdated()

    new = project.update_transmitter(old_tx.id, channel=3)
    state = project.state
    assert new.id != old_tx.id
    assert new.supersedes == old_tx.id
    assert new.version == 2
    assert state.transmitters[old_tx.id].channel == old_tx.channel  # nothing replaced in place
    assert state.current("transmitters") == (new,)
    # Every stored posture still names the exact transmitter it was solved with.
    for _, posture in state.postures():
        assert state.transmitters[posture.transmitter_id] is state.transmitters[old_tx.id]
    outdated = state.outdated()
    assert len(outdated.postures) == 6
    assert len(outdated.points) == 1
    assert len(outdated.calibrations) == 1
    assert len(outdated.dockings) == 1
    assert "6 postures" in outdated.describe()
    assert project.state.log[-1].action == "new transmitter version"
    with pytest.raises(InputError, match="old version"):
        project.update_transmitter(old_tx.id, channel=4)


def test_a_docking_records_its_instrument_versions_and_is_outdated_by_them(measured_project):
    project = model.Project(measured_project.state, user="tester")
    state = project.state
    (docking,) = state.dockings.values()
    tx_id, array_id = next(iter(state.transmitters)), next(iter(state.arrays))
    assert docking.instruments == tuple(sorted({tx_id, array_id}))
    # A docked point removed since: the docking still rests on the old transmitter.
    point_id = next(iter(docking.point_ids.values()))
    project.remove_point(point_id)
    assert not project.state.outdated().dockings
    project.update_transmitter(tx_id, channel=3)
    assert project.state.outdated().dockings == {docking.id}


def test_re_solving_with_an_equal_new_version_reproduces_every_stored_number(measured_project):
    project = model.Project(measured_project.state, user="tester")
    before = project.state
    old_tx = next(iter(before.transmitters.values()))
    # The same parameters entered again (what a retyped field used to do): a new version,
    # and re-solving with it gives back exactly what was stored.
    project.update_transmitter(old_tx.id, transmitter=old_tx.transmitter, source="entered")
    assert project.state.outdated()
    project.resolve_with_current_instruments()
    after = project.state
    assert not after.outdated()
    assert after.log[-1].action == "re-solve with new instruments"
    assert "postures" in after.log[-1].detail
    pairs = dict(before.postures())
    for _, posture in after.postures():
        old = next(p for _, p in before.postures() if p.id == posture.id)
        assert posture.transmitter_id != old.transmitter_id
        np.testing.assert_allclose(
            posture.resection.translation, old.resection.translation, rtol=0, atol=1e-9
        )
    assert pairs
    array_after, array_before = (next(iter(s.arrays.values())) for s in (after, before))
    np.testing.assert_allclose(
        array_after.probe_calibration.offset, array_before.probe_calibration.offset, atol=1e-9
    )
    point_after, point_before = (next(iter(s.points.values())) for s in (after, before))
    np.testing.assert_allclose(point_after.estimate.point, point_before.estimate.point, atol=1e-9)
    docking_after, docking_before = (next(iter(s.dockings.values())) for s in (after, before))
    np.testing.assert_allclose(
        docking_after.estimate.transform.translation,
        docking_before.estimate.transform.translation,
        atol=1e-6,
    )


def test_re_solving_with_changed_parameters_gives_what_solving_with_them_gives(measured_project):
    from dataclasses import replace as replace_record

    from core.project.solve import solve_posture

    project = model.Project(measured_project.state, user="tester")
    old_tx = next(iter(project.state.transmitters.values()))
    moved = replace_record(old_tx.transmitter, name="re-entered")
    normals = np.array(moved.normals, dtype=float)
    normals[1] = normals[1] + [2e-5, 0, 0]
    normals[1] /= np.linalg.norm(normals[1])
    moved = replace_record(moved, normals=normals)
    new = project.update_transmitter(old_tx.id, transmitter=moved)
    project.resolve_with_current_instruments()
    state = project.state
    point = next(iter(state.points.values()))
    posture = point.postures[0]
    array = state.arrays[posture.array_id]
    direct = solve_posture(posture.events, new, array, posture.settings)
    assert posture.transmitter_id == new.id
    np.testing.assert_allclose(
        posture.resection.translation, direct.resection.translation, rtol=0, atol=1e-9
    )
    with pytest.raises(InputError, match="Nothing"):
        project.resolve_with_current_instruments()


def test_a_new_instrument_version_survives_save_and_open(measured_project, tmp_path):
    project = model.Project(measured_project.state, user="tester")
    old_tx = next(iter(project.state.transmitters.values()))
    project.update_transmitter(old_tx.id, channel=2)
    path = tmp_path / "versions.fieldcal"
    store.create_project(path, project).close()
    document = store.open_project(path, read_only=True)
    state = document.project.state
    assert [t.version for t in state.transmitters.values()] == [1, 2]
    assert state.outdated().describe() == project.state.outdated().describe()
    array = next(iter(state.arrays.values()))
    assert array.calibration_transmitter_id == old_tx.id
    document.close()
