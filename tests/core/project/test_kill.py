"""A save killed at any moment leaves the complete old or the complete new project.

Two tests. The first kills a subprocess that saves one generation after another at random
moments, many times, and checks the file after every kill: it is either byte for byte the
file seen before, or a complete, valid newer generation. The second kills the save just
before and just after each of its file-system steps (flush, backup link, rename, folder
flush), so that every boundary is hit on every run, not only by chance.
"""

from __future__ import annotations

import os
import pathlib
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from core.project import store
from core.project.errors import FieldCalError
from core.project.lock import pid_alive
from tests.core.project.fixtures import build_project

ROOT = pathlib.Path(__file__).resolve().parents[3]

# The saving process: opens the project (taking over the lock its killed predecessor left),
# then saves generation after generation, each with one more point holding a fresh posture
# whose raw events are streamed from memory, and reports progress in a file.
CHILD = r"""
import os, signal, sys
sys.path.insert(0, sys.argv[1])
import numpy as np
from core.capture.events import EventBlock
from core.project import store
from tests.core.project.fixtures import raw_block

path, progress, first = sys.argv[2], sys.argv[3], int(sys.argv[4])
kill_at = sys.argv[5] if len(sys.argv) > 5 else ""
document = store.open_project(path)
state = document.project.state
tx_id, array_id = next(iter(state.transmitters)), next(iter(state.arrays))
rng = np.random.default_rng(first)
log = open(progress, "a", buffering=1)

if kill_at:
    name, number, when = kill_at.split(":")
    number = int(number)
    real = getattr(os, name)
    calls = [0]
    def step(*args, **kwargs):
        calls[0] += 1
        if calls[0] == number and when == "before":
            os.kill(os.getpid(), signal.SIGKILL)
        result = real(*args, **kwargs)
        if calls[0] == number and when == "after":
            os.kill(os.getpid(), signal.SIGKILL)
        return result

log.write("ready\n")
generation = first
while True:
    project = document.project
    project.set_metadata(notes=f"generation {generation}")
    point = project.add_point(f"G{generation}")
    project.add_posture(point.id, transmitter_id=tx_id, array_id=array_id,
                        events=raw_block(rng, revolutions=2000))
    log.write(f"saving {generation}\n")
    if kill_at:
        setattr(os, name, step)
    document.save()
    log.write(f"saved {generation}\n")
    if kill_at:
        break
    generation += 1
"""


def generation_of(path) -> tuple[int, store.LoadedFile]:
    """The generation a project file holds, after checking that it is complete and valid."""
    loaded = store.read_project_file(path, deep=True)
    assert loaded.errors == (), loaded.errors
    notes = loaded.state.metadata.notes
    generation = int(notes.split()[-1]) if notes.startswith("generation") else 0
    # Complete: every generation up to this one added its point, posture and raw events.
    names = {p.name for p in loaded.state.points.values()}
    assert {f"G{g}" for g in range(1, generation + 1)} <= names
    with h5py.File(path, "r", locking=False) as f:
        for block_id, raw in loaded.state.raw_event_blocks().items():
            assert f[f"events/{block_id}"].shape == (raw.count,)
    return generation, loaded


def start_child(path, progress, first, kill_at=""):
    progress.write_text("")
    args = [sys.executable, "-c", CHILD, str(ROOT), str(path), str(progress), str(first)]
    if kill_at:
        args.append(kill_at)
    return subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def wait_for(progress, word, child, timeout=60.0):
    deadline = time.monotonic() + timeout
    while word not in progress.read_text():
        if child.poll() is not None:
            raise AssertionError(f"the saving process died: {child.stderr.read().decode()}")
        if time.monotonic() > deadline:
            child.kill()
            raise AssertionError(f"the saving process never said {word!r}")
        time.sleep(0.005)


@pytest.fixture
def project_file(tmp_path):
    project = build_project(np.random.default_rng(5), points=2, postures=2, revolutions=2000)
    path = tmp_path / "killed.fieldcal"
    store.create_project(path, project).close()
    return path


