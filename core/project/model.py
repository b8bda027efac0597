"""The in-memory project: one mutable holder of immutable records, an append-only log.

A :class:`Project` holds one immutable :class:`~core.project.records.ProjectState`; every
change builds a new state (sharing all unchanged records) and appends a
:class:`~core.project.records.LogEntry` saying who did what and when (UTC). So
:meth:`Project.snapshot` is free — it returns the current state — and the GUI hands it to
its I/O thread to save while the crew keeps working; the next change simply makes another
state. Changes that need a solve (a docking, a network, points after a new probe
calibration) call :mod:`core.project.solve`, which reads records only.
"""

from __future__ import annotations

import getpass
import hashlib
import socket
import threading
import uuid
from dataclasses import replace

import numpy as np

from core import network
from core.capture.events import EventBlock
from core.docking.control_points import ControlPointSet, read_control_points
from core.errors import FieldCalError, InputError
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import Transmitter
from core.project.rawevents import RawEvents
from core.project.records import (
    SPOOL_RECORD_EVENTS,
    ArrayRecord,
    ControlPointRecord,
    DockingRecord,
    DockingSettings,
    LogEntry,
    MeasuredPoint,
    Metadata,
    NetworkRecord,
    NetworkSettings,
    Outdated,
    Posture,
    ProjectState,
    SolveSettings,
    TransmitterRecord,
    utc_now,
)
from core.project.solve import (
    solve_docking,
    solve_network,
    solve_point,
    solve_posture,
    solve_probe_calibration,
)
from core.station.probe import ProbeCalibration
from core.station.resection import ResectionResult


def _record_id(prefix: str, counters: dict) -> str:
    n = counters.get(prefix, 0) + 1
    counters[prefix] = n
    return f"{prefix}-{n:04d}"


