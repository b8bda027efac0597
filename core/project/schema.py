"""The project file's layout: format name, schema version, header, catalog, validation,
and the migrations that read older layouts. See ``docs/project-format.md``.

Versioning. ``schema_version`` is the layout this file was written in;
``readable_by_schema`` is the oldest layout whose readers can still read it correctly (a
later version that only *adds* groups or optional fields keeps it, so an older FieldCal may
open the file read-only and ignore what it does not know). Writing a file of a newer schema is
always refused: it would drop what this program does not understand.
"""

from __future__ import annotations

import importlib.metadata
import itertools
import json
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from core.project import records
from core.project import types as _types  # noqa: F401 — registers every storable type
from core.project.codecs import (
    H5_READ_ERRORS,
    REGISTRY,
    TAG_ATTR,
    DecodeError,
    Reader,
    Writer,
    decode_text,
    encode_text,
    register,
    write_text_attribute,
)
from core.project.errors import (
    CorruptProjectError,
    NewerSchemaError,
    NotAProjectError,
    Problem,
    UnsupportedSchemaError,
)
from core.project.rawevents import EVENTS_GROUP, InFile

FORMAT_NAME = "FieldCal project"
#: Schema history:
#:
#: 1. The first layout: every record and container a group of its own, every array of a
#:    record an attribute of its own.
#: 2. A record's nested records and containers are described in its own tag and all their
#:    small arrays packed into one attribute (``codecs.PACK_ATTR``): a posture is one group
#:    instead of five, with two attributes instead of twenty-six, which makes writing and
#:    reading the records two to three times faster. A schema-2 reader still reads every form
#:    of schema 1 (a record too large for its header still stores that way), so migrating
#:    a schema-1 file is a copy; schema-1 readers cannot read schema 2.
SCHEMA_VERSION = 2
READABLE_BY_SCHEMA = 2
#: File roles: a project the user saved, or an autosave in a recovery folder (whose raw
#: events may stay in the spool next to it).
ROLES = ("project", "autosave")

METADATA_TEXT = ("project_name", "site", "operator", "notes", "length_unit", "angle_unit")
HEADER_ATTRS = (
    "format",
    "schema_version",
    "readable_by_schema",
    "program",
    "program_version",
    "created_utc",
    "modified_utc",
    "project_id",
    "file_role",
    "revision",
)
CATALOG_GROUP = "catalog"
LOG_GROUP = "log"
NEXT_IDS_GROUP = "next_ids"
#: HDF5 library version bounds: 1.10 object headers and chunk indices carry checksums, and
#: every HDF5 from 1.10 on (2017) reads them.
LIBVER = ("v110", "v110")


def program_version() -> str:
    try:
        return importlib.metadata.version("fieldcal")
    except importlib.metadata.PackageNotFoundError:
        return "0+unknown"


# ---------------------------------------------------------------------------- header
@dataclass(frozen=True)
class FileHeader:
    format: str
    schema_version: int
    readable_by_schema: int
    program: str
    program_version: str
    created_utc: str
    modified_utc: str
    project_id: str
    file_role: str
    revision: int

    @property
    def newer_than_supported(self) -> bool:
        return self.schema_version > SCHEMA_VERSION

    @property
    def older_than_current(self) -> bool:
        return self.schema_version < SCHEMA_VERSION


def _text(value) -> str:
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    return str(value)


def write_header(
    file: h5py.File, state: records.ProjectState, role: str, modified_utc: str
) -> None:
    texts = {
        "format": FORMAT_NAME,
        "program": "FieldCal",
        "program_version": program_version(),
        "created_utc": state.created_utc,
        "modified_utc": modified_utc,
        "project_id": state.project_id,
        "file_role": role,
    }
    for name, text in texts.items():
        write_text_attribute(file, name, text)
    file.attrs["schema_version"] = np.int64(SCHEMA_VERSION)
    file.attrs["readable_by_schema"] = np.int64(READABLE_BY_SCHEMA)
    file.attrs["revision"] = np.int64(state.revision)


