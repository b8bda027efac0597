"""Saving onto a real full disk and a real read-only medium (issue 21, findings 1 and 2).

Each test mounts a small tmpfs of its own (root only: skipped, with the reason, where mounts
are not allowed) and unmounts it in a finalizer. The full-disk saves run in a subprocess,
because what went wrong before was the process dying with SIGSEGV at exit after the failed
save: the child must exit 0, and its stderr must be free of HDF5's close failures.
"""

from __future__ import annotations

import errno
import os
import pathlib
import subprocess
import sys
import uuid

import numpy as np
import pytest

from core.project import recovery, store
from core.project.errors import (
    ProjectSaveError,
    ReadOnlyProjectError,
    RecoveryError,
    is_hdf5_write_failure,
)
from core.project.lock import lock_path
from tests.core.project.fixtures import build_project

ROOT = pathlib.Path(__file__).resolve().parents[3]


def _mount(options: str, folder: pathlib.Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    result = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)],
        capture_output=True,
        text=True,
    )
    if result.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({result.stderr.strip() or 'not root'})")


def _unmount(folder: pathlib.Path) -> None:
    subprocess.run(["umount", "-l", str(folder)], capture_output=True)


@pytest.fixture
def small_disk(tmp_path):
    """A 400 kB tmpfs: room for one small project and a little more."""
    folder = tmp_path / f"disk-{uuid.uuid4().hex[:6]}"
    try:
        _mount("size=400k,mode=0777", folder)
        yield folder
    finally:
        _unmount(folder)


def remount_read_only(folder: pathlib.Path) -> None:
    result = subprocess.run(
        ["mount", "-o", "remount,ro", str(folder)], capture_output=True, text=True
    )
    if result.returncode != 0:
        pytest.skip(f"cannot remount read-only ({result.stderr.strip()})")


# The child: saves a small project, fills the disk to ``free`` bytes, changes the project
# and saves again; that save must be refused with a ProjectSaveError. ``guard`` names the
# guard left in place: "check" (the free-space check refuses) or "reserve" (the check is
# switched off, so the real ENOSPC comes from reserving the space).
CHILD = r"""
import os, sys
sys.path.insert(0, sys.argv[1])
import numpy as np
from core.project import store
from core.project.errors import ProjectSaveError
from tests.core.project.fixtures import build_project

folder, free, guard = sys.argv[2], int(sys.argv[3]), sys.argv[4]
path = os.path.join(folder, "site.fieldcal")
store.SAVE_MARGIN_BYTES = 0  # the first save must fit on the small disk
document = store.create_project(path, build_project(np.random.default_rng(1), revolutions=50))
with open(path, "rb") as f:
    before = f.read()
usage = os.statvfs(folder)
with open(os.path.join(folder, "filler"), "wb") as f:
    f.write(b"\0" * max(0, usage.f_bavail * usage.f_frsize - free))
if guard == "reserve":  # the check passes whatever is free; the reservation stays
    store.check_free_space = lambda state, path, mode: store.expected_save_bytes(state, mode)
document.project.set_metadata(notes="after the disk filled up")
try:
    document.save()
except ProjectSaveError as error:
    print("refused:", error.message)
    print("hint:", error.hint)
else:
    sys.exit("the save on a full disk was not refused")
document.close()
with open(path, "rb") as f:
    assert f.read() == before, "the project file changed"
print("files:", sorted(os.listdir(folder)))
"""


