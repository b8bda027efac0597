"""Review of a saved project: a lazy summary, postures and raw events on demand, re-solving.

Opening a review reads the root attributes, the small records (transmitters, arrays, control
points, dockings, networks), the log and the catalog (``/catalog``: one row per posture and
per point) — never a posture's raw events and never the postures themselves, so a project of
hours of capture opens in a fraction of a second. A posture is decoded when asked for, its
events are read when asked for, and re-solving works on those without touching the file:
results come back as new objects; the stored originals change only if the user accepts a
result in an editable :class:`~core.project.model.Project` and saves.

The review never keeps the file open (a Windows save elsewhere could not replace it), and
notices when somebody saved the file since it was opened.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from core.capture.events import EventBlock
from core.project import records, schema, store
from core.project.codecs import H5_READ_ERRORS, DecodeError, Reader
from core.project.errors import CorruptProjectError, Problem, ProjectFileError
from core.project.lock import LockOwner, read_owner
from core.project.rawevents import RawEvents
from core.project.solve import (
    PostureSolution,
    solve_docking,
    solve_network,
    solve_point,
    solve_posture,
    solve_probe_calibration,
)


@dataclass(frozen=True, eq=False)
class ProjectSummary:
    """Everything a review lists, without any posture or raw event having been read."""

    path: Path
    size_bytes: int
    header: schema.FileHeader
    metadata: records.Metadata
    transmitters: tuple[records.TransmitterRecord, ...]
    arrays: tuple[records.ArrayRecord, ...]
    points: tuple[schema.PointIndex, ...]
    postures: tuple[schema.PostureIndex, ...]
    control_points: tuple
    dockings: tuple
    networks: tuple
    log: tuple[records.LogEntry, ...]
    locked_by: LockOwner | None  # someone has it open for editing right now
    problems: tuple[Problem, ...]

    @property
    def event_count(self) -> int:
        return sum(row.event_count for row in self.postures)

    @property
    def bytes_per_event(self) -> float:
        return self.size_bytes / max(self.event_count, 1)

    def postures_of(self, owner_id: str) -> tuple[schema.PostureIndex, ...]:
        return tuple(row for row in self.postures if row.owner_id == owner_id)


class ProjectReview:
    """A saved project opened read-only for review. Create with :meth:`open`."""

    def __init__(self, path: Path, summary: ProjectSummary, migrated: store.LoadedFile | None):
        self.path = path
        self.summary = summary
        self._rows = {row.posture_id: row for row in summary.postures}
        self._transmitters = {t.id: t for t in summary.transmitters}
        self._arrays = {a.id: a for a in summary.arrays}
        # Files of another schema version are read whole, through the migration, once.
        self._migrated = migrated

    @classmethod
    def open(cls, path) -> ProjectReview:
        """Open ``path`` for review: the same clear errors as opening it for editing, but no
        lock is taken and a lock held by someone else is only reported."""
        path = Path(path).absolute()
        store.sniff(path)
        try:
            file = h5py.File(path, "r", locking=False)
        except H5_READ_ERRORS as error:
            raise store.open_error(path, error) from None
        try:
            with file:
                header = schema.read_header(file, path)
                if header.older_than_current:
                    loaded = store.read_project_file(path)
                    summary = _summary_from_state(path, loaded)
                    return cls(path, summary, loaded)
                summary = _read_summary(file, path, header)
        except H5_READ_ERRORS as error:
            raise store.open_error(path, error) from None
        return cls(path, summary, None)

    # ------------------------------------------------------------ on demand
    def posture_row(self, posture_id: str) -> schema.PostureIndex:
        try:
            return self._rows[posture_id]
        except KeyError:
            raise ProjectFileError(self.path, f"The project has no posture {posture_id}.") from None

    def posture(self, posture_id: str) -> records.Posture:
        """One posture's record (settings, averaged angles, resection), its events left on
        disk."""
        row = self.posture_row(posture_id)
        if self._migrated is not None:
            return self._migrated.state.find_posture(posture_id)[1]
        with self._file() as file:
            reader = Reader(file, path=str(self.path))
            try:
                posture = reader.read_node(file[row.group])
            except (DecodeError, *H5_READ_ERRORS):
                posture = None
            if not isinstance(posture, records.Posture) or posture.id != posture_id:
                raise CorruptProjectError(
                    self.path,
                    f"Posture {posture_id} cannot be read from {self.path.name}.",
                    "Run a full check of the file (open it for editing) to see all problems.",
                    reader.problems,
                )
        return posture

    def raw_events(self, posture_id: str) -> RawEvents:
        """The handle on a posture's raw events (nothing is read yet)."""
        row = self.posture_row(posture_id)
        if self._migrated is not None:
            return self._migrated.state.find_posture(posture_id)[1].events
        return RawEvents(row.block_id, row.event_count, row.tick_hz).in_file(self.path)

    def events(self, posture_id: str) -> EventBlock:
        """A posture's raw sweep events, read now."""
        self._check_unchanged()
        return self.raw_events(posture_id).load()

    def transmitter(self, transmitter_id: str) -> records.TransmitterRecord:
        return self._transmitters[transmitter_id]

    def array(self, array_id: str) -> records.ArrayRecord:
        return self._arrays[array_id]

    def record(self, collection: str, record_id: str):
        """A control-point set, docking or network record by id."""
        records = {r.id: r for r in getattr(self.summary, collection)}
        try:
            return records[record_id]
        except KeyError:
            raise ProjectFileError(self.path, f"The project has no {record_id}.") from None

    def point(self, point_id: str) -> records.MeasuredPoint:
        """One measured point with all its postures (events left on disk)."""
        if self._migrated is not None:
            return self._migrated.state.points[point_id]
        with self._file() as file:
            reader = Reader(file, path=str(self.path))
            try:
                point = reader.read_node(file[f"/points/{point_id}"])
            except (DecodeError, *H5_READ_ERRORS):
                point = None
        if not isinstance(point, records.MeasuredPoint):
            raise ProjectFileError(self.path, f"The project has no readable point {point_id}.")
        return point

    def points(self) -> tuple[records.MeasuredPoint, ...]:
        """Every measured point with its stored estimate, in one opening of the file and
        *without its postures* (``postures`` is empty: the catalog lists them, and
        :meth:`posture` reads one) — what a report of hundreds of points needs."""
        if self._migrated is not None:
            return tuple(
                dataclasses.replace(p, postures=()) for p in self._migrated.state.points.values()
            )
        out = []
        with self._file() as file:
            reader = Reader(file, path=str(self.path))
            for row in self.summary.points:
                try:
                    point = reader.read_node(file[f"/points/{row.point_id}"], without=("postures",))
                except (DecodeError, KeyError, *H5_READ_ERRORS):
                    point = None
                if not isinstance(point, records.MeasuredPoint):
                    raise ProjectFileError(
                        self.path, f"The project has no readable point {row.point_id}."
                    )
                out.append(point)
        return tuple(out)

    # ------------------------------------------------------------ re-solving
    def resolve_posture(
        self, posture_id: str, settings: records.SolveSettings | None = None
    ) -> PostureSolution:
        """A posture solved again from its raw events — with its stored settings (which
        reproduces the stored result) or with ``settings``. Nothing is written."""
        posture = self.posture(posture_id)
        array = self.array(posture.array_id)
        return solve_posture(
            posture.events,
            self.transmitter(posture.transmitter_id),
            array,
            settings or posture.settings,
            geometry=array.geometry_of(posture),
        )

    def resolve_point(self, point_id: str, options=None):
        """A point's combined estimate from its stored postures (nothing is written)."""
        point = self.point(point_id)
        return solve_point(self._small_state(points={point.id: point}), point_id, options)

    def resolve_probe_calibration(self, array_id: str, options=None):
        """An array's probe calibration from its stored calibration postures."""
        return solve_probe_calibration(self._small_state(), array_id, options)

    def _small_state(self, **collections) -> records.ProjectState:
        header = self.summary.header
        return records.ProjectState(
            header.project_id,
            header.created_utc,
            self.summary.metadata,
            transmitters=self._transmitters,
            arrays=self._arrays,
            **collections,
        )

    def check_reproducible(self, *, rtol: float = 1e-8) -> tuple[str, ...]:
        """Solve every stored result again from what the file holds, with its stored
        settings, and list each one that does not come out the same (empty: all do)."""
        differences = []
        for row in self.summary.postures:
            posture = self.posture(row.posture_id)
            if posture.resection is None:
                continue
            again = self.resolve_posture(row.posture_id)
            differences += _differ(
                f"posture {row.posture_id}", posture.resection, again.resection, rtol
            )
            if posture.averaged is not None:
                differences += _differ(
                    f"posture {row.posture_id} averaging", posture.averaged, again.averaged, rtol
                )
        for row in self.summary.points:
            if row.has_estimate:
                stored = self.point(row.point_id).estimate
                differences += _differ(
                    f"point {row.name}", stored, self.resolve_point(row.point_id), rtol
                )
        for array in self.summary.arrays:
            if array.probe_calibration is not None:
                again = self.resolve_probe_calibration(array.id)
                differences += _differ(
                    f"probe calibration {array.id}", array.probe_calibration, again, rtol
                )
        for docking in self.summary.dockings:
            if docking.estimate is not None:
                again = self.resolve_docking(docking.id)
                differences += _differ(f"docking {docking.id}", docking.estimate, again, rtol)
        for net in self.summary.networks:
            if net.calibration is not None:
                again = self.resolve_network(net.id)
                differences += _differ(f"network {net.id}", net.calibration, again, rtol)
        return tuple(differences)

    def resolve_docking(self, docking_id: str, settings: records.DockingSettings | None = None):
        """The docking solved again from its stored inputs — with its own settings (which
        reproduces the stored estimate) or with ``settings``. Nothing is written."""
        record = self.record("dockings", docking_id)
        control_points = self.record("control_points", record.control_points_id)
        return solve_docking(record, control_points.points, settings)

    def resolve_network(self, network_id: str, settings: records.NetworkSettings | None = None):
        """The network calibrated again from its stored problem (nothing is written)."""
        return solve_network(self.record("networks", network_id), settings)

    def full_check(self) -> tuple[Problem, ...]:
        """Decode every record and read every raw event: all problems of the file at once."""
        return store.read_project_file(self.path, deep=True).problems

    # ------------------------------------------------------------ helpers
    def _file(self) -> h5py.File:
        self._check_unchanged()
        try:
            return h5py.File(self.path, "r", locking=False)
        except H5_READ_ERRORS as error:
            raise store.open_error(self.path, error) from None
        except FileNotFoundError:
            raise ProjectFileError(self.path, f"{self.path.name} is no longer there.") from None

    def _check_unchanged(self) -> None:
        """Refuse to mix two versions of the file: somebody may have saved it meanwhile."""
        try:
            with h5py.File(self.path, "r", locking=False) as file:
                header = schema.read_header(file, self.path)
        except (OSError, *H5_READ_ERRORS):
            header = None
        before = self.summary.header
        if header is None or (header.project_id, header.revision, header.modified_utc) != (
            before.project_id,
            before.revision,
            before.modified_utc,
        ):
            raise ProjectFileError(
                self.path,
                f"{self.path.name} was changed since this review was opened.",
                "Open the review again to see the saved version.",
            )