def read_header(file: h5py.File, path) -> FileHeader:
    """The root attributes, or :class:`NotAProjectError` / :class:`NewerSchemaError`."""
    path = Path(path)
    attrs = file.attrs
    try:
        fmt = _text(attrs["format"]) if "format" in attrs else None
    except H5_READ_ERRORS:
        fmt = None
    if fmt != FORMAT_NAME:
        try:
            program = _text(attrs["program"]) if "program" in attrs else None
        except H5_READ_ERRORS:
            program = None
        found = f" (its format tag says {fmt!r})" if fmt else ""
        by = f", written by {program}" if program else ""
        raise NotAProjectError(
            path,
            f"{path.name} is an HDF5 file{by}, but not a FieldCal project{found}.",
            "Open a .fieldcal project file; other HDF5 data cannot be imported as a project.",
        )
    try:
        values = {name: attrs[name] for name in HEADER_ATTRS}
        header = FileHeader(
            _text(values["format"]),
            int(values["schema_version"]),
            int(values["readable_by_schema"]),
            _text(values["program"]),
            _text(values["program_version"]),
            _text(values["created_utc"]),
            _text(values["modified_utc"]),
            _text(values["project_id"]),
            _text(values["file_role"]),
            int(values["revision"]),
        )
    except (*H5_READ_ERRORS, KeyError) as error:
        raise CorruptProjectError(
            path,
            f"The header of {path.name} is incomplete or damaged ({error}).",
            "Open the backup copy of the project (the .bak file next to it).",
        ) from None
    if header.readable_by_schema > SCHEMA_VERSION:
        raise NewerSchemaError(
            path,
            f"{path.name} was written by FieldCal {header.program_version} in project format "
            f"{header.schema_version}, which only FieldCal versions that read format "
            f"{header.readable_by_schema} or newer can open; this FieldCal "
            f"({program_version()}) reads format {SCHEMA_VERSION}.",
            "Open it with a newer FieldCal.",
            file_version=header.schema_version,
            supported=SCHEMA_VERSION,
        )
    return header


# ---------------------------------------------------------------------------- catalog
@dataclass(frozen=True)
class PostureIndex:
    """One row of ``/catalog/postures``: what a review lists without opening postures."""

    posture_id: str
    group: str  # the posture's HDF5 group, for reading it alone
    owner_id: str  # the point, or the array for a probe-calibration posture
    owner_kind: str  # "point" or "calibration"
    owner_name: str
    label: str
    transmitter_id: str
    array_id: str
    block_id: str
    event_count: int
    tick_hz: float
    captured_utc: str
    excluded: bool
    solved: bool
    probe_x: float  # mm, tx frame; NaN when not solved
    probe_y: float
    probe_z: float
    probe_sx: float  # standard deviations, mm
    probe_sy: float
    probe_sz: float
    rms_rad: float
    variance_factor: float
    receivers_used: int


@dataclass(frozen=True)
class PointIndex:
    """One row of ``/catalog/points``."""

    point_id: str
    name: str
    posture_count: int
    event_count: int
    has_estimate: bool


register(PostureIndex, "fieldcal.PostureIndex", 1, table=True)
register(PointIndex, "fieldcal.PointIndex", 1, table=True)


def posture_index(group, owner_id, owner_kind, owner_name, p: records.Posture) -> PostureIndex:
    r = p.resection
    nan = float("nan")
    probe = r.translation if r is not None else (nan, nan, nan)
    std = r.probe_std if r is not None else (nan, nan, nan)
    return PostureIndex(
        p.id,
        group,
        owner_id,
        owner_kind,
        owner_name,
        p.label,
        p.transmitter_id,
        p.array_id,
        p.events.block_id,
        p.events.count,
        p.events.tick_hz,
        p.captured_utc,
        p.excluded,
        r is not None,
        *(float(v) for v in probe),
        *(float(v) for v in std),
        r.rms_rad if r is not None else nan,
        float(r.variance_factor) if r is not None else nan,
        int(np.count_nonzero(r.used)) if r is not None else 0,
    )