@pytest.mark.slow
def test_random_kills_during_saving_never_leave_a_broken_file(project_file, tmp_path):
    path = project_file
    progress = tmp_path / "progress.txt"
    rng = np.random.default_rng(2024)
    generation, _ = generation_of(path)
    seen = path.read_bytes()
    outcomes = {"old": 0, "new": 0}
    kills = 20
    for _ in range(kills):
        child = start_child(path, progress, generation + 1)
        wait_for(progress, "ready", child)
        # Kill somewhere within the next few saves: any moment of a save is as likely.
        time.sleep(rng.uniform(0.0, 0.6))
        child.send_signal(signal.SIGKILL)
        child.wait()
        lines = progress.read_text().split()
        saving = [int(v) for k, v in zip(lines[1::2], lines[2::2], strict=False) if k == "saving"]
        saved = [int(v) for k, v in zip(lines[1::2], lines[2::2], strict=False) if k == "saved"]
        now, _ = generation_of(path)
        if now == generation:
            assert path.read_bytes() == seen, "the old file changed without becoming the new one"
            outcomes["old"] += 1
        else:
            # The new file is the one being saved (or a completed one whose "saved" line
            # the kill cut off) — never anything else.
            assert now in set(saved) | {max(saving)}, (now, saving, saved)
            outcomes["new"] += 1
        backup = store.backup_path(path)
        if backup.exists():
            # Complete, and never newer than the file. A kill between the backup step and
            # the rename leaves the backup equal to the (unchanged) file.
            previous, _ = generation_of(backup)
            assert previous <= now
        generation = now
        seen = path.read_bytes()
    # Both outcomes happened: kills landed inside saves and between them.
    assert outcomes["old"] > 0
    assert outcomes["new"] > 0
    # The next save cleans up what the killed ones left.
    document = store.open_project(path)
    document.project.set_metadata(notes=f"generation {generation + 1}")
    document.save()
    document.close()
    # Except a temporary whose PID a live process holds again (PIDs are reused on a busy
    # machine): the store cannot tell it from a save running now, and leaves it for its
    # age limit — but none of a dead process's may stay.
    leftovers = [
        p.name
        for p in path.parent.iterdir()
        if p.name.endswith(".tmp") and not pid_alive(int(p.name.split("~")[1]))
    ]
    assert leftovers == []


# Each step of a save in order: (function of os, its n-th call during the save, before/after).
# fsync #1 is the temporary file, link + replace #1 make the backup, replace #2 puts the new
# file in place, fsync #2 flushes the folder.
STEPS = [
    ("fsync", 1, "before", "old"),
    ("fsync", 1, "after", "old"),
    ("link", 1, "before", "old"),
    ("link", 1, "after", "old"),
    ("replace", 1, "before", "old"),
    ("replace", 1, "after", "old"),
    ("replace", 2, "before", "old"),
    ("replace", 2, "after", "new"),
    ("fsync", 2, "before", "new"),
    ("fsync", 2, "after", "new"),
]


@pytest.mark.slow
def test_a_kill_at_every_step_of_a_save(project_file, tmp_path):
    path = project_file
    progress = tmp_path / "progress.txt"
    generation, _ = generation_of(path)
    for name, number, when, expected in STEPS:
        before = path.read_bytes()
        child = start_child(path, progress, generation + 1, f"{name}:{number}:{when}")
        child.wait(timeout=120)
        assert child.returncode == -signal.SIGKILL, child.stderr.read().decode()
        assert "saving" in progress.read_text()
        now, _ = generation_of(path)
        if expected == "old":
            assert now == generation, (name, number, when)
            assert path.read_bytes() == before
        else:
            assert now == generation + 1, (name, number, when)
            previous, _ = generation_of(store.backup_path(path))
            assert previous == generation
        generation = now


def test_the_steps_listed_are_the_save_s_file_system_calls(project_file, monkeypatch):
    """The step test above is only complete if a save makes exactly these calls."""
    calls = []
    for name in ("fsync", "link", "replace"):
        real = getattr(os, name)

        def spy(*args, _real=real, _name=name, **kwargs):
            calls.append(_name)
            return _real(*args, **kwargs)

        monkeypatch.setattr(os, name, spy)
    document = store.open_project(project_file)
    calls.clear()
    document.project.set_metadata(notes="x")
    document.save()
    document.close()
    expected = []
    for name, number, _, _ in STEPS:
        if (name, number) not in [(n, k) for n, k in expected]:
            expected.append((name, number))
    assert calls == [n for n, _ in expected]


def test_kill_helpers_fail_when_the_file_is_broken(project_file):
    """generation_of must reject a damaged file, or the kill tests prove nothing."""
    data = project_file.read_bytes()
    project_file.write_bytes(data[: len(data) // 2])
    with pytest.raises(FieldCalError):
        generation_of(project_file)
