"""Autosave and crash recovery: a session killed mid-work is offered back with its captures."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from core.project import store
from core.project.errors import RecoveryError
from core.project.rawevents import InSpool
from core.project.recovery import (
    SESSION_FILE,
    RecoverySession,
    discard,
    find_recoverable,
    recover,
)
from tests.core.project.fixtures import assert_same, build_project, raw_block

ROOT = pathlib.Path(__file__).resolve().parents[3]

# A session that captures, autosaves, captures once more, then dies without cleaning up.
CRASHING_SESSION = r"""
import os, sys
sys.path.insert(0, sys.argv[1])
import numpy as np
from core.project.recovery import RecoverySession
from tests.core.project.fixtures import build_project, raw_block

session = RecoverySession.start(sys.argv[2], project_path=sys.argv[3])
project = build_project(np.random.default_rng(4), points=2, postures=2, spool=session.spool)
session.autosave(project.snapshot())
state = project.state
late = raw_block(np.random.default_rng(99), revolutions=30)
writer = session.spool.begin(late.tick_hz, "late capture")
writer.append(late.events[:100])
writer.append(late.events[100:])
writer.finish()
half = session.spool.begin(late.tick_hz, "interrupted capture")
half.append(late.events[:50])
os._exit(3)  # a crash: nothing is closed, nothing is cleaned up
"""


def pretend_the_program_ended(directory: pathlib.Path) -> None:
    """Rewrite a session's owner as a process that has exited."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    info = json.loads((directory / SESSION_FILE).read_text())
    info["owner"]["pid"] = dead.pid
    (directory / SESSION_FILE).write_text(json.dumps(info))


@pytest.fixture
def crashed(tmp_path):
    root = tmp_path / "recovery"
    project_path = tmp_path / "site.fieldcal"
    run = subprocess.run(
        [sys.executable, "-c", CRASHING_SESSION, str(ROOT), str(root), str(project_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert run.returncode == 3, run.stderr
    return root, project_path


def test_a_crashed_session_is_offered_and_recovers_everything_captured(crashed, tmp_path):
    root, project_path = crashed
    offers = find_recoverable(root)
    assert len(offers) == 1
    offer = offers[0]
    assert offer.has_autosave
    assert offer.info.project_path == str(project_path)
    assert "Hall 3" in offer.describe()
    # Four calibration postures, four postures and the late capture; not the torn one.
    assert offer.spool_blocks == 9

    recovered = recover(offer, user="day shift")
    expected = build_project(np.random.default_rng(4), points=2, postures=2).snapshot()
    state = recovered.project.state
    assert [p.name for p in state.points.values()] == ["N1", "N2"]
    for (_, mine), (_, theirs) in zip(state.postures(), expected.postures(), strict=True):
        assert isinstance(mine.events.location, InSpool)
        assert mine.events.load().events.tobytes() == theirs.events.load().events.tobytes()
        assert_same(mine.resection, theirs.resection)
    assert recovered.project.dirty
    assert state.log[-1].action == "recover after crash"
    assert state.log[-1].user == "day shift"
    assert recovered.project_path == project_path
    # The capture made after the last autosave is offered as an orphan, intact.
    (orphan,) = recovered.orphans
    assert orphan.source == "late capture"
    late = raw_block(np.random.default_rng(99), revolutions=30)
    assert orphan.load().events.tobytes() == late.events.tobytes()

    # The recovered session now belongs to this process: not offered again while it runs.
    assert find_recoverable(root) == []
    document = store.create_project(project_path, recovered.project)
    assert not recovered.project.dirty
    recovered.session.close()
    assert not offer.directory.exists()
    reopened = store.read_project_file(project_path, deep=True)
    assert reopened.problems == ()
    document.close()


def test_new_captures_after_recovery_go_on_in_the_same_spool(crashed):
    root, _ = crashed
    recovered = recover(find_recoverable(root)[0])
    project = recovered.project
    point = next(iter(project.state.points.values()))
    posture = project.add_posture(
        point.id,
        transmitter_id=next(iter(project.state.transmitters)),
        array_id=next(iter(project.state.arrays)),
        events=raw_block(np.random.default_rng(5)),
    )
    assert posture.events.location.path == str(recovered.session.spool.path)
    assert posture.events.load().events.shape == (posture.events.count,)
    recovered.session.autosave(project.snapshot())
    recovered.session.close(discard=False)
    assert find_recoverable(root) == []  # this process still runs: not a crash
    pretend_the_program_ended(recovered.session.directory)
    # Offered again at the next start, with the new posture in its autosave.
    again = recover(find_recoverable(root)[0])
    assert again.project.state.find_posture(posture.id)[1].events.count == posture.events.count


def test_a_live_session_is_never_offered_and_a_clean_exit_leaves_nothing(tmp_path):
    session = RecoverySession.start(tmp_path / "recovery")
    project = build_project(np.random.default_rng(6), points=1, postures=1, spool=session.spool)
    session.autosave(project.snapshot())
    assert find_recoverable(tmp_path / "recovery") == []
    session.close()
    assert list((tmp_path / "recovery").iterdir()) == []


def test_autosave_only_when_changed_and_due(tmp_path):
    session = RecoverySession.start(tmp_path / "recovery")
    project = build_project(np.random.default_rng(6), points=1, postures=1, spool=session.spool)
    assert session.autosave_if_due(project, interval_s=3600) is None  # not due yet
    assert session.autosave_if_due(project, interval_s=0) is not None
    assert session.autosave_if_due(project, interval_s=0) is None  # nothing changed
    project.add_point("N9")
    report = session.autosave_if_due(project, interval_s=0)
    assert report is not None
    assert report.seconds < 60
    loaded = store.read_project_file(session.autosave_path)
    assert loaded.header.file_role == "autosave"
    assert "N9" in [p.name for p in loaded.state.points.values()]
    session.close()


def test_the_autosave_refers_to_the_spool_instead_of_copying_it(tmp_path):
    session = RecoverySession.start(tmp_path / "recovery")
    project = build_project(
        np.random.default_rng(6), points=2, postures=2, revolutions=3000, spool=session.spool
    )
    session.autosave(project.snapshot())
    assert session.autosave_path.stat().st_size < session.spool.size / 10
    session.close()


def test_discarding_a_crashed_session(crashed):
    root, _ = crashed
    offer = find_recoverable(root)[0]
    discard(offer)
    assert find_recoverable(root) == []
    with pytest.raises(RecoveryError):
        recover(offer)