def build_catalog(
    state: records.ProjectState,
) -> tuple[tuple[PostureIndex, ...], tuple[PointIndex, ...]]:
    postures = []
    for array in state.arrays.values():
        for i, p in enumerate(array.calibration_postures):
            group = f"/arrays/{array.id}/calibration_postures/{i}"
            postures.append(
                posture_index(group, array.id, "calibration", array.serial or array.id, p)
            )
    points = []
    for point in state.points.values():
        for i, p in enumerate(point.postures):
            group = f"/points/{point.id}/postures/{i}"
            postures.append(posture_index(group, point.id, "point", point.name, p))
        points.append(
            PointIndex(
                point.id,
                point.name,
                len(point.postures),
                sum(p.events.count for p in point.postures),
                point.estimate is not None,
            )
        )
    return tuple(postures), tuple(points)


# ---------------------------------------------------------------------------- state ↔ file
def write_state(writer: Writer, state: records.ProjectState, role: str, modified_utc: str) -> None:
    """Write the whole project into the (new, empty) file of ``writer``."""
    file = writer.file
    write_header(file, state, role, modified_utc)
    write_metadata(writer, state.metadata)
    for name in records.COLLECTIONS:
        writer.write(file, name, dict(getattr(state, name)))
    writer.write(file, LOG_GROUP, state.log)
    writer.write(file, NEXT_IDS_GROUP, dict(state.next_ids))
    file.require_group(EVENTS_GROUP)
    postures, points = build_catalog(state)
    catalog = writer.group(file, CATALOG_GROUP)
    writer.write(catalog, "postures", postures)
    writer.write(catalog, "points", points)


def write_metadata(writer: Writer, metadata: records.Metadata) -> None:
    """Site metadata as plain root attributes (any HDF5 tool shows them); the instruments as
    the table ``/instruments``."""
    for name in METADATA_TEXT:  # escaped: a NUL (pasted into the notes) must come back
        write_text_attribute(writer.file, name, encode_text(getattr(metadata, name)))
    writer.write(writer.file, "instruments", metadata.instruments)


def read_metadata(reader: Reader) -> records.Metadata | None:
    file = reader.file
    values = {}
    try:
        for name in METADATA_TEXT:
            if name in file.attrs:
                values[name] = decode_text(_text(file.attrs[name]))
            else:
                reader.problem(f"/@{name}", "is missing", "warning")
        # Always written (an empty table too): missing, it was deleted, not defaulted.
        values["instruments"] = reader.read_member(file, "instruments")
    except DecodeError:
        pass
    except H5_READ_ERRORS as error:
        reader.problem("/", f"site metadata cannot be read ({error})")
    spec = REGISTRY.by_class(records.Metadata)
    try:
        return reader.construct("/", spec, values, spec.version)
    except DecodeError:
        return None


def read_state(reader: Reader, header: FileHeader) -> records.ProjectState:
    """Decode everything but raw event data; unreadable records are left out and reported
    in ``reader.problems``."""
    file = reader.file
    metadata = read_metadata(reader) or records.Metadata()
    collections = {}
    for name in records.COLLECTIONS:
        collections[name] = read_collection(reader, file, name)
    log = read_log(reader)
    try:
        next_ids = reader.read_member(file, NEXT_IDS_GROUP)
    except DecodeError:
        next_ids = {}
    state = records.ProjectState(
        header.project_id,
        header.created_utc,
        metadata,
        log=log,
        next_ids=next_ids if isinstance(next_ids, dict) else {},
        revision=header.revision,
        **collections,
    )
    return _repair_next_ids(state)


