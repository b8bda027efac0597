"""The open project and everything done to it, for the GUI.

:class:`Session` owns the :class:`core.project.Project` (in memory, copy-on-write), its file
(:class:`core.project.ProjectDocument`), the recovery session (spool + autosave), the undo
history, the I/O thread (every file operation, HDF5 and spool alike) and the task runner
(solving). Pages never touch core.project directly: they ask the session, which does the
work off the GUI thread and announces what changed with :attr:`changed`.
"""

from __future__ import annotations

import logging
import math
import pathlib
from collections.abc import Callable
from dataclasses import replace

import numpy as np
from PySide6.QtCore import QObject, QTimer, Signal

from app.capture_flow import CapturedPosture
from app.paths import UserFolders, user_folders
from app.workers import IOThread, TaskRunner
from core.docking.control_points import ControlPointSet
from core.errors import FieldCalError, InputError
from core.instruments.array import ReceiverArray
from core.instruments.files import TransmitterFile
from core.project import (
    ArrayRecord,
    DockingSettings,
    Metadata,
    NetworkSettings,
    Project,
    ProjectDocument,
    ProjectState,
    RecoverySession,
    SolveSettings,
    TransmitterRecord,
    create_project,
    discard,
    find_recoverable,
    open_project,
    recover,
)
from core.project.records import Instrument, Outdated
from core.project.review import ProjectReview
from core.project.solve import solve_point
from core.project.store import PROJECT_SUFFIX
from core.report import accepted_docking, build_report, write_export
from core.report.content import site_points
from core.station.postures import PostureSet
from core.station.probe import ProbeCalibration, calibrate_probe
from core.units import DisplayUnits

log = logging.getLogger(__name__)

AUTOSAVE_INTERVAL_S = 30.0
UNDO_DEPTH = 50

#: What :attr:`Session.changed` names.
TOPICS = (
    "project",
    "file",
    "metadata",
    "instruments",
    "calibration",
    "points",
    "control",
    "docking",
)