def _read_summary(file: h5py.File, path: Path, header: schema.FileHeader) -> ProjectSummary:
    reader = Reader(file, path=str(path))
    metadata = schema.read_metadata(reader) or records.Metadata()
    small = {}
    for name in ("transmitters", "arrays", "control_points", "dockings", "networks"):
        collection = schema.read_collection(reader, file, name)
        small[name] = tuple(collection.values())
    log = schema.read_log(reader)
    catalog = schema.read_catalog(reader)
    if catalog is None:
        # An older or damaged catalog: decode the points instead (slower, still correct).
        reader.problem(
            f"/{schema.CATALOG_GROUP}", "is missing; postures were read instead", "warning"
        )
        points = schema.read_collection(reader, file, "points")
        state = records.ProjectState(
            header.project_id,
            header.created_utc,
            metadata,
            transmitters={t.id: t for t in small["transmitters"]},
            arrays={a.id: a for a in small["arrays"]},
            points=points,
        )
        catalog = schema.build_catalog(state)
    postures, points = catalog
    return ProjectSummary(
        path,
        path.stat().st_size,
        header,
        metadata,
        small["transmitters"],
        small["arrays"],
        points,
        postures,
        small["control_points"],
        small["dockings"],
        small["networks"],
        log,
        read_owner(path),
        tuple(reader.problems),
    )


