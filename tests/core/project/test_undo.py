"""Undo restores an earlier state's records; the log and the id counters only move on."""

from dataclasses import replace

import pytest

from core.capture.events import EventBlock, empty_events
from core.errors import InputError
from core.project import Metadata, Project
from core.scenes.seed000 import seed000_array, seed000_transmitter
from core.station.probe import ProbeCalibration


def test_restore_brings_records_back_and_keeps_the_log():
    project = Project.new(Metadata(project_name="Hall 4"))
    project.add_transmitter(seed000_transmitter(), "entered")
    before = project.snapshot()
    point = project.add_point("CP1")
    project.remove_point(point.id)
    assert point.id not in project.state.points
    log_length = len(project.state.log)
    project.restore(before, "remove point CP1 and add point CP1")
    assert project.state.points == before.points
    assert len(project.state.log) == log_length + 1
    assert project.state.log[-1].action == "undo"
    assert "remove point" in project.state.log[-1].detail
    # A new point after the undo gets a fresh id, never the undone one.
    again = project.add_point("CP2")
    assert again.id != point.id
    assert project.dirty


def test_restore_refuses_another_project():
    a = Project.new(Metadata(project_name="A"))
    b = Project.new(Metadata(project_name="B"))
    b.add_array(seed000_array())
    with pytest.raises(InputError, match="same project"):
        a.restore(b.snapshot(), "nothing")


def _posture(project, tx_id, array_id):
    return project.new_posture(
        transmitter_id=tx_id, array_id=array_id, events=EventBlock(empty_events(3), 1e8)
    )


def test_calibration_postures_are_kept_before_a_calibration_exists():
    project = Project.new(Metadata(project_name="Hall 4"))
    tx = project.add_transmitter(seed000_transmitter(), "entered")
    array = project.add_array(seed000_array())
    posture = _posture(project, tx.id, array.id)
    record = project.set_calibration_postures(array.id, [posture])
    assert [p.id for p in record.calibration_postures] == [posture.id]
    assert project.state.log[-1].action == "keep calibration postures"
    # Postures come one at a time: the kept ones stay, a new one joins them.
    second = _posture(project, tx.id, array.id)
    record = project.set_calibration_postures(array.id, [*record.calibration_postures, second])
    assert [p.id for p in record.calibration_postures] == [posture.id, second.id]
    # The same raw events cannot join twice.
    with pytest.raises(InputError, match="already"):
        project.set_calibration_postures(
            array.id, [*record.calibration_postures, replace(second, id="posture-9999")]
        )
    # Accepting a calibration solved from the kept postures keeps those same postures.
    calibration = ProbeCalibration.__new__(ProbeCalibration)  # the model keeps it as given
    accepted = project.set_probe_calibration(array.id, calibration, record.calibration_postures)
    assert [p.id for p in accepted.calibration_postures] == [posture.id, second.id]
    cleared = project.clear_probe_calibration(array.id)
    assert cleared.calibration_postures == ()
    assert cleared.array is array.array
