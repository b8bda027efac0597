"""Autosave during a session, and the offer to recover after a crash.

Each session of the program gets a folder ``<recovery root>/<session id>/`` holding

* ``session.json`` — who runs the session (host, process, start time), which project file
  it edits, when it last autosaved;
* ``events.spool`` — the :class:`~core.project.spool.EventSpool` every captured raw event
  is appended to as it arrives;
* ``autosave.fieldcal`` — the project as of the last autosave, written with the same safe
  procedure as a save, in the project format with ``file_role = "autosave"``. Raw events
  are not copied into it: it refers to them in the spool (or in the project file, for
  postures that were already saved), so an autosave costs milliseconds even after an hour
  of capture.

A clean exit deletes the folder. At start-up, :func:`find_recoverable` lists the folders of
sessions whose process is gone; :func:`recover` takes one over and returns its project, with
the raw events of postures captured after the last autosave listed as orphans for the GUI to
offer.
"""

from __future__ import annotations

import json
import os
import shutil
import time
import uuid
from dataclasses import asdict, dataclass
from pathlib import Path

from core.project import model, records, store
from core.project.errors import Problem, RecoveryError, describe_write_failure
from core.project.lock import LockOwner, current_owner, is_stale
from core.project.rawevents import RawEvents
from core.project.spool import EventSpool, SpoolBlock, scan

SESSION_FILE = "session.json"
SPOOL_FILE = "events.spool"
AUTOSAVE_FILE = "autosave.fieldcal"
DEFAULT_INTERVAL_S = 120.0


@dataclass(frozen=True)
class SessionInfo:
    owner: LockOwner
    project_path: str  # "" for a project never saved
    project_name: str
    autosave_utc: str  # "" before the first autosave
    autosave_revision: int


class RecoverySession:
    """This session's recovery folder: its spool and its autosaves."""

    def __init__(self, directory: Path, spool: EventSpool, info: SessionInfo):
        self.directory = Path(directory)
        self.spool = spool
        self.info = info
        self._last_autosave = time.monotonic()

    @classmethod
    def start(cls, root, *, project_path=None, project_name: str = "") -> RecoverySession:
        root = Path(root)
        directory = root / f"session-{uuid.uuid4().hex[:12]}"
        spool = None
        try:
            root.mkdir(parents=True, exist_ok=True)
            directory.mkdir()
            spool = EventSpool.create(directory / SPOOL_FILE)
            info = SessionInfo(current_owner(), str(project_path or ""), project_name, "", -1)
            session = cls(directory, spool, info)
            session._write_info()
        except OSError as error:
            if spool is not None:
                spool.close()
            shutil.rmtree(directory, ignore_errors=True)
            reason, _ = describe_write_failure(error)
            raise RecoveryError(
                directory,
                f"The recovery folder cannot be made in {root}: {reason}. Without it, raw "
                "events are not kept safe while capturing.",
                f"Make {root} writable, or free some space on its drive.",
            ) from error
        return session

    @property
    def autosave_path(self) -> Path:
        return self.directory / AUTOSAVE_FILE

    def set_project(self, project_path, project_name: str = "") -> None:
        """Note which file the session now edits (after Open, Save As)."""
        self.info = SessionInfo(
            self.info.owner,
            str(project_path or ""),
            project_name or self.info.project_name,
            self.info.autosave_utc,
            self.info.autosave_revision,
        )
        self._write_info()

    def autosave(self, snapshot: records.ProjectState) -> store.SaveReport:
        """Write the snapshot to the autosave file (safely; previous autosave replaced)."""
        self.spool.sync()
        report = store.write_project_file(
            snapshot,
            self.autosave_path,
            role="autosave",
            backup=None,
            verify="structure",
            events_mode="reference",
        )
        self.info = SessionInfo(
            self.info.owner,
            self.info.project_path,
            snapshot.metadata.project_name,
            records.utc_now(),
            snapshot.revision,
        )
        self._write_info()
        self._last_autosave = time.monotonic()
        return report

    def autosave_if_due(
        self, project: model.Project, interval_s: float = DEFAULT_INTERVAL_S
    ) -> store.SaveReport | None:
        """Autosave when the project changed since the last autosave and ``interval_s``
        passed; the GUI's I/O thread calls this on a timer."""
        snapshot = project.snapshot()
        if snapshot.revision == self.info.autosave_revision:
            return None
        if time.monotonic() - self._last_autosave < interval_s:
            return None
        return self.autosave(snapshot)

    def close(self, *, discard: bool = True) -> None:
        """End the session. ``discard=False`` keeps the folder (it is then offered next time)."""
        self.spool.close()
        if discard:
            shutil.rmtree(self.directory, ignore_errors=True)

    def _write_info(self) -> None:
        _write_json(self.directory / SESSION_FILE, asdict(self.info))