# ---------------------------------------------------------------------------- the holder
class Project:
    """The project a session works on. Change it only through its methods (each one is
    logged); read it through :meth:`snapshot` or the properties.

    ``spool`` (an :class:`~core.project.spool.EventSpool`) is where raw events handed in as
    :class:`EventBlock` are put, so they leave RAM; without one they stay in memory.
    """

    def __init__(self, state: ProjectState, *, user: str | None = None, spool=None):
        self._state = state
        self._lock = threading.RLock()
        self.user = user or _current_user()
        self.host = socket.gethostname()
        self.spool = spool
        self.saved_revision = state.revision

    @classmethod
    def new(cls, metadata: Metadata | None = None, *, user=None, spool=None) -> Project:
        state = ProjectState(uuid.uuid4().hex, utc_now(), metadata or Metadata())
        project = cls(state, user=user, spool=spool)
        project.saved_revision = -1  # never saved
        project._commit(state, "create project", "", metadata.project_name if metadata else "")
        return project

    # ------------------------------------------------------------ reading
    def snapshot(self) -> ProjectState:
        """The current state: immutable, safe to hand to another thread."""
        return self._state

    @property
    def state(self) -> ProjectState:
        return self._state

    @property
    def revision(self) -> int:
        return self._state.revision

    @property
    def dirty(self) -> bool:
        """True when there are changes since the last save (or it was never saved)."""
        return self._state.revision != self.saved_revision

    # ------------------------------------------------------------ bookkeeping
    def _commit(self, state: ProjectState, action: str, target: str, detail: str = "") -> None:
        entry = LogEntry(utc_now(), self.user, self.host, action, target, detail)
        self._state = replace(state, log=(*state.log, entry), revision=state.revision + 1)

    def _update(self, collection: str, record, action: str, detail: str = "", **extra) -> None:
        with self._lock:
            state = self._state
            records = dict(getattr(state, collection))
            records[record.id] = record
            self._commit(
                replace(state, **{collection: records}, **extra), action, record.id, detail
            )

    def _new_id(self, prefix: str) -> tuple[str, dict]:
        counters = dict(self._state.next_ids)
        return _record_id(prefix, counters), counters

    def log(self, action: str, target: str = "", detail: str = "") -> None:
        """Record something the user did that changes no record (an export, a report)."""
        with self._lock:
            self._commit(self._state, action, target, detail)

    def mark_saved(self, revision: int, path, blocks) -> None:
        """After a successful save of the snapshot at ``revision`` to ``path``: re-point the
        saved raw-event handles at the file (so the spool may go) and clear ``dirty`` if
        nothing changed since."""
        with self._lock:
            self._relocate(path, set(blocks))
            self.saved_revision = revision

    def _relocate(self, path, blocks: set[str]) -> None:
        def moved(p: Posture) -> Posture:
            if p.events.block_id in blocks:
                return replace(p, events=p.events.in_file(path))
            return p

        state = self._state
        arrays = {
            k: replace(a, calibration_postures=tuple(moved(p) for p in a.calibration_postures))
            for k, a in state.arrays.items()
        }
        points = {
            k: replace(pt, postures=tuple(moved(p) for p in pt.postures))
            for k, pt in state.points.items()
        }
        # Same content, same revision: relocating is not a change the user made.
        self._state = replace(state, arrays=arrays, points=points)

    def restore(self, earlier: ProjectState, undone: str, verb: str = "undo") -> None:
        """Undo (or, with ``verb="redo"``, redo): make the records of another state of this
        project current again.

        The log is append-only, so it keeps every entry and gains one saying what was
        undone; record ids are never reused, so the id counters only move forward.
        """
        with self._lock:
            state = self._state
            if earlier.project_id != state.project_id:
                raise InputError("Only a state of the same project can be restored.")
            counters = dict(earlier.next_ids)
            for key, value in state.next_ids.items():
                counters[key] = max(value, counters.get(key, 0))
            restored = replace(earlier, log=state.log, next_ids=counters, revision=state.revision)
            self._commit(restored, verb, "", undone)

    # ------------------------------------------------------------ metadata
    def set_metadata(self, **changes) -> Metadata:
        with self._lock:
            metadata = replace(self._state.metadata, **changes)
            detail = ", ".join(sorted(changes))
            self._commit(replace(self._state, metadata=metadata), "edit metadata", "", detail)
            return metadata

    # ------------------------------------------------------------ transmitters
    def add_transmitter(self, transmitter: Transmitter, source: str, **fields) -> TransmitterRecord:
        with self._lock:
            record_id, counters = self._new_id("tx")
            record = TransmitterRecord(record_id, transmitter, source, **fields)
            detail = f"{transmitter.name or 'unnamed'} from {source}"
            self._update("transmitters", record, "add transmitter", detail, next_ids=counters)
            return record

    def update_transmitter(self, transmitter_id: str, **changes) -> TransmitterRecord:
        """Change a transmitter. While nothing was solved with it the record changes; once
        a posture or a probe calibration was, a change to what solving uses (parameters,
        channel, their source) makes a new version instead — the old record stays, so every
        stored result still names the parameters it was solved with, and
        :meth:`ProjectState.outdated` lists what to re-solve."""
        with self._lock:
            record = self._get("transmitters", transmitter_id)
            self._refuse_superseded(record)
            solving = {k for k in changes if k not in _UNVERSIONED_FIELDS}
            if solving and self._in_use(transmitter_id):
                return self._new_version("transmitters", "tx", record, changes)
            record = replace(record, **changes)
            self._update("transmitters", record, "edit transmitter", ", ".join(sorted(changes)))
            return record

    def update_array(self, array_id: str, **changes) -> ArrayRecord:
        """Change a receiver array (geometry, receiver IDs …), versioned as
        :meth:`update_transmitter`. Its geometry cannot change under a probe calibration
        (start the calibration over first)."""
        with self._lock:
            record = self._get("arrays", array_id)
            self._refuse_superseded(record)
            if record.probe_calibration is not None and {"array", "receiver_ids"} & set(changes):
                raise InputError(
                    "The array's geometry cannot change under a probe calibration.",
                    "Start the probe calibration over first (Probe calibration page).",
                )
            solving = {k for k in changes if k not in _UNVERSIONED_FIELDS}
            if solving and self._in_use(array_id):
                return self._new_version("arrays", "array", record, changes)
            record = replace(record, **changes)
            self._update("arrays", record, "edit receiver array", ", ".join(sorted(changes)))
            return record

    def _in_use(self, record_id: str) -> bool:
        state = self._state
        return any(record_id in (p.transmitter_id, p.array_id) for _, p in state.postures()) or any(
            a.calibration_transmitter_id == record_id for a in state.arrays.values()
        )

    def _refuse_superseded(self, record) -> None:
        if record.id in self._state.superseded():
            raise InputError(
                f"{record.id} is an old version of an instrument; a newer one replaced it.",
                "Edit the current version (the Instruments page shows it).",
            )

    def _new_version(self, collection: str, prefix: str, record, changes: dict):
        record_id, counters = self._new_id(prefix)
        extra = {}
        if collection == "arrays":  # the postures stay with the version they were solved with
            extra = {"calibration_postures": ()}
        new = replace(
            record,
            **changes,
            **extra,
            id=record_id,
            version=record.version + 1,
            supersedes=record.id,
        )
        what = "transmitter" if collection == "transmitters" else "receiver array"
        detail = f"version {new.version} replaces {record.id}: {', '.join(sorted(changes))}"
        self._update(collection, new, f"new {what} version", detail, next_ids=counters)
        return new

    def remove_transmitter(self, transmitter_id: str) -> None:
        with self._lock:
            self._get("transmitters", transmitter_id)
            users = [p.id for _, p in self._state.postures() if p.transmitter_id == transmitter_id]
            if users:
                raise InputError(
                    f"Transmitter {transmitter_id} is used by {len(users)} posture(s).",
                    "Remove those postures first, or keep the transmitter.",
                )
            self._remove("transmitters", transmitter_id, "remove transmitter")

    # ------------------------------------------------------------ arrays
    def add_array(
        self, array: ReceiverArray, receiver_ids=None, source: str = "entered", **fields
    ) -> ArrayRecord:
        ids = tuple(range(len(array))) if receiver_ids is None else tuple(receiver_ids)
        with self._lock:
            record_id, counters = self._new_id("array")
            record = ArrayRecord(record_id, array, ids, source, **fields)
            detail = f"{len(array)} receivers from {source}"
            self._update("arrays", record, "add receiver array", detail, next_ids=counters)
            return record

    def set_probe_calibration(
        self,
        array_id: str,
        calibration: ProbeCalibration,
        postures=(),
        calibrated_array: ReceiverArray | None = None,
        options=None,
    ) -> ArrayRecord:
        """Store a probe calibration, the postures it was solved from (and the options of
        :func:`core.station.probe.calibrate_probe`), and optionally the array re-expressed in the
        000 Table 2 frame it produced — the geometry used so far is then kept as
        ``calibration_array``."""
        with self._lock:
            record = self._get("arrays", array_id)
            postures = self._joining_calibration(record, postures)
            transmitters = {p.transmitter_id for p in postures}
            changes = {
                "probe_calibration": calibration,
                "calibration_postures": postures,
                "calibration_options": dict(options or {}),
                "calibration_transmitter_id": transmitters.pop() if len(transmitters) == 1 else "",
            }
            if calibrated_array is not None:
                changes.update(
                    array=calibrated_array, source="calibrated", calibration_array=record.array
                )
            record = replace(record, **changes)
            self._update("arrays", record, "calibrate probe", f"{len(postures)} postures")
            return record

    def set_calibration_postures(self, array_id: str, postures) -> ArrayRecord:
        """Keep the probe-calibration postures captured so far, before there is a calibration
        to accept, so that none is lost if the session ends. The array must not hold an
        accepted calibration (start over with :meth:`clear_probe_calibration`)."""
        with self._lock:
            record = self._get("arrays", array_id)
            if record.probe_calibration is not None:
                raise InputError(
                    f"Array {array_id} already has an accepted probe calibration.",
                    "Start the probe calibration over to capture new postures.",
                )
            postures = self._joining_calibration(record, postures)
            record = replace(record, calibration_postures=postures)
            self._update("arrays", record, "keep calibration postures", f"{len(postures)} postures")
            return record

    def clear_probe_calibration(self, array_id: str) -> ArrayRecord:
        """Start the probe calibration over: drop the calibration and its postures and go
        back to the geometry the postures were solved with."""
        with self._lock:
            record = self._get("arrays", array_id)
            geometry = record.calibration_array or record.array
            source = "entered" if record.source == "calibrated" else record.source
            record = replace(
                record,
                array=geometry,
                source=source,
                probe_calibration=None,
                calibration_postures=(),
                calibration_array=None,
                calibration_options={},
                calibration_transmitter_id="",
            )
            self._update("arrays", record, "start probe calibration over")
            return record

    def replace_probe_calibration(
        self, array_id: str, calibration: ProbeCalibration, options=None
    ) -> ArrayRecord:
        """Accept a probe calibration re-solved from the stored calibration postures."""
        with self._lock:
            changes = {"probe_calibration": calibration}
            if options is not None:
                changes["calibration_options"] = dict(options)
            record = replace(self._get("arrays", array_id), **changes)
            self._update(
                "arrays",
                record,
                "re-solve probe calibration",
                _options_text(changes.get("calibration_options", {})),
                points=self._points_resolved_for(array_id, record),
            )
            return record

    def _points_resolved_for(self, array_id: str, record: ArrayRecord) -> dict:
        """The points, those measured with ``array_id`` combined again: a point's estimate
        carries the tip's uncertainty (:func:`core.project.solve.solve_point`), so a new
        calibration changes it and the stored estimate must follow."""

        state = replace(self._state, arrays={**self._state.arrays, array_id: record})
        points = dict(state.points)
        for point in state.points.values():
            if point.estimate is None or not any(q.array_id == array_id for q in point.included):
                continue
            estimate = solve_point(state, point.id)
            points[point.id] = replace(point, estimate=estimate)
            state = replace(state, points=points)
        return points

    # ------------------------------------------------------------ re-solving
    def resolve_with_current_instruments(self) -> Outdated:
        """Re-solve everything :meth:`ProjectState.outdated` lists with the current
        instrument versions, from the stored raw events and each result's own settings:
        postures (probe calibration first, then the array it re-expresses), the probe
        calibration, the points' estimates, the dockings. One logged change; returns what
        was outdated. Old instrument versions stay in the project."""
        with self._lock:
            state = self._state
            outdated = state.outdated()
            if not outdated:
                raise InputError("Nothing was solved with an old instrument version.")
            arrays = dict(state.arrays)
            recalibrated: set[str] = set()
            for array in state.arrays.values():
                if not array.calibration_postures:
                    continue
                target = arrays[state.current_version_of("arrays", array.id).id]
                if not any(p.id in outdated.postures for p in array.calibration_postures):
                    continue
                geometry = target.calibration_array or target.array
                postures = tuple(
                    self._resolved(state, p, target, geometry) for p in array.calibration_postures
                )
                if target.id != array.id:
                    arrays[array.id] = replace(array, calibration_postures=())
                changes = {"calibration_postures": postures}
                if target.probe_calibration is not None:
                    draft = replace(target, calibration_postures=postures)
                    calibration = solve_probe_calibration(
                        replace(state, arrays={**arrays, target.id: draft}), target.id
                    )
                    changes["probe_calibration"] = calibration
                    changes["calibration_transmitter_id"] = postures[0].transmitter_id
                    if target.calibration_array is not None:
                        changes["array"] = calibration.calibrated_array(target.calibration_array)
                    recalibrated.add(target.id)
                arrays[target.id] = replace(target, **changes)
            state = replace(state, arrays=arrays)
            points = dict(state.points)
            for point in state.points.values():
                if point.id not in outdated.points:
                    continue
                postures = tuple(
                    self._resolved(state, p, None, None)
                    if p.id in outdated.postures or p.array_id in outdated.calibrations
                    else p
                    for p in point.postures
                )
                point = replace(point, postures=postures)
                points[point.id] = point
                state = replace(state, points=points)
                if point.estimate is not None and point.included:
                    points[point.id] = replace(point, estimate=solve_point(state, point.id))
                    state = replace(state, points=points)
            dockings = dict(state.dockings)
            for docking_id in outdated.dockings:
                record = state.dockings[docking_id]
                source = _docked_points(state, record)
                target = state.control_points[record.control_points_id].points
                draft = replace(
                    record, source=source, instruments=_docking_instruments(state, record)
                )
                dockings[docking_id] = replace(
                    draft, estimate=solve_docking(draft, target), solved_utc=utc_now()
                )
            self._commit(
                replace(state, dockings=dockings),
                "re-solve with new instruments",
                "",
                outdated.describe(),
            )
            return outdated

    def _resolved(self, state: ProjectState, posture: Posture, array, geometry) -> Posture:
        """``posture`` solved again from its raw events with the current version of its
        transmitter and of its array (or ``array`` and its ``geometry``)."""
        tx = state.current_version_of("transmitters", posture.transmitter_id)
        if array is None:
            array = state.arrays[state.current_version_of("arrays", posture.array_id).id]
        try:
            solution = solve_posture(posture.events, tx, array, posture.settings, geometry=geometry)
        except FieldCalError as error:
            raise InputError(
                f"Posture {posture.label or posture.id} cannot be solved with the new "
                f"instruments: {error}",
                "Check the values just entered (Undo brings the old ones back).",
            ) from error
        return replace(
            posture,
            transmitter_id=tx.id,
            array_id=array.id,
            averaged=solution.averaged,
            resection=solution.resection,
        )

    # ------------------------------------------------------------ points and postures
    def add_point(self, name: str, description: str = "") -> MeasuredPoint:
        with self._lock:
            self._check_unique_name(name)
            record_id, counters = self._new_id("point")
            point = MeasuredPoint(record_id, name.strip(), (), None, description)
            self._update("points", point, "add point", point.name, next_ids=counters)
            return point

    def rename_point(self, point_id: str, name: str) -> MeasuredPoint:
        with self._lock:
            point = self._get("points", point_id)
            self._check_unique_name(name, except_id=point_id)
            renamed = replace(point, name=name.strip())
            self._update("points", renamed, "rename point", f"{point.name} → {renamed.name}")
            return renamed

    def remove_point(self, point_id: str) -> None:
        with self._lock:
            self._get("points", point_id)
            self._remove("points", point_id, "remove point")

    def new_posture(
        self,
        *,
        transmitter_id: str,
        array_id: str,
        events: EventBlock | RawEvents,
        settings: SolveSettings | None = None,
        averaged=None,
        resection: ResectionResult | None = None,
        captured_utc: str | None = None,
        label: str = "",
        excluded: bool = False,
    ) -> Posture:
        """A posture record with a fresh id (not yet in the project): for
        :meth:`add_posture` or :meth:`set_probe_calibration`. ``excluded`` leaves it out of
        its estimate from the start (a resection that failed its global test), in the same
        step that adds it."""
        with self._lock:
            posture_id, counters = self._new_id("posture")
            self._state = replace(self._state, next_ids=counters)
            return Posture(
                posture_id,
                transmitter_id,
                array_id,
                self._raw(events),
                settings or SolveSettings(),
                averaged,
                resection,
                captured_utc or utc_now(),
                label,
                excluded=bool(excluded),
            )

    def add_posture(self, point_id: str, posture: Posture | None = None, **fields) -> Posture:
        """Add a posture to a point: a :class:`Posture` from :meth:`new_posture`, or the
        fields :meth:`new_posture` takes."""
        with self._lock:
            point = self._get("points", point_id)
            if posture is None:
                self._check_references(fields.get("transmitter_id"), fields.get("array_id"))
                posture = self.new_posture(**fields)
            posture = self._posture_from(posture)
            self._check_posture(posture)
            updated = replace(point, postures=(*point.postures, posture))
            detail = f"{posture.id}, {posture.events.count} events"
            self._update("points", updated, "add posture", detail)
            return posture

    def set_posture_excluded(self, point_id: str, posture_id: str, excluded: bool) -> Posture:
        with self._lock:
            point = self._get("points", point_id)
            posture = replace(point.posture(posture_id), excluded=bool(excluded))
            action = "exclude posture" if excluded else "include posture"
            self._replace_posture(point, posture, action)
            return posture

    def replace_posture_solution(
        self, point_id: str, posture_id: str, *, settings: SolveSettings, averaged, resection
    ) -> Posture:
        """Accept a re-solve (see :mod:`core.project.review`): the posture's stored result
        and settings are replaced; its raw events stay as they are."""
        with self._lock:
            point = self._get("points", point_id)
            posture = replace(
                point.posture(posture_id), settings=settings, averaged=averaged, resection=resection
            )
            self._replace_posture(point, posture, "re-solve posture", _settings_text(settings))
            return posture

    def remove_posture(self, point_id: str, posture_id: str) -> None:
        with self._lock:
            point = self._get("points", point_id)
            point.posture(posture_id)
            kept = tuple(p for p in point.postures if p.id != posture_id)
            self._update("points", replace(point, postures=kept), "remove posture", posture_id)

    def set_point_estimate(self, point_id: str, estimate, options=None) -> MeasuredPoint:
        """Store the combined estimate of a point (``options``: those it was combined with,
        of :func:`core.station.postures.combine_postures`)."""
        with self._lock:
            changes = {"estimate": estimate}
            if options is not None:
                changes["estimate_options"] = dict(options)
            point = replace(self._get("points", point_id), **changes)
            self._update("points", point, "estimate point", point.name)
            return point

    # ------------------------------------------------------------ control points, dockings
    def import_control_points(self, path, **options) -> ControlPointRecord:
        """Read a total-station file (CSV, TXT, GSI; see :mod:`core.docking.control_points`)
        and keep its points with the file's name and SHA-256. ``options`` go to the reader."""
        from pathlib import Path

        path = Path(path)
        points = read_control_points(path, **options)
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        return self.add_control_points(points, source_file=path.name, source_sha256=digest)

    def add_control_points(self, points: ControlPointSet, **fields) -> ControlPointRecord:
        if not isinstance(points, ControlPointSet):
            raise InputError("Control points must be a ControlPointSet.")
        fields.setdefault("imported_utc", utc_now())
        detail = f"{len(points)} points from {fields.get('source_file') or 'entry'}"
        return self.add_record(
            "control_points",
            lambda record_id: ControlPointRecord(record_id, points, **fields),
            "import control points",
            detail,
        )

    def add_docking(
        self,
        control_points_id: str,
        source: ControlPointSet,
        *,
        use=None,
        settings: DockingSettings | None = None,
        estimate=None,
        point_ids=None,
        label: str = "",
    ) -> DockingRecord:
        """Dock ``source`` (transmitter-frame points) to a control-point record; solved here
        with :func:`core.project.solve.solve_docking` unless ``estimate`` is given."""

        settings = settings or DockingSettings()
        with self._lock:
            target = self._get("control_points", control_points_id)
            point_ids = dict(point_ids or {})
            draft = DockingRecord(
                "",
                control_points_id,
                source,
                dict(use or {}),
                settings,
                None,
                point_ids,
                instruments=self._state.instruments_of_points(point_ids.values()),
            )
            estimate = estimate if estimate is not None else solve_docking(draft, target.points)
            record = self.add_record(
                "dockings",
                lambda record_id: replace(
                    draft, id=record_id, estimate=estimate, solved_utc=utc_now(), label=label
                ),
                "dock to control points",
                f"{control_points_id}, {len(source)} points",
            )
            return record

    def replace_docking_solution(
        self, docking_id: str, *, settings: DockingSettings, estimate, use=None
    ) -> DockingRecord:
        """Accept a re-solved docking (see :mod:`core.project.review`)."""
        with self._lock:
            record = self._get("dockings", docking_id)
            changes = {
                "settings": settings,
                "estimate": estimate,
                "solved_utc": utc_now(),
                "instruments": _docking_instruments(self._state, record),
            }
            if use is not None:
                changes["use"] = dict(use)
            updated = replace(record, **changes)
            self._update("dockings", updated, "re-solve docking", f"scale {settings.scale}")
            return updated

    # ------------------------------------------------------------ networks
    def add_network(
        self,
        problem: network.NetworkProblem,
        *,
        settings: NetworkSettings | None = None,
        calibration=None,
        postures=(),
        label: str = "",
    ) -> NetworkRecord:
        """Keep a network calibration; solved here (:func:`core.project.solve.solve_network`)
        unless ``calibration`` is given."""

        settings = settings or NetworkSettings()
        draft = NetworkRecord("", problem, settings, None, tuple(postures))
        calibration = calibration if calibration is not None else solve_network(draft)
        return self.add_record(
            "networks",
            lambda record_id: replace(
                draft, id=record_id, calibration=calibration, solved_utc=utc_now(), label=label
            ),
            "calibrate network",
            f"{len(problem.transmitters)} transmitters, {problem.angles.shape[1]} receivers",
        )

    def replace_network_solution(
        self, network_id: str, *, settings: NetworkSettings, calibration
    ) -> NetworkRecord:
        with self._lock:
            record = replace(
                self._get("networks", network_id),
                settings=settings,
                calibration=calibration,
                solved_utc=utc_now(),
            )
            self._update("networks", record, "re-solve network", _options_text(settings.options))
            return record

    # ------------------------------------------------------------ other collections
    def add_record(self, collection: str, make, action: str, detail: str = ""):
        """Add a record built by ``make(record_id)`` to ``control_points``, ``dockings`` or
        ``networks`` (their record types come from the solvers that make them)."""
        if collection not in ("control_points", "dockings", "networks"):
            raise InputError(f"Unknown record collection {collection!r}.")
        prefix = {"control_points": "cps", "dockings": "docking", "networks": "network"}
        with self._lock:
            record_id, counters = self._new_id(prefix[collection])
            record = make(record_id)
            self._update(collection, record, action, detail, next_ids=counters)
            return record

    def replace_record(self, collection: str, record, action: str, detail: str = ""):
        with self._lock:
            self._get(collection, record.id)
            self._update(collection, record, action, detail)
            return record

    def remove_record(self, collection: str, record_id: str, action: str) -> None:
        with self._lock:
            self._get(collection, record_id)
            self._remove(collection, record_id, action)

    # ------------------------------------------------------------ helpers
    def _get(self, collection: str, record_id: str):
        try:
            return getattr(self._state, collection)[record_id]
        except KeyError:
            raise InputError(f"The project has no {collection[:-1]} {record_id}.") from None

    def _remove(self, collection: str, record_id: str, action: str) -> None:
        records = dict(getattr(self._state, collection))
        del records[record_id]
        self._commit(replace(self._state, **{collection: records}), action, record_id)

    def _replace_posture(self, point: MeasuredPoint, posture: Posture, action, detail="") -> None:
        postures = tuple(posture if p.id == posture.id else p for p in point.postures)
        self._update("points", replace(point, postures=postures), action, detail or posture.id)

    def _check_unique_name(self, name: str, except_id: str | None = None) -> None:
        taken = {p.name for p in self._state.points.values() if p.id != except_id}
        if name.strip() in taken:
            raise InputError(f"There is already a point named {name.strip()!r}.")

    def _raw(self, events) -> RawEvents:
        if isinstance(events, RawEvents):
            return events
        if not isinstance(events, EventBlock):
            raise InputError("A posture's events must be an EventBlock or RawEvents.")
        if self.spool is None:
            return RawEvents.from_block(events)
        writer = self.spool.begin(events.tick_hz, events.source, events.metadata)
        # In records of SPOOL_RECORD_EVENTS: an hour's capture then costs a few MB of
        # transient memory to spool, and saving reads it back a record at a time.
        for start in range(0, len(events.events), SPOOL_RECORD_EVENTS):
            writer.append(events.events[start : start + SPOOL_RECORD_EVENTS])
        return RawEvents.from_spool(self.spool.path, writer.finish())

    def _posture_from(self, posture: Posture) -> Posture:
        if not isinstance(posture, Posture):
            raise InputError("Expected a Posture record (see Project.new_posture).")
        return posture

    def _check_references(self, transmitter_id, array_id) -> None:
        if transmitter_id not in self._state.transmitters:
            raise InputError(f"The posture names an unknown transmitter {transmitter_id}.")
        if array_id not in self._state.arrays:
            raise InputError(f"The posture names an unknown receiver array {array_id}.")

    def _joining_calibration(self, record: ArrayRecord, postures) -> tuple[Posture, ...]:
        """The postures of a probe calibration, checked: those the array already keeps stay
        as they are, new ones must be new to the project and of this array."""
        kept = {p.id: p for p in record.calibration_postures}
        joined = tuple(kept.get(p.id) or self._posture_from(p) for p in postures)
        for posture in joined:
            if posture.id not in kept:
                self._check_posture(posture, array_id=record.id)
        return joined

    def _check_posture(self, posture: Posture, array_id: str | None = None) -> None:
        state = self._state
        self._check_references(posture.transmitter_id, posture.array_id)
        if array_id is not None and posture.array_id != array_id:
            raise InputError(f"Posture {posture.id} was captured with another array.")
        if any(p.id == posture.id for _, p in state.postures()):
            raise InputError(f"Posture {posture.id} is already in the project.")
        if posture.events.block_id in state.raw_event_blocks():
            raise InputError("These raw events already belong to another posture.")