def _summary_from_state(path: Path, loaded: store.LoadedFile) -> ProjectSummary:
    state = loaded.state
    postures, points = schema.build_catalog(state)
    return ProjectSummary(
        path,
        path.stat().st_size,
        loaded.header,
        state.metadata,
        tuple(state.transmitters.values()),
        tuple(state.arrays.values()),
        points,
        postures,
        tuple(state.control_points.values()),
        tuple(state.dockings.values()),
        tuple(state.networks.values()),
        state.log,
        read_owner(path),
        loaded.problems,
    )


#: Fields that measure rounding itself (‖RᵀR − I‖ is a few ulp whatever the data): they
#: differ between numpy/LAPACK builds without the result differing.
_ROUNDING_DIAGNOSTICS = frozenset({"orthonormality_error"})


def _nan_by_default(record, name: str) -> bool:
    """Whether field ``name`` of ``record``'s type defaults to NaN ("not recorded")."""
    default = record.__dataclass_fields__[name].default
    return isinstance(default, float) and math.isnan(default)


def _differ(what: str, stored, again, rtol: float) -> list[str]:
    """Names of the array fields of two results that differ beyond ``rtol``.

    An array is compared against its own largest magnitude, not element by element: a
    solver's rounding is relative to the size of the vector it solves for, so a residual
    that is nearly zero carries the same absolute error as the large ones beside it.
    """
    out = []
    for name in stored.__dataclass_fields__:
        if name in _ROUNDING_DIAGNOSTICS:
            continue
        a, b = getattr(stored, name), getattr(again, name, None)
        if isinstance(a, np.ndarray) and a.dtype.kind in "biuf":
            same = a.shape == np.shape(b)
            if same and a.size:
                finite = np.abs(a[np.isfinite(a)])
                scale = float(finite.max()) if finite.size else 0.0
                same = np.allclose(a, b, rtol=rtol, atol=rtol * scale, equal_nan=True)
        elif isinstance(a, float):
            if math.isnan(a) and _nan_by_default(stored, name):
                continue  # a diagnostic added later: results stored before it lack it
            same = isinstance(b, float) and (
                np.isclose(a, b, rtol=rtol, atol=0) or (np.isnan(a) and np.isnan(b))
            )
        else:
            continue
        if not same:
            out.append(f"{what}: {name} differs")
    return out