class Session(QObject):
    changed = Signal(str)  # one of TOPICS
    message = Signal(str, str)  # status (good/warn/bad/idle), text — for the status bar
    failed = Signal(object)  # an exception to show the user
    busy = Signal(bool, str)  # a long file or solving operation started / ended

    def __init__(self, home: pathlib.Path | None = None, parent=None):
        super().__init__(parent)
        self.folders = UserFolders.under(home) if home else user_folders()
        self.recovery_root = self.folders.data / "recovery"
        self.io = IOThread(self)
        self.runner = TaskRunner(self, max_threads=2)
        self.project: Project | None = None
        self.document: ProjectDocument | None = None
        self.recovery: RecoverySession | None = None
        self.read_only_reason = ""
        # The file a recovered session was editing: Save writes the recovered work back
        # there (the file's previous version becomes its backup), not to a new name.
        self.recovered_path: pathlib.Path | None = None
        self.history: list[tuple[ProjectState, str]] = []
        self.redo_stack: list[tuple[ProjectState, str]] = []
        self.calibration_draft: ProbeCalibration | None = None
        self.autosave_timer = QTimer(self)
        self.autosave_timer.timeout.connect(self._autosave)
        self.autosave_timer.start(int(AUTOSAVE_INTERVAL_S * 1000 / 3))

    # ================================================================== reading
    @property
    def state(self) -> ProjectState | None:
        return self.project.snapshot() if self.project else None

    @property
    def path(self) -> pathlib.Path | None:
        return pathlib.Path(self.document.path) if self.document else None

    @property
    def read_only(self) -> bool:
        return bool(self.read_only_reason)

    @property
    def units(self) -> DisplayUnits:
        return self.state.metadata.display_units if self.project else DisplayUnits("m", "deg")

    @property
    def transmitter(self) -> TransmitterRecord | None:
        """The current version of the project's transmitter (older versions stay in the
        project, named by the results solved with them)."""
        state = self.state
        return next(iter(state.current("transmitters")), None) if state else None

    @property
    def array(self) -> ArrayRecord | None:
        state = self.state
        return next(iter(state.current("arrays")), None) if state else None

    @property
    def outdated(self) -> Outdated:
        """What was solved with an instrument version that a newer one replaced."""
        state = self.state
        return state.outdated() if state else Outdated()

    @property
    def probe_calibration(self) -> ProbeCalibration | None:
        array = self.array
        return array.probe_calibration if array else None

    @property
    def accepted_docking(self):
        state = self.state
        return accepted_docking(tuple(state.dockings.values())) if state else None

    # ================================================================== helpers
    def _require_project(self) -> Project:
        if self.project is None:
            raise InputError("No project is open.", "Start a new project or open one first.")
        if self.read_only:
            raise InputError(
                f"This project is open read-only ({self.read_only_reason}).",
                "Open it for editing, or save a copy under another name.",
            )
        return self.project

    def _edit(self, action: str, topic: str, fn: Callable[[Project], object], *, on_done=None):
        """Run a project change on the I/O thread (it may spool raw events), remember the
        state before it for undo, and announce ``topic`` when done."""
        try:
            project = self._require_project()
        except FieldCalError as error:
            self.failed.emit(error)
            return
        before = project.snapshot()

        def done(result):
            self._remember(before, action)
            self.changed.emit(topic)
            if on_done is not None:
                on_done(result)

        self.io.submit(lambda: fn(project), on_done=done, on_error=self.failed.emit)

    def _remember(self, before: ProjectState, action: str) -> None:
        """A change was made: it can be undone, and what was undone before can no longer
        be redone (it would overwrite this change)."""
        self.history.append((before, action))
        del self.history[:-UNDO_DEPTH]
        self.redo_stack.clear()

    def _announce(self, description: str, on_done, on_error=None):
        """Announce ``description`` as busy; the callbacks that end it and pass the result
        (or the error, to ``on_error`` or the session's ``failed``) on."""
        self.busy.emit(True, description)

        def done(result):
            self.busy.emit(False, "")
            on_done(result)

        def fail(error):
            self.busy.emit(False, "")
            (on_error or self.failed.emit)(error)

        return done, fail

    def _solve(self, description: str, fn, on_done, on_progress=None):
        done, fail = self._announce(description, on_done)
        return self.runner.submit(
            fn,
            description=description,
            on_done=done,
            on_error=fail,
            on_progress=on_progress,
            on_cancel=lambda: self.busy.emit(False, ""),
        )

    def _file_work(self, description: str, work, on_done, on_error=None) -> None:
        """A long file operation on the I/O thread, announced as busy until it ends."""
        done, fail = self._announce(description, on_done, on_error)
        self.io.submit(work, on_done=done, on_error=fail)

    # ================================================================== lifecycle
    def _start_recovery(self, project_path=None, name: str = "") -> RecoverySession:
        if self.recovery is not None:
            self.recovery.close(discard=True)
        self.recovery = RecoverySession.start(
            self.recovery_root, project_path=project_path, project_name=name
        )
        return self.recovery

    def new_project(self, metadata: dict | None = None) -> None:
        """A new project in memory (saved when the user first saves it, autosaved before)."""
        self.close_project()
        meta = _metadata_from_dict(metadata or {}, Metadata())
        recovery = self._start_recovery(name=meta.project_name)
        self.project = Project.new(meta, spool=recovery.spool)
        self.read_only_reason = ""
        self.history.clear()
        self.redo_stack.clear()
        self.changed.emit("project")
        self.message.emit("good", "New project started. Save it to choose where it lives.")

    def open_project(self, path, *, read_only: bool = False, on_done=None) -> None:
        """Open ``path`` completely (read and validated) on the I/O thread, and only then
        close the current project: a file that is refused leaves the open project, its
        file and its recovery session exactly as they were."""
        path = pathlib.Path(path)
        if self.document is not None and self.path == path.absolute() and not read_only:
            self.message.emit("good", f"{path.name} is already open.")
            return

        def work():
            document = open_project(path, read_only=read_only)
            try:
                recovery = (
                    None
                    if read_only
                    else RecoverySession.start(
                        self.recovery_root, project_path=path, project_name=path.stem
                    )
                )
            except BaseException:
                document.close()
                raise
            if recovery is not None:
                document.project.spool = recovery.spool
            return document, recovery

        def done(result):
            document, recovery = result
            self.close_project()
            self.document = document
            self.recovery = recovery
            self.project = document.project
            self.read_only_reason = document.read_only_reason or ""
            self.history.clear()
            self.redo_stack.clear()
            self.remember_recent(path)
            self.changed.emit("project")
            self.message.emit("good", f"Opened {path.name}.")
            if on_done:
                on_done(document)

        self._file_work(f"Opening {path.name}…", work, done, self.failed.emit)

    def save(self, path=None, *, on_done=None) -> None:
        """Save (or save as ``path``): safely, on the I/O thread, from a snapshot."""
        try:
            project = self._require_project()
        except FieldCalError as error:
            self.failed.emit(error)
            return
        if path is None and self.document is None:
            self.failed.emit(
                InputError("The project has no file yet.", "Use Save As to choose one.")
            )
            return
        if path is not None:
            path = pathlib.Path(path)
            if path.suffix != PROJECT_SUFFIX:
                path = path.with_suffix(PROJECT_SUFFIX)
        snapshot = project.snapshot()

        recovered_path = self.recovered_path

        def work():
            if self.document is None and recovered_path is not None and path == recovered_path:
                document = ProjectDocument(project, None)
                document.save_as(path, snapshot)
                return document, path
            if self.document is None:
                return create_project(path, project), path
            if path is not None:
                self.document.save_as(path, snapshot)
                return self.document, path
            self.document.save(snapshot)
            return self.document, pathlib.Path(self.document.path)

        def done(result):
            document, saved = result
            self.document = document
            self.recovered_path = None
            if self.recovery is not None:
                self.recovery.set_project(saved, project.state.metadata.project_name)
            self.remember_recent(saved)
            self.changed.emit("file")
            self.message.emit("good", f"Saved {saved.name}.")
            if on_done:
                on_done(saved)

        self._file_work("Saving…", work, done)

    def _autosave(self) -> None:
        if self.project is None or self.recovery is None or self.read_only:
            return
        project, recovery = self.project, self.recovery
        self.io.submit(
            lambda: recovery.autosave_if_due(project, AUTOSAVE_INTERVAL_S),
            on_done=lambda report: report and self.message.emit("idle", "Autosaved."),
            on_error=lambda error: log.warning("autosave failed: %s", error),
        )

    def close_project(self) -> None:
        """Close the file and end the recovery session (call only after saving or when the
        user chose to discard). Waits for file operations in flight."""
        document, recovery = self.document, self.recovery
        self.document = None
        self.recovery = None
        self.project = None
        self.recovered_path = None
        self.calibration_draft = None
        if document is not None or recovery is not None:
            done = []

            def close():
                if document is not None:
                    document.close()
                if recovery is not None:
                    recovery.close(discard=True)
                done.append(True)

            self.io.submit(close)

    def shutdown(self, *, keep_recovery: bool = False) -> None:
        """On quit: finish queued file work; keep the recovery folder if unsaved work remains."""
        self.runner.cancel_all()
        self.runner.wait(5000)
        document, recovery = self.document, self.recovery
        dirty = self.project is not None and self.project.dirty and not self.read_only

        def close():
            if document is not None:
                document.close()
            if recovery is not None:
                recovery.close(discard=not (keep_recovery or dirty))

        self.io.submit(close)
        self.io.shutdown()

    # ------------------------------------------------------------------ recovery & recent
    def recoverable(self):
        try:
            return find_recoverable(self.recovery_root)
        except FieldCalError as error:
            log.warning("cannot look for recoverable sessions: %s", error)
            return []

    def recover(self, candidate) -> None:
        self.close_project()

        def done(recovered):
            name = recovered.project.state.metadata.project_name
            recovery = self._start_recovery(recovered.project_path, name)
            self.project = recovered.project
            self.project.spool = recovery.spool
            self.read_only_reason = ""
            self.recovered_path = recovered.project_path
            if self.recovered_path is not None:
                recovery.set_project(self.recovered_path, name)
            self.history.clear()
            self.redo_stack.clear()
            self.changed.emit("project")
            where = f" Save writes it back to {self.recovered_path}." if self.recovered_path else ""
            self.message.emit("warn", "Recovered the unsaved work. Save it now." + where)

        self._file_work("Recovering…", lambda: recover(candidate), done)

    def discard_recovery(self, candidate) -> None:
        self.io.submit(lambda: discard(candidate), on_error=self.failed.emit)

    def recent(self) -> list[str]:
        path = self.folders.config / "recent.txt"
        if not path.exists():
            return []
        return [line for line in path.read_text(encoding="utf-8").splitlines() if line.strip()][:10]

    def remember_recent(self, project_path) -> None:
        entries = [str(pathlib.Path(project_path).absolute())]
        entries += [e for e in self.recent() if e != entries[0]]
        self.folders.config.mkdir(parents=True, exist_ok=True)
        (self.folders.config / "recent.txt").write_text(
            "\n".join(entries[:10]) + "\n", encoding="utf-8"
        )

    # ================================================================== undo
    @property
    def can_undo(self) -> bool:
        return bool(self.history) and not self.read_only

    @property
    def can_redo(self) -> bool:
        return bool(self.redo_stack) and not self.read_only

    def undo(self) -> None:
        if not self.can_undo:
            return
        earlier, action = self.history.pop()
        project = self.project
        self.redo_stack.append((project.snapshot(), action))
        self.io.submit(
            lambda: project.restore(earlier, action),
            on_done=lambda _: (
                self.changed.emit("project"),
                self.message.emit("good", f"Undone: {action}."),
            ),
            on_error=self.failed.emit,
        )

    def redo(self) -> None:
        """Make the change the last Undo took back again (the log records it as a redo)."""
        if not self.can_redo:
            return
        later, action = self.redo_stack.pop()
        project = self.project
        self.history.append((project.snapshot(), action))
        self.io.submit(
            lambda: project.restore(later, action, verb="redo"),
            on_done=lambda _: (
                self.changed.emit("project"),
                self.message.emit("good", f"Redone: {action}."),
            ),
            on_error=self.failed.emit,
        )

    # ================================================================== metadata & instruments
    def set_metadata(self, values: dict) -> None:
        current = self.state.metadata if self.project else Metadata()
        meta = _metadata_from_dict(values, current)
        changes = {
            k: getattr(meta, k)
            for k in ("project_name", "site", "operator", "instruments", "notes")
            if getattr(meta, k) != getattr(current, k)
        }
        if changes:
            self._edit("edit site metadata", "metadata", lambda p: p.set_metadata(**changes))

    def set_units(self, units: DisplayUnits) -> None:
        if self.project and units != self.units:
            self._edit(
                "change units",
                "metadata",
                lambda p: p.set_metadata(length_unit=units.length, angle_unit=units.angle),
            )

    def set_transmitter(
        self, info: TransmitterFile, source: str = "entered", source_file: str = ""
    ) -> None:
        existing = self.transmitter
        fields = {"source_file": source_file, "serial": info.serial or info.transmitter.name}

        def work(p: Project):
            if existing is None:
                return p.add_transmitter(info.transmitter, source, **fields)
            return p.update_transmitter(
                existing.id, transmitter=info.transmitter, source=source, **fields
            )

        self._edit("set transmitter", "instruments", work, on_done=self._announce_version)

    def _announce_version(self, record) -> None:
        """After an instrument change: say when it made a new version that outdates results."""
        outdated = self.outdated
        if record is not None and getattr(record, "supersedes", "") and outdated:
            self.message.emit(
                "warn",
                f"New instrument version {record.version}: {outdated.describe()} were solved "
                "with the old one and are outdated. Re-solve them on the Instruments page.",
            )

    def resolve_outdated(self, on_done=None) -> None:
        """Re-solve everything solved with a replaced instrument version (one logged, undoable
        change), on a worker: raw events → postures → probe calibration → points → dockings."""
        try:
            project = self._require_project()
        except FieldCalError as error:
            self.failed.emit(error)
            return
        before = project.snapshot()

        def done(outdated):
            self._remember(before, "re-solve with new instruments")
            self.calibration_draft = None
            self.changed.emit("project")
            self.message.emit("good", f"Re-solved with the new instruments: {outdated.describe()}.")
            if on_done:
                on_done(outdated)

        self._solve(
            "re-solving with the new instruments",
            lambda ctx: project.resolve_with_current_instruments(),
            done,
        )

    def transmitter_file(self) -> TransmitterFile | None:
        """The project's transmitter as the tools take it (None without one)."""
        record = self.transmitter
        if record is None:
            return None
        return TransmitterFile(record.transmitter, serial=record.serial, notes=record.notes)

    def set_channel(self, channel: int) -> None:
        existing = self.transmitter
        if existing is not None and existing.channel != channel:
            self._edit(
                "choose transmitter channel",
                "instruments",
                lambda p: p.update_transmitter(existing.id, channel=int(channel)),
                on_done=self._announce_version,
            )

    def set_array(self, array: ReceiverArray, receiver_ids) -> None:
        existing = self.array
        ids = tuple(int(i) for i in receiver_ids)

        def work(p: Project):
            if existing is None:
                return p.add_array(array, ids)
            return p.update_array(existing.id, array=array, receiver_ids=ids)

        self._edit("edit receiver array", "instruments", work, on_done=self._announce_version)

    # ================================================================== probe calibration
    def add_calibration_posture(self, captured: CapturedPosture) -> None:
        tx, array = self.transmitter, self.array
        if tx is None or array is None:
            self.failed.emit(InputError("Enter the transmitter and the array first."))
            return

        def work(p: Project):
            posture = p.new_posture(
                transmitter_id=tx.id,
                array_id=array.id,
                events=captured.events,
                settings=_settings(captured),
                averaged=captured.averaged,
                resection=captured.resection,
                captured_utc=captured.captured_utc,
                label=f"calibration {len(array.calibration_postures) + 1}",
                excluded=captured.failed_test,
            )
            current = p.state.arrays[array.id]
            return p.set_calibration_postures(array.id, (*current.calibration_postures, posture))

        self._edit(
            "capture calibration posture",
            "calibration",
            work,
            on_done=lambda _: self.solve_calibration(),
        )

    def remove_calibration_posture(self, posture_id: str) -> None:
        array = self.array
        if array is None:
            return
        kept = tuple(q for q in array.calibration_postures if q.id != posture_id)
        self._edit(
            "remove calibration posture",
            "calibration",
            lambda p: p.set_calibration_postures(array.id, kept),
            on_done=lambda _: self.solve_calibration(),
        )

    def solve_calibration(self) -> None:
        """Solve the probe from the postures captured so far (≥ 4 solved and included; a
        posture that failed its global test is excluded, as the stored calibration and its
        re-solve see it: :func:`core.project.solve.solve_probe_calibration`)."""
        tx, array = self.transmitter, self.array
        results = [q.resection for q in self.calibration_postures_used()]
        if len(results) < 4:
            self.calibration_draft = None
            self.changed.emit("calibration")
            return

        def work(ctx):
            return calibrate_probe(results, tx=tx.transmitter, array=array.array)

        def done(calibration):
            self.calibration_draft = calibration
            self.changed.emit("calibration")

        def fail(error):
            self.calibration_draft = None
            self.changed.emit("calibration")
            self.failed.emit(error)

        self.runner.submit(work, description="probe calibration", on_done=done, on_error=fail)

    def calibration_postures_used(self) -> tuple:
        """The current array's calibration postures that take part in its calibration
        (:attr:`~core.project.records.ArrayRecord.calibration_included`)."""
        array = self.array
        return () if array is None else array.calibration_included

    def accept_calibration(self) -> None:
        array, calibration = self.array, self.calibration_draft
        if array is None or calibration is None:
            return
        calibrated = calibration.calibrated_array(array.array)
        self._edit(
            "accept probe calibration",
            "calibration",
            lambda p: p.set_probe_calibration(
                array.id,
                calibration,
                array.calibration_postures,
                calibrated_array=calibrated,
                options={},
            ),
            on_done=lambda _: setattr(self, "calibration_draft", None),
        )

    def restart_calibration(self) -> None:
        array = self.array
        if array is not None:
            self.calibration_draft = None
            self._edit(
                "start probe calibration over",
                "calibration",
                lambda p: p.clear_probe_calibration(array.id),
            )

    # ================================================================== networks
    def add_network(self, problem, options: dict, calibration, label: str) -> None:
        """Keep a network calibration solved in the network tool. Raises at once when there
        is nothing to keep it in (no project, or read-only), so the tool can say so."""
        self._require_project()
        self._edit(
            "store network calibration",
            "project",
            lambda p: p.add_network(
                problem,
                settings=NetworkSettings(dict(options)),
                calibration=calibration,
                label=label,
            ),
        )

    # ================================================================== points
    def add_point(self, name: str, on_done=None) -> None:
        self._edit("add point", "points", lambda p: p.add_point(name.strip()), on_done=on_done)

    def remove_point(self, point_id: str) -> None:
        self._edit("remove point", "points", lambda p: p.remove_point(point_id))

    def add_point_posture(self, point_id: str, captured: CapturedPosture) -> None:
        tx, array = self.transmitter, self.array

        def work(p: Project):
            count = len(p.state.points[point_id].postures)
            return p.add_posture(
                point_id,
                transmitter_id=tx.id,
                array_id=array.id,
                events=captured.events,
                settings=_settings(captured),
                averaged=captured.averaged,
                resection=captured.resection,
                captured_utc=captured.captured_utc,
                label=f"posture {count + 1}",
                excluded=captured.failed_test,
            )

        self._edit("capture posture", "points", work, on_done=lambda _: self.solve_point(point_id))

    def set_posture_excluded(self, point_id: str, posture_id: str, excluded: bool) -> None:
        self._edit(
            "exclude posture" if excluded else "include posture",
            "points",
            lambda p: p.set_posture_excluded(point_id, posture_id, excluded),
            on_done=lambda _: self.solve_point(point_id),
        )

    def remove_posture(self, point_id: str, posture_id: str) -> None:
        self._edit(
            "remove posture",
            "points",
            lambda p: p.remove_posture(point_id, posture_id),
            on_done=lambda _: self.solve_point(point_id),
        )

    def solve_point(self, point_id: str) -> None:
        """Combine the point's included postures as a review re-solves them
        (:func:`core.project.solve.solve_point`), on a worker."""
        state = self.state
        point = state.points.get(point_id)
        if point is None:
            return
        if not point.included:
            self._edit(
                "clear point estimate", "points", lambda p: p.set_point_estimate(point_id, None)
            )
            return

        def work(ctx):
            return solve_point(state, point_id)

        self.runner.submit(
            work,
            description=f"point {point.name}",
            on_done=lambda estimate: self._edit(
                "update point estimate",
                "points",
                lambda p: p.set_point_estimate(point_id, estimate),
            ),
            on_error=self.failed.emit,
        )

    def measured_points(self) -> ControlPointSet | None:
        """The measured points (their combined estimates) in the transmitter frame."""
        state = self.state
        if state is None:
            return None
        rows = [
            (pt.name, pt.estimate)
            for pt in state.points.values()
            if isinstance(pt.estimate, PostureSet)
        ]
        if not rows:
            return None
        return ControlPointSet(
            tuple(name for name, _ in rows),
            np.array([e.point for _, e in rows]),
            frame="tx",
            covariance=np.array([e.covariance for _, e in rows]),
        )

    # ================================================================== control points & docking
    def import_control_points(self, path, **options) -> None:
        self._edit(
            "import control points", "control", lambda p: p.import_control_points(path, **options)
        )

    @property
    def control_points(self):
        state = self.state
        return (
            next(reversed(state.control_points.values()), None)
            if state and state.control_points
            else None
        )

    def dock(
        self,
        use: dict,
        scale: bool | float = True,
        robust: bool = False,
        on_done=None,
        control_sigma_mm: float | None = None,
    ) -> None:
        """Dock the measured points to the control points. ``control_sigma_mm`` is the total
        station's σ per axis for control points whose file states none (a file's own
        covariances win); it is stored with the docking, so a re-solve uses it too."""
        control = self.control_points
        source = self.measured_points()
        if control is None or source is None:
            self.failed.emit(InputError("Docking needs control points and measured points."))
            return
        options: dict = {"robust": "igg"} if robust else {}
        if control_sigma_mm is not None and control.points.covariance is None:
            if not (math.isfinite(control_sigma_mm) and control_sigma_mm >= 0):
                self.failed.emit(
                    InputError(
                        f"The control points' σ must be a length ≥ 0 mm; got {control_sigma_mm}.",
                        "Enter the total station's standard deviation per axis, e.g. 1 mm.",
                    )
                )
                return
            options["target_covariance"] = float(control_sigma_mm)
        settings = DockingSettings(scale=scale, options=options)
        project = self.project
        point_ids = {pt.name: pt.id for pt in self.state.points.values()}

        before = project.snapshot()

        def work(ctx):
            return project.add_docking(
                control.id, source, use=use, settings=settings, point_ids=point_ids
            )

        def done(record):
            self._remember(before, "dock to control points")
            self.changed.emit("docking")
            if on_done:
                on_done(record)

        self._solve("docking", work, done)

    def set_check_tolerance(self, docking_id: str, tolerance) -> None:
        """Store how a docking's check points are judged (a :class:`CheckTolerance`). It
        judges the docking without changing it; kept with it, so that a review and the report
        judge it the same way."""

        def work(p: Project):
            record = p.state.dockings[docking_id]
            settings = replace(
                record.settings,
                check_tolerance=tolerance.kind,
                check_k=tolerance.k,
                check_fixed_mm=tolerance.fixed_mm,
            )
            return p.replace_record(
                "dockings", replace(record, settings=settings), "set check tolerance"
            )

        self._edit("set check tolerance", "docking", work)

    def accept_failing_docking(self, docking_id: str, reason: str, verdict: str) -> None:
        """Accept a docking whose verdict is not PASS, with the crew's reason: the reason is
        stored with the docking (the report prints it) and logged with the verdict, then the
        docking is accepted."""
        reason = reason.strip()
        if not reason:
            self.failed.emit(
                InputError(
                    "A docking that does not pass is accepted only with a reason.",
                    "Type why it is acceptable (e.g. the check point was disturbed).",
                )
            )
            return

        def work(p: Project):
            current = p.state.dockings[docking_id]
            p.replace_record(
                "dockings",
                replace(current, acceptance_note=reason),
                "confirm accepting a failing docking",
            )
            p.log("accept failing docking", docking_id, f"{reason} — verdict: {verdict}")
            return docking_id

        self._edit(
            "confirm failing docking",
            "docking",
            work,
            on_done=lambda _: self.accept_docking(docking_id),
        )

    def rename_points(self, renames, why: str, action: str = "rename points", on_done=None):
        """Rename measured points in one step, ``renames`` as (point id, new name) pairs —
        a swap included — and log ``why`` under ``action`` (e.g. "apply ID proposal")."""
        renames = list(renames)

        def work(p: Project):
            # Through temporary names, so that a swap never holds one name twice.
            for n, (point_id, _) in enumerate(renames):
                p.rename_point(point_id, f"~{n}~{point_id}")
            for point_id, new in renames:
                p.rename_point(point_id, new)
            p.log(action, ", ".join(f"{i} → {new}" for i, new in renames), why)
            return renames

        self._edit(action, "points", work, on_done=on_done)

    def accept_docking(self, docking_id: str) -> None:
        state = self.state

        def work(p: Project):
            for record in state.dockings.values():
                label = (
                    "accepted"
                    if record.id == docking_id
                    else ("" if record.label == "accepted" else record.label)
                )
                if label != record.label:
                    p.replace_record("dockings", replace(record, label=label), "accept docking")
            return docking_id

        self._edit("accept docking", "docking", work)

    def site_points(self):
        """The measured points in the site frame of the accepted docking, as the report
        states them (:func:`core.report.content.site_points`), or None."""
        state, docking = self.state, self.accepted_docking
        if state is None or docking is None:
            return None
        estimates = {
            pt.name: (pt.estimate, len(pt.included))
            for pt in state.points.values()
            if isinstance(pt.estimate, PostureSet)
        }
        return site_points(docking.estimate, estimates) or None

    # ================================================================== report
    def make_report(self, on_done, on_error=None) -> None:
        """Build the report of the saved file, opened read-only, on the I/O thread (it
        reads HDF5); ``on_done`` gets the :class:`core.report.Report`."""
        path = self.path
        if path is None:
            (on_error or self.failed.emit)(
                InputError(
                    "The report is made from the saved project file, and there is none yet.",
                    "Save the project first (File ▸ Save As).",
                )
            )
            return
        self._file_work(
            "Making the report…", lambda: build_report(ProjectReview.open(path)), on_done, on_error
        )

    def export_report(self, report, kind: str, path, on_done, on_error=None) -> None:
        """Write one export of ``report`` on a worker (rendering a PDF takes a while), and
        log it in the project."""

        def done(written):
            if self.project is not None and not self.read_only:
                self.project.log("export report", kind, pathlib.Path(written).name)
                self.changed.emit("file")
            on_done(written)

        description = f"{kind} export"
        done, fail = self._announce(description, done, on_error)
        self.runner.submit(
            lambda ctx: write_export(kind, report, path),
            description=description,
            on_done=done,
            on_error=fail,
        )