@dataclass(frozen=True)
class RecoverableSession:
    """What a crashed session left, as the GUI offers it."""

    directory: Path
    info: SessionInfo
    has_autosave: bool
    spool_blocks: int  # finished blocks in the spool
    spool_events: int

    def describe(self) -> str:
        name = self.info.project_name or Path(self.info.project_path).name or "an unsaved project"
        when = self.info.autosave_utc or "never autosaved"
        return (
            f"{name}: session of {self.info.owner.describe()}, last autosave {when}, "
            f"{self.spool_events} raw events captured"
        )


@dataclass(frozen=True)
class RecoveredProject:
    project: model.Project
    session: RecoverySession
    project_path: Path | None  # the file the crashed session was editing, if any
    orphans: tuple[RawEvents, ...]  # raw-event blocks captured after the last autosave
    problems: tuple[Problem, ...]
    notices: tuple[str, ...]


def find_recoverable(root) -> list[RecoverableSession]:
    """Sessions under ``root`` whose program is no longer running, newest first."""
    root = Path(root)
    if not root.is_dir():
        return []
    found = []
    for directory in root.iterdir():
        info = _read_info(directory)
        if info is None or is_stale(info.owner) is not True:
            continue
        try:
            blocks, _ = scan(directory / SPOOL_FILE)
        except RecoveryError:
            blocks = {}
        kept = [b for b in blocks.values() if b.finished and not b.discarded]
        has_autosave = (directory / AUTOSAVE_FILE).exists()
        if not has_autosave and not kept:
            continue  # nothing was captured or saved: nothing to offer
        found.append(
            RecoverableSession(directory, info, has_autosave, len(kept), sum(b.count for b in kept))
        )
    found.sort(key=lambda s: s.info.autosave_utc or s.info.owner.since_utc, reverse=True)
    return found


def recover(candidate: RecoverableSession, *, user: str | None = None) -> RecoveredProject:
    """Take over a crashed session: its spool becomes this session's, its autosave the
    project. The folder stays until the recovered project is saved and the session closed."""
    directory = candidate.directory
    info = _read_info(directory)
    if info is None or is_stale(info.owner) is not True:
        raise RecoveryError(
            directory,
            "That session is not crashed: its program is running again, or its folder changed.",
            "Look for the other FieldCal window.",
        )
    spool = EventSpool.open(directory / SPOOL_FILE)
    notices: list[str] = []
    problems: tuple[Problem, ...] = ()
    if candidate.has_autosave:
        loaded = store.read_project_file(directory / AUTOSAVE_FILE)
        problems = loaded.problems
        state = loaded.state
        notices.append(f"Recovered the autosave of {info.autosave_utc}.")
    else:
        state = records.ProjectState(uuid.uuid4().hex, records.utc_now(), records.Metadata())
        notices.append("There was no autosave; only raw events captured can be recovered.")
    project = model.Project(state, user=user, spool=spool)
    project.saved_revision = -1  # nothing recovered is in the project file yet
    referenced = set(state.raw_event_blocks())
    orphans = tuple(
        RawEvents.from_spool(spool.path, block)
        for block in spool.blocks().values()
        if _offerable(block) and block.block_id not in referenced
    )
    if orphans:
        notices.append(
            f"{len(orphans)} capture(s) made after the last autosave have raw events but no "
            "result; they can be added to points again."
        )
    project.log("recover after crash", "", f"session of {info.owner.describe()}")
    session = RecoverySession(directory, spool, info)
    session.info = SessionInfo(
        current_owner(), info.project_path, info.project_name, info.autosave_utc, -1
    )
    session._write_info()
    path = Path(info.project_path) if info.project_path else None
    return RecoveredProject(project, session, path, orphans, tuple(problems), tuple(notices))


def discard(candidate: RecoverableSession) -> None:
    """Throw a crashed session's folder away (the user said so)."""
    info = _read_info(candidate.directory)
    if info is not None and is_stale(info.owner) is False:
        raise RecoveryError(candidate.directory, "That session's program is running.")
    shutil.rmtree(candidate.directory, ignore_errors=True)


def _offerable(block: SpoolBlock) -> bool:
    return block.finished and not block.discarded and block.count > 0


def _write_json(path: Path, data: dict) -> None:
    temp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(temp, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    os.replace(temp, path)


def _read_info(directory: Path) -> SessionInfo | None:
    try:
        data = json.loads((directory / SESSION_FILE).read_text(encoding="utf-8"))
        owner = LockOwner(**data["owner"])
        return SessionInfo(
            owner,
            str(data["project_path"]),
            str(data["project_name"]),
            str(data["autosave_utc"]),
            int(data["autosave_revision"]),
        )
    except (OSError, ValueError, KeyError, TypeError):
        return None