def read_log(reader: Reader) -> tuple[records.LogEntry, ...]:
    file = reader.file
    if not reader.has_member(file, LOG_GROUP):
        reader.problem(f"/{LOG_GROUP}", "is missing")
        return ()
    try:
        log = reader.read_member(file, LOG_GROUP)
    except DecodeError:
        return ()
    if not isinstance(log, tuple) or not all(isinstance(e, records.LogEntry) for e in log):
        reader.problem(f"/{LOG_GROUP}", "is not a table of log entries")
        return ()
    return log


def read_collection(reader: Reader, file, name: str) -> dict:
    if name not in file:
        reader.problem(f"/{name}", "is missing")
        return {}
    try:
        records = reader.read_mapping(file[name], salvage=True)
    except DecodeError:
        return {}
    except H5_READ_ERRORS as error:
        reader.problem(f"/{name}", f"cannot be read ({error})")
        return {}
    wrong = [key for key, record in records.items() if getattr(record, "id", None) != key]
    for key in wrong:
        reader.problem(f"/{name}/{key}", "is stored under another record's id")
        del records[key]
    return records


def _repair_next_ids(state: records.ProjectState) -> records.ProjectState:
    """Id counters at least as high as every id in use, so that no id is ever reused."""
    counters = dict(state.next_ids)
    ids = [r.id for c in records.COLLECTIONS for r in getattr(state, c).values()]
    ids += [p.id for _, p in state.postures()]
    for record_id in ids:
        prefix, _, number = record_id.rpartition("-")
        if number.isdigit():
            counters[prefix] = max(counters.get(prefix, 0), int(number))
    if counters == dict(state.next_ids):
        return state
    from dataclasses import replace

    return replace(state, next_ids=counters)


def read_catalog(reader: Reader) -> tuple[tuple[PostureIndex, ...], tuple[PointIndex, ...]] | None:
    file = reader.file
    try:
        catalog = file[CATALOG_GROUP]
        postures = reader.read_member(catalog, "postures")
        points = reader.read_member(catalog, "points")
    except (DecodeError, *H5_READ_ERRORS):
        return None
    return tuple(postures), tuple(points)


# ---------------------------------------------------------------------------- validation
def check_state(state: records.ProjectState, *, role: str = "project", path=None) -> list[Problem]:
    """Everything that is wrong across records (each record checks itself when built)."""
    problems: list[Problem] = []

    def add(location, message, severity="error"):
        problems.append(Problem(location, message, severity))

    seen_blocks: dict[str, str] = {}
    seen_postures: set[str] = set()
    for owner, p in state.postures():
        where = f"/{'arrays' if owner in state.arrays else 'points'}/{owner}/{p.id}"
        if p.id in seen_postures:
            add(where, f"posture id {p.id} is used twice")
        seen_postures.add(p.id)
        if p.transmitter_id not in state.transmitters:
            add(where, f"names transmitter {p.transmitter_id}, which the project does not have")
        array = state.arrays.get(p.array_id)
        if array is None:
            add(where, f"names receiver array {p.array_id}, which the project does not have")
        elif owner in state.arrays and owner != p.array_id:
            add(where, "is a calibration posture of another array")
        if array is not None and p.resection is not None:
            n = len(array.array)
            if p.resection.residuals.shape != (n, 2):
                add(where, f"has a resection for {len(p.resection.residuals)} receivers, not {n}")
        other = seen_blocks.get(p.events.block_id)
        if other is not None:
            add(where, f"shares its raw events with posture {other}")
        seen_blocks[p.events.block_id] = p.id
        if role == "project" and path is not None:
            loc = p.events.location
            if not isinstance(loc, InFile) or Path(loc.path) != Path(path).resolve():
                add(where, "refers to raw events outside the project file")
        if p.events.count == 0:
            add(where, "has no raw events", "warning")
    names = [pt.name for pt in state.points.values()]
    for name in {n for n in names if names.count(n) > 1}:
        add("/points", f"two points are named {name!r}")
    times = [e.time_utc for e in state.log]
    if any(b < a for a, b in itertools.pairwise(times)):
        add(f"/{LOG_GROUP}", "entries are not in time order (a clock was changed?)", "warning")
    return problems