def _settings(captured: CapturedPosture) -> SolveSettings:
    gaps = tuple(tuple(map(float, g)) for g in captured.averaged.gaps)
    return SolveSettings(averaging={"noted_gaps": gaps} if gaps else {})


def _metadata_from_dict(values: dict, current: Metadata) -> Metadata:
    instruments = {i.role: i for i in current.instruments}
    for role, key in (
        ("transmitter", "transmitter_serial"),
        ("receiver array", "array_serial"),
        ("total station", "total_station"),
    ):
        if key in values:
            text = str(values[key]).strip()
            if text:
                old = instruments.get(role)
                instruments[role] = Instrument(role, model=old.model if old else "", serial=text)
            else:
                instruments.pop(role, None)
    return replace(
        current,
        project_name=str(values.get("project_name", current.project_name)),
        site=str(values.get("site", current.site)),
        operator=str(values.get("operator", current.operator)),
        notes=str(values.get("notes", current.notes)),
        instruments=tuple(instruments.values()),
    )


def metadata_as_dict(meta: Metadata) -> dict:
    roles = {i.role: i.serial for i in meta.instruments}
    return {
        "project_name": meta.project_name,
        "site": meta.site,
        "operator": meta.operator,
        "notes": meta.notes,
        "transmitter_serial": roles.get("transmitter", ""),
        "array_serial": roles.get("receiver array", ""),
        "total_station": roles.get("total station", ""),
    }