@pytest.mark.parametrize("free", [20_000, 50_000, 80_000])
@pytest.mark.parametrize("guard", ["check", "reserve"])
def test_a_save_onto_a_full_disk_is_refused_and_the_program_exits_cleanly(small_disk, guard, free):
    child = subprocess.run(
        [sys.executable, "-c", CHILD, str(ROOT), str(small_disk), str(free), guard],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert child.returncode == 0, f"exit {child.returncode}\n{child.stdout}\n{child.stderr}"
    assert "Can't close" not in child.stderr, child.stderr
    assert "Traceback" not in child.stderr, child.stderr
    out = child.stdout
    if guard == "check":
        assert "needs about" in out
        assert f"of free space in {small_disk}" in out
    else:
        assert "the disk is full" in out
    assert "another drive" in out
    # The original intact (checked in the child), no temporary and no lock left behind.
    assert "files: ['filler', 'site.fieldcal']" in out
    assert store.read_project_file(small_disk / "site.fieldcal").errors == ()


def test_a_lock_that_cannot_be_written_on_a_full_disk_is_not_left_behind(small_disk):
    failure = None
    with open(small_disk / "filler", "wb", buffering=0) as f:
        for _ in range(100):  # 100 × 10 kB: more than the disk holds
            try:
                f.write(b"\0" * 10_000)
            except OSError as error:
                failure = error.errno
                break
    assert failure == errno.ENOSPC
    path = small_disk / "new.fieldcal"
    project = build_project(np.random.default_rng(3), points=1, postures=1, revolutions=5)
    with pytest.raises(ProjectSaveError) as info:
        store.create_project(path, project)
    assert "disk is full" in info.value.message
    assert "another drive" in info.value.hint
    assert not lock_path(path).exists()
    assert sorted(p.name for p in small_disk.iterdir()) == ["filler"]


def test_hdf5_write_failures_are_recognized_by_their_text():
    seen = [
        RuntimeError(
            "Disable slist on flush dest failure failed (file write failed: time = …, "
            "errno = 28, error message = 'No space left on device')"
        ),
        RuntimeError("Unable to synchronously copy object (file write failed)"),
        OSError(errno.EROFS, "Read-only file system"),
    ]
    assert all(is_hdf5_write_failure(e) for e in seen)
    assert not is_hdf5_write_failure(RuntimeError("a programming error"))
    assert not is_hdf5_write_failure(TypeError("not registered"))


def test_an_h5py_runtime_error_during_a_save_becomes_a_project_error(tmp_path, monkeypatch):
    from core.project import schema

    path = tmp_path / "p.fieldcal"
    document = store.create_project(
        path, build_project(np.random.default_rng(4), points=1, postures=1, revolutions=5)
    )
    before = path.read_bytes()

    def fail(*args, **kwargs):
        raise RuntimeError(
            "Unable to synchronously copy object (file write failed: errno = 28, "
            "error message = 'No space left on device')"
        )

    monkeypatch.setattr(schema, "write_state", fail)
    document.project.set_metadata(notes="x")
    with pytest.raises(ProjectSaveError, match="disk is full"):
        document.save()
    document.close()
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.fieldcal"]


# ---------------------------------------------------------------------------- read-only media
@pytest.fixture
def read_only_disk(small_disk):
    """The small disk holding a saved project, then remounted read-only."""
    path = small_disk / "site.fieldcal"
    store.SAVE_MARGIN_BYTES, margin = 0, store.SAVE_MARGIN_BYTES
    try:
        store.create_project(
            path, build_project(np.random.default_rng(5), points=1, postures=1, revolutions=5)
        ).close()
    finally:
        store.SAVE_MARGIN_BYTES = margin
    remount_read_only(small_disk)
    return path


def test_new_project_onto_a_read_only_medium_is_a_project_error(read_only_disk):
    folder = read_only_disk.parent
    project = build_project(np.random.default_rng(6), points=1, postures=1, revolutions=5)
    with pytest.raises(ProjectSaveError) as info:
        store.create_project(folder / "new.fieldcal", project)
    assert "the disk is read-only" in info.value.message
    assert str(folder) in info.value.message
    assert "another drive" in info.value.hint


def test_save_as_onto_a_read_only_medium_is_a_project_error(read_only_disk, tmp_path):
    document = store.open_project(read_only_disk, read_only=True)
    with pytest.raises(ProjectSaveError, match="read-only"):
        document.save_as(read_only_disk.parent / "copy.fieldcal")
    # The document still works: a copy to a writable folder is saved.
    document.save_as(tmp_path / "copy.fieldcal")
    document.close()
    assert store.read_project_file(tmp_path / "copy.fieldcal").errors == ()


def test_a_project_on_a_read_only_medium_opens_read_only_and_refuses_saves(read_only_disk):
    document = store.open_project(read_only_disk)
    assert document.read_only
    assert "read-only" in document.read_only_reason
    with pytest.raises(ReadOnlyProjectError):
        document.save()
    document.close()


def test_writing_a_file_directly_onto_a_read_only_medium_is_a_project_error(read_only_disk):
    state = store.read_project_file(read_only_disk).state
    with pytest.raises(ProjectSaveError, match="read-only"):
        store.write_project_file(state, read_only_disk.parent / "autosave.fieldcal")


def test_a_recovery_folder_on_a_read_only_medium_is_a_recovery_error(read_only_disk):
    with pytest.raises(RecoveryError, match="read-only"):
        recovery.RecoverySession.start(read_only_disk.parent / "recovery")


def test_a_medium_that_turns_read_only_while_the_project_is_open(small_disk):
    path = small_disk / "site.fieldcal"
    store.SAVE_MARGIN_BYTES, margin = 0, store.SAVE_MARGIN_BYTES
    try:
        document = store.create_project(
            path, build_project(np.random.default_rng(8), points=1, postures=1, revolutions=5)
        )
        before = path.read_bytes()
        remount_read_only(small_disk)
        document.project.set_metadata(notes="x")
        with pytest.raises(ProjectSaveError, match="read-only"):
            document.save()
        document.close()  # the lock cannot be removed from a read-only disk: no error
    finally:
        store.SAVE_MARGIN_BYTES = margin
    assert path.read_bytes() == before
    assert os.path.exists(lock_path(path))  # it stays; it is stale once this process ends


def test_the_space_estimate_is_an_upper_bound_of_what_a_save_writes(tmp_path):
    project = build_project(np.random.default_rng(9), points=2, postures=2)
    path = tmp_path / "p.fieldcal"
    first_estimate = store.expected_save_bytes(project.snapshot())
    document = store.create_project(path, project)
    assert path.stat().st_size <= first_estimate
    # Saved again, its events are copied compressed from the file and count as stored.
    document.project.set_metadata(notes="again")
    second_estimate = store.expected_save_bytes(document.project.snapshot())
    document.save()
    assert path.stat().st_size <= second_estimate < first_estimate
    # An autosave only refers to events on disk.
    state = document.project.snapshot()
    assert store.expected_save_bytes(state, "reference") < second_estimate
    document.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.fieldcal", "p.fieldcal.bak"]
