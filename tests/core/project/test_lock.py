"""Lock files: who holds a project, stale locks taken over, other computers respected."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from dataclasses import asdict, replace

import numpy as np
import pytest

from core.project import store
from core.project.errors import ProjectLockedError
from core.project.lock import (
    LockOwner,
    ProjectLock,
    current_owner,
    is_stale,
    lock_path,
    process_start_time,
)
from core.project.review import ProjectReview
from tests.core.project.fixtures import build_project


@pytest.fixture
def saved(tmp_path):
    path = tmp_path / "locked.fieldcal"
    store.create_project(
        path, build_project(np.random.default_rng(2), points=1, postures=1)
    ).close()
    return path


def write_lock(path, owner: LockOwner) -> None:
    lock_path(path).write_text(json.dumps(asdict(owner)), encoding="utf-8")


@pytest.fixture
def other_process():
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    yield child
    child.kill()
    child.wait()


def test_a_project_open_in_another_live_program_is_locked_with_its_owner(saved, other_process):
    owner = replace(
        current_owner(),
        pid=other_process.pid,
        process_started=process_start_time(other_process.pid),
    )
    write_lock(saved, owner)
    with pytest.raises(ProjectLockedError) as info:
        store.open_project(saved)
    error = info.value
    assert error.owner == owner
    assert f"process {other_process.pid}" in error.message
    assert owner.user in error.message
    assert "read-only" in error.hint
    # It can still be looked at, and the review says who has it.
    document = store.open_project(saved, read_only=True)
    assert document.read_only
    assert ProjectReview.open(saved).summary.locked_by == owner
    assert lock_path(saved).exists()  # nobody touched the other program's lock


def test_a_lock_left_by_a_crashed_program_is_taken_over_and_logged(saved):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    owner = replace(current_owner(), pid=dead.pid, user="night shift")
    write_lock(saved, owner)
    assert is_stale(owner) is True
    document = store.open_project(saved)
    assert any("stale lock" in n and "night shift" in n for n in document.notices)
    assert document.project.state.log[-1].action == "take over stale lock"
    assert document.lock.held()
    document.close()
    assert not lock_path(saved).exists()


def test_a_reused_process_id_does_not_keep_a_lock_alive(saved, other_process):
    if not process_start_time(other_process.pid):
        pytest.skip("this system does not report process start times")
    owner = replace(current_owner(), pid=other_process.pid, process_started="1")
    assert is_stale(owner) is True
    write_lock(saved, owner)
    store.open_project(saved).close()


def test_a_lock_from_another_computer_is_respected_until_the_user_breaks_it(saved):
    owner = replace(current_owner(), host="laptop-7-" + socket.gethostname(), pid=1)
    write_lock(saved, owner)
    assert is_stale(owner) is None
    with pytest.raises(ProjectLockedError, match="laptop-7") as info:
        store.open_project(saved)
    assert "take over the lock" in info.value.hint
    document = store.open_project(saved, force_lock=True)
    assert document.lock.broke == owner
    document.close()


def test_an_unreadable_lock_is_someone_opening_unless_it_is_old(saved):
    lock_path(saved).write_text("", encoding="utf-8")
    with pytest.raises(ProjectLockedError, match="being opened"):
        store.open_project(saved)
    old = time.time() - 60
    os.utime(lock_path(saved), (old, old))
    store.open_project(saved).close()


def test_the_same_window_cannot_open_a_project_twice(saved):
    with store.open_project(saved), pytest.raises(ProjectLockedError, match="already open"):
        store.open_project(saved)


def test_release_never_removes_somebody_else_s_lock(saved):
    lock = ProjectLock.acquire(saved)
    other = replace(current_owner(), host="elsewhere", since_utc="2020-01-01T00:00:00.000Z")
    write_lock(saved, other)
    assert not lock.held()
    lock.release()
    assert lock_path(saved).exists()


@pytest.mark.parametrize("pid", ["1234", 1.5, 2**80, -7, True, None])
def test_a_lock_whose_pid_is_not_a_process_id_reads_as_damaged_not_a_crash(tmp_path, pid):
    """Issue 21 finding 7: a pid that is text, a float or 2⁸⁰ raised TypeError or
    OverflowError in the staleness check."""
    from core.project.lock import is_stale, lock_path, read_owner

    project = tmp_path / "site.fieldcal"
    owner = {
        "host": socket.gethostname(),
        "pid": pid,
        "process_started": "",
        "user": "someone",
        "program": "FieldCal",
        "since_utc": "2026-12-20T10:00:00Z",
    }
    lock_path(project).write_text(json.dumps(owner), encoding="utf-8")
    assert read_owner(project) is None
    owner["pid"] = os.getpid()
    lock_path(project).write_text(json.dumps(owner), encoding="utf-8")
    assert is_stale(read_owner(project)) is False