# Fields that describe an instrument without changing what a solve does with it.
_UNVERSIONED_FIELDS = frozenset({"serial", "notes"})


def _docking_instruments(state: ProjectState, record: DockingRecord) -> tuple[str, ...]:
    """The instrument versions of a docking solved again: its points' current ones, and for
    a point no longer in the project the versions it was docked with (it keeps its old
    coordinates, see :func:`_docked_points`)."""
    current = set(state.instruments_of_points(record.point_ids.values()))
    if any(point_id not in state.points for point_id in record.point_ids.values()):
        current |= set(record.instruments)
    return tuple(sorted(current))


def _docked_points(state: ProjectState, record: DockingRecord) -> ControlPointSet:
    """A docking's transmitter-frame points as the points' current estimates give them (a
    point no longer estimated keeps what it was docked with)."""
    old = record.source
    coordinates, covariances = [], []
    for k, name in enumerate(old.ids):
        point = state.points.get(record.point_ids.get(name, ""))
        if point is None or point.estimate is None:
            coordinates.append(old.coordinates[k])
            covariances.append(None if old.covariance is None else old.covariance[k])
        else:
            coordinates.append(point.estimate.point)
            covariances.append(point.estimate.covariance)
    known = all(c is not None for c in covariances)
    return ControlPointSet(
        tuple(old.ids),
        np.array(coordinates),
        frame=old.frame,
        covariance=np.array(covariances) if known else None,
    )


def _settings_text(settings: SolveSettings) -> str:
    sigma = "capture σ" if settings.sigma_source == "capture" else f"σ = {settings.sigma:g} rad"
    return f"{settings.method}, {sigma}, reject gross errors: {settings.reject_gross_errors}"


def _options_text(options) -> str:
    return ", ".join(f"{k}={v}" for k, v in sorted(options.items())) or "defaults"


def _current_user() -> str:
    try:
        return getpass.getuser()
    except (OSError, KeyError):  # no login name (a service, some containers)
        return "unknown"