def check_catalog(state: records.ProjectState, catalog) -> list[Problem]:
    if catalog is None:
        return [
            Problem(f"/{CATALOG_GROUP}", "is missing or unreadable; rebuilt on save", "warning")
        ]
    expected = build_catalog(state)
    if _catalog_key(expected) != _catalog_key(catalog):
        return [
            Problem(f"/{CATALOG_GROUP}", "does not match the records; rebuilt on save", "warning")
        ]
    return []


def _catalog_key(catalog):
    postures, points = catalog
    return (
        [(r.posture_id, r.group, r.block_id, r.event_count, r.excluded) for r in postures],
        [(r.point_id, r.name, r.posture_count) for r in points],
    )


# ---------------------------------------------------------------------------- migrations
#: ``MIGRATIONS[v](source, target)`` turns a file of schema ``v`` (open read-only) into the
#: layout of schema ``v + 1`` in the empty in-memory file ``target``; it starts with
#: :func:`copy_for_migration`, so raw events are never copied (``target`` links to them in
#: the original) and migrating an hour of capture costs neither time nor memory.
MIGRATIONS: dict[int, Callable[[h5py.File, h5py.File], None]] = {}


def copy_for_migration(source: h5py.File, target: h5py.File) -> None:
    """The start of every migration: ``target`` gets all of ``source`` except the raw
    events, which are replaced by references to them in the original file (so that nothing
    large is copied and the original is never modified)."""
    original = str(Path(source.filename).resolve())

    def copy(src: h5py.Group, dst: h5py.Group) -> None:
        for name, value in src.attrs.items():
            dst.attrs[name] = value
        for name in src:
            item = src[name]
            if isinstance(item, h5py.Group):
                if src.name == "/" and name == EVENTS_GROUP:
                    continue
                copy(item, dst.create_group(name))
                continue
            tag = _tag_text(item)
            if '"fieldcal.RawEvents"' in tag:
                reference = dst.create_group(name)
                fields = json.loads(tag)["fields"]
                fields.update(
                    count=int(item.shape[0]),
                    location_kind="file",
                    location_path=original,
                    location_dataset=f"/{EVENTS_GROUP}/{fields['block_id']}",
                )
                write_text_attribute(
                    reference,
                    TAG_ATTR,
                    json.dumps({"type": "fieldcal.RawEvents", "version": 1, "fields": fields}),
                )
            else:
                src.copy(item, dst, name)

    copy(source, target)


def _migrate_1_to_2(source: h5py.File, target: h5py.File) -> None:
    """Schema 2 reads schema 1's records as they are (it only writes them more compactly):
    the copy is the migration, and the next save writes the new form."""
    copy_for_migration(source, target)


MIGRATIONS[1] = _migrate_1_to_2


def _tag_text(obj) -> str:
    value = obj.attrs.get(TAG_ATTR, b"")
    return value.decode("utf-8") if isinstance(value, bytes) else str(value)


def migrate_in_memory(file: h5py.File, header: FileHeader, path) -> h5py.File:
    """An in-memory file holding ``file``'s project in the current layout."""
    missing = [v for v in range(header.schema_version, SCHEMA_VERSION) if v not in MIGRATIONS]
    if missing:
        raise UnsupportedSchemaError(
            path,
            f"{Path(path).name} is in project format {header.schema_version} (written by "
            f"FieldCal {header.program_version}), which this FieldCal can no longer read.",
            "Open and save it with an intermediate FieldCal version first.",
        )
    current = file
    for version in range(header.schema_version, SCHEMA_VERSION):
        target = h5py.File(
            f"{Path(path).name}.schema{version + 1}.{uuid.uuid4().hex}",
            "w",
            driver="core",
            backing_store=False,
            libver=LIBVER,
            track_order=True,
        )
        MIGRATIONS[version](current, target)
        target.attrs["schema_version"] = np.int64(version + 1)
        if current is not file:
            current.close()
        current = target
    return current
