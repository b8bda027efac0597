"""Saving and opening project files safely.

Saving never modifies the project file in place. :func:`write_project_file`

0. refuses a read-only disk, or one with less free space than the save needs (an upper
   estimate plus a margin), saying how much is needed and where; then reserves that space
   for a temporary file (HDF5 cannot recover from a write that fails half-way on a full
   disk: it keeps objects open and crashes the program at exit);
1. writes the whole project into that temporary file in the same folder (so the final
   rename stays on one file system), streaming raw events chunk by chunk;
2. flushes it to the disk (``fsync``);
3. reopens it from the disk and checks it: header, every record, the catalog, and every raw
   event block written in this save (compared with the CRC-32 of what was written);
4. keeps the previous version as ``<name>.bak`` (a hard link, so the old file is never
   absent; a copy where the file system has no hard links);
5. renames the temporary file over the project (atomic on POSIX and Windows);
6. flushes the folder, so that the rename itself survives a power cut.

A kill at any moment leaves the project file either complete old or complete new; a
leftover temporary file is removed by the next save. Everything here runs on the caller's
thread: the GUI calls it from its one I/O thread.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import glob
import os
import shutil
import socket
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import h5py

from core.capture.events import SWEEP_EVENT_DTYPE
from core.project import model, records, schema
from core.project.chunks import ChunkEncodingError
from core.project.codecs import H5_READ_ERRORS, Reader, WriteOptions, Writer
from core.project.errors import (
    CorruptProjectError,
    LockUnavailableError,
    NewerSchemaError,
    NotAProjectError,
    Problem,
    ProjectFileError,
    ProjectNotFoundError,
    ProjectSaveError,
    ReadOnlyProjectError,
    describe_write_failure,
    is_hdf5_write_failure,
)
from core.project.lock import ProjectLock, pid_alive
from core.project.rawevents import EVENTS_GROUP, BlockWriter, InFile, InMemory

PROJECT_SUFFIX = ".fieldcal"
BACKUP_SUFFIX = ".bak"
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
VERIFY_LEVELS = ("structure", "new", "full")
_TEMP_MAX_AGE_S = 24 * 3600


@dataclass(frozen=True)
class SaveReport:
    """What a save did."""

    path: Path
    revision: int
    blocks: frozenset[str]  # raw-event blocks now in the file
    backup: Path | None
    size_bytes: int
    event_count: int
    seconds: float
    verified: str


@dataclass(frozen=True)
class LoadedFile:
    """A project file read into memory (raw events stay on disk)."""

    path: Path
    state: records.ProjectState
    header: schema.FileHeader
    problems: tuple[Problem, ...]
    migrated_from: int | None

    @property
    def errors(self) -> tuple[Problem, ...]:
        return tuple(p for p in self.problems if p.severity == "error")


def backup_path(path) -> Path:
    path = Path(path)
    return path.with_name(path.name + BACKUP_SUFFIX)


def migration_backup_path(path, version: int) -> Path:
    """Where the original of a migrated file is kept: never overwritten by later saves."""
    path = Path(path)
    candidate = path.with_name(f"{path.name}.schema{version}{BACKUP_SUFFIX}")
    n = 2
    while candidate.exists():
        candidate = path.with_name(f"{path.name}.schema{version}-{n}{BACKUP_SUFFIX}")
        n += 1
    return candidate


# ---------------------------------------------------------------------------- writing
def write_project_file(
    state: records.ProjectState,
    path,
    *,
    role: str = "project",
    options: WriteOptions | None = None,
    backup: Path | None = None,
    verify: str = "new",
    events_mode: str = "embed",
) -> SaveReport:
    """Write ``state`` to ``path`` atomically (see the module docstring).

    ``backup``: where the previous version goes (None: not kept). ``verify``: "structure"
    (records and event counts), "new" (also read back every event block written from the
    spool or memory) or "full" (also blocks copied from the previous file).
    """
    if verify not in VERIFY_LEVELS:
        raise ValueError(f"verify must be one of {VERIFY_LEVELS}")
    path = Path(path).absolute()
    folder = path.parent
    if not folder.is_dir():
        raise ProjectSaveError(
            path,
            f"Cannot save {path.name}: the folder {folder} does not exist.",
            "Choose an existing folder.",
        )
    needed = check_free_space(state, path, events_mode)
    remove_stale_temporaries(path)
    started = time.perf_counter()
    temp = temporary_name(path)
    try:
        events = _write_temporary(temp, state, role, options or WriteOptions(), events_mode, needed)
        _fsync_path(temp)
        _verify(temp, state, events, verify)
        kept = None
        if backup is not None and path.exists():
            _keep_backup(path, Path(backup))
            kept = Path(backup)
        _replace(temp, path)
        _fsync_folder(folder)
    except BaseException as error:
        with contextlib.suppress(OSError):
            temp.unlink()
        if is_hdf5_write_failure(error):
            raise _save_error(path, error) from error
        if isinstance(error, ChunkEncodingError):
            raise ProjectSaveError(
                path,
                f"{path.name} could not be saved: compressed raw events did not check out "
                "before writing (a fault of the computer's memory). The file on disk is "
                "unchanged.",
                "Save again; if it happens again, restart the computer.",
            ) from error
        raise
    return SaveReport(
        path,
        state.revision,
        frozenset(b for b, where in events.blocks.items() if where is not None),
        kept,
        path.stat().st_size,
        state.event_count,
        time.perf_counter() - started,
        verify,
    )


def _write_temporary(
    temp: Path,
    state: records.ProjectState,
    role: str,
    options: WriteOptions,
    events_mode: str,
    reserve: int,
) -> BlockWriter:
    """Write the whole project into ``temp``, its disk space reserved beforehand.

    HDF5 cannot recover from a write that fails half-way: the objects whose closing failed
    stay open inside the library, and it crashes the program when it exits (issue 21). So
    the space is taken before HDF5 writes anything — the empty file is extended to the
    expected size with ``posix_fallocate``, and a full disk is refused right there — and
    HDF5 then writes into blocks that are already the file's (it cuts the file back to
    what it used when it closes it).
    """
    with h5py.File(temp, "x", libver=schema.LIBVER, locking=False):
        pass
    reserve_space(temp, reserve)
    file = h5py.File(temp, "r+", libver=schema.LIBVER, locking=False)
    try:
        writer = Writer(file, options=options)
        events = writer.raw_events = BlockWriter(writer, events_mode)
        try:
            # The new raw events are encoded in worker threads while the records are
            # written, then their chunks go in.
            events.begin(state.raw_event_blocks().values())
            schema.write_state(writer, state, role, records.utc_now())
            events.finish()
        finally:
            events.close()
        file.close()
    except BaseException:
        abandon_file(file, temp)
        raise
    return events


def reserve_space(path: Path, size: int) -> None:
    """Give ``path`` ``size`` bytes of disk blocks now (raises OSError ENOSPC when the disk
    has not that much). Where the system or file system cannot (Windows, macOS, some
    shares), the free-space check before the save is the only guard."""
    if size <= 0 or _fallocate is None:
        return
    fd = os.open(path, os.O_RDWR)
    try:
        _fallocate(fd, size)
    except OSError as error:
        if error.errno not in (errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
            raise
    finally:
        os.close(fd)


def _linux_fallocate():
    """The fallocate(2) system call: unlike glibc's ``posix_fallocate`` it never emulates
    an unsupported file system by writing a byte into every block (slow on a share); it
    says EOPNOTSUPP instead."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        call = libc.fallocate
    except (OSError, AttributeError):
        return None
    call.argtypes = (ctypes.c_int, ctypes.c_int, ctypes.c_int64, ctypes.c_int64)
    call.restype = ctypes.c_int

    def fallocate(fd: int, size: int) -> None:
        if call(fd, 0, 0, size) != 0:
            number = ctypes.get_errno()
            raise OSError(number, os.strerror(number))

    return fallocate


_fallocate = _linux_fallocate() if sys.platform.startswith("linux") else None


def abandon_file(file: h5py.File, path: Path) -> None:
    """Close a file whose write failed for another reason than space (the space was
    reserved): its blocks go back to the file system first, so that the metadata HDF5
    still writes while closing has room. The caller deletes the file."""
    with contextlib.suppress(OSError):
        os.truncate(path, 0)
    with contextlib.suppress(*H5_READ_ERRORS):
        file.close()


#: Free space a save keeps in hand beyond its estimate: the estimate is of the data, and a
#: file system needs room for its own bookkeeping (and HDF5 for free-space fragments).
SAVE_MARGIN_BYTES = 1024 * 1024
SAVE_MARGIN_FRACTION = 0.10
# What the records of a project take in a file, besides raw events: measured on the test
# projects (a posture with its averaged angles and resection ≈ 6 KiB, a header and catalog
# ≈ 40 KiB), rounded up.
_RECORD_BASE_BYTES = 64 * 1024
_RECORD_BYTES = 8 * 1024
_LOG_ENTRY_BYTES = 256


def expected_save_bytes(state: records.ProjectState, events_mode: str = "embed") -> int:
    """An upper estimate of the size of the file a save of ``state`` writes.

    Raw events already in a project file are copied compressed, so they count at their
    stored size; new events (memory, spool) count uncompressed, as compression cannot be
    known before it ran — the estimate is an upper bound, never an under-estimate. An
    autosave (``events_mode="reference"``) only refers to events on disk.
    """
    record_count = sum(len(getattr(state, name)) for name in records.COLLECTIONS)
    postures = len(state.raw_event_blocks())
    total = _RECORD_BASE_BYTES + _RECORD_BYTES * (record_count + postures)
    total += _LOG_ENTRY_BYTES * len(state.log)
    itemsize = SWEEP_EVENT_DTYPE.itemsize
    stored = _stored_sizes(state)
    for block_id, raw in state.raw_event_blocks().items():
        if isinstance(raw.location, InMemory):
            total += raw.count * itemsize
        elif events_mode == "embed":
            total += stored.get(block_id, raw.count * itemsize)
    return int(total)


def _stored_sizes(state: records.ProjectState) -> dict[str, int]:
    """The stored (compressed) size of each raw-event block that is in a project file."""
    by_file: dict[str, list] = {}
    for block_id, raw in state.raw_event_blocks().items():
        if isinstance(raw.location, InFile):
            by_file.setdefault(raw.location.path, []).append((block_id, raw.location.dataset))
    sizes = {}
    for source, blocks in by_file.items():
        try:
            with h5py.File(source, "r", locking=False) as f:
                for block_id, dataset in blocks:
                    sizes[block_id] = f[dataset].id.get_storage_size()
        except H5_READ_ERRORS:
            continue  # counted uncompressed; the save itself will say what is wrong
    return sizes


def check_free_space(state: records.ProjectState, path: Path, events_mode: str = "embed") -> int:
    """Refuse a save early, before anything is written, when the disk holding ``path`` is
    read-only or has less free space than the save needs (the estimate plus a margin).
    Returns the bytes needed (what the save then reserves)."""
    if _read_only_medium(path.parent):
        raise _save_error(path, OSError(errno.EROFS, os.strerror(errno.EROFS)))
    needed = expected_save_bytes(state, events_mode)
    needed += int(needed * SAVE_MARGIN_FRACTION) + SAVE_MARGIN_BYTES
    try:
        usage = shutil.disk_usage(path.parent)
    except OSError:
        return needed  # cannot be asked here (some shares): the save reports a full disk
    if usage.free < needed:
        raise ProjectSaveError(
            path,
            f"{path.name} was not saved: it needs about {_size_text(needed)} of free space "
            f"in {path.parent}, which has {_size_text(usage.free)} free. The file on disk "
            "is unchanged.",
            "Free some space on that drive, or use Save As to save to another drive.",
        )
    return needed


def _read_only_medium(folder: Path) -> bool:
    """Whether the file system holding ``folder`` is mounted read-only (a write-protected
    card, an ISO image): full free space is reported there, but nothing can be written."""
    if not hasattr(os, "statvfs"):
        return False
    try:
        return bool(os.statvfs(folder).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def _size_text(count: int) -> str:
    for unit, size in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if count >= size:
            return f"{count / size:.1f} {unit}"
    return f"{count} bytes"


def _verify(temp: Path, state: records.ProjectState, events: BlockWriter, level: str) -> None:
    try:
        with h5py.File(temp, "r", locking=False) as f:
            header = schema.read_header(f, temp)
            reader = Reader(f, path=str(temp))
            loaded = schema.read_state(reader, header)
            problems = [p for p in reader.problems if p.severity == "error"]
            if _fingerprint(loaded) != _fingerprint(state):
                problems.append(Problem("/", "the records read back differ from those written"))
            counts = {block_id: raw.count for block_id, raw in state.raw_event_blocks().items()}
            problems += events.verify(f, counts, level)
    except (*H5_READ_ERRORS, ProjectFileError) as error:
        problems = [Problem(str(temp.name), f"cannot be read back ({error})")]
    if problems:
        raise ProjectSaveError(
            temp,
            "The saved copy did not read back correctly, so the project file was left as it "
            "was: " + "; ".join(str(p) for p in problems[:5]),
            "Save again, or save to another disk; this one may be failing.",
        )


def _fingerprint(state: records.ProjectState):
    postures, points = schema.build_catalog(state)
    return (
        state.project_id,
        state.revision,
        repr(state.metadata),
        {name: tuple(getattr(state, name)) for name in records.COLLECTIONS},
        len(state.log),
        [
            (r.posture_id, r.owner_id, r.block_id, r.event_count, r.excluded, r.solved)
            for r in postures
        ],
        [(r.point_id, r.name, r.posture_count) for r in points],
    )


def temporary_name(target: Path) -> Path:
    """A fresh temporary file beside ``target``; its name tells who made it, so that a later
    save can tell the leftovers of a dead process from a save that is running right now."""
    stamp = f"{os.getpid()}~{uuid.uuid4().hex[:8]}~{socket.gethostname()}"
    return target.with_name(f".{target.name}~{stamp}.tmp")


def _keep_backup(path: Path, backup: Path) -> None:
    remove_stale_temporaries(backup)
    staged = temporary_name(backup)
    try:
        os.link(path, staged)
    except OSError:  # FAT/exFAT sticks, some shares: no hard links; copy instead
        shutil.copy2(path, staged)
        _fsync_path(staged)
    os.replace(staged, backup)


def _replace(temp: Path, path: Path) -> None:
    # On Windows a file that another program holds open cannot be replaced; such holds
    # (a virus scanner, a backup tool) are usually brief, so try for a little while.
    attempts = 20 if sys.platform == "win32" else 1
    for attempt in range(attempts):
        try:
            os.replace(temp, path)
            return
        except PermissionError:
            if attempt == attempts - 1:
                raise
            time.sleep(0.05)


def _fsync_path(path: Path) -> None:
    # Windows needs write access to flush a file.
    flags = os.O_RDWR if sys.platform == "win32" else os.O_RDONLY
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_folder(folder: Path) -> None:
    if sys.platform == "win32":
        return  # NTFS journals renames itself; a directory cannot be opened for fsync
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError as error:  # some network file systems refuse; the rename still happened
        if error.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise
    finally:
        os.close(fd)


def remove_stale_temporaries(path) -> list[Path]:
    """Delete temporary files that an interrupted save of ``path`` left behind."""
    path = Path(path)
    removed = []
    host = socket.gethostname()
    for temp in path.parent.glob(f".{glob.escape(path.name)}~*~*~*.tmp"):
        parts = temp.name[len(path.name) + 2 : -len(".tmp")].split("~")
        if len(parts) != 3:
            continue
        pid = int(parts[0]) if parts[0].isdigit() else -1
        temp_host = parts[2]
        try:
            age = time.time() - temp.stat().st_mtime
        except FileNotFoundError:
            continue
        if (temp_host == host and not pid_alive(pid)) or age > _TEMP_MAX_AGE_S:
            with contextlib.suppress(OSError):
                temp.unlink()
                removed.append(temp)
    return removed


def _save_error(path: Path, error: BaseException) -> ProjectSaveError:
    reason, hint = describe_write_failure(error)
    return ProjectSaveError(
        path,
        f"{path.name} could not be saved in {path.parent}: {reason}. The file on disk is "
        "unchanged.",
        hint,
    )


# ---------------------------------------------------------------------------- reading
def read_project_file(path, *, deep: bool = False) -> LoadedFile:
    """Read a project (or autosave) file, collecting every problem.

    Raises only when nothing can be read at all: :class:`ProjectNotFoundError`,
    :class:`NotAProjectError`, :class:`CorruptProjectError` (truncated, damaged header),
    :class:`NewerSchemaError` (a format this program cannot read). Everything else is in
    ``problems``. ``deep`` also reads every raw event (checking their checksums).
    """
    path = Path(path).absolute()
    sniff(path)
    try:
        file = h5py.File(path, "r", locking=False)
    except H5_READ_ERRORS as error:
        raise open_error(path, error) from None
    try:
        with file:
            return _read_open_file(file, path, deep)
    except H5_READ_ERRORS as error:
        # Damage the per-field reading did not catch (the root group itself, a B-tree).
        raise open_error(path, error) from None


def _read_open_file(file: h5py.File, path: Path, deep: bool) -> LoadedFile:
    header = schema.read_header(file, path)
    source = file
    migrated_from = None
    if header.older_than_current:
        source = schema.migrate_in_memory(file, header, path)
        migrated_from = header.schema_version
    try:
        reader = Reader(source, path=str(path))
        state = schema.read_state(reader, header)
        problems = list(reader.problems)
        problems += schema.check_state(
            state, role=header.file_role, path=path if header.file_role == "project" else None
        )
        problems += schema.check_catalog(state, schema.read_catalog(reader))
        if deep:
            problems += check_event_data(file, state)
    finally:
        if source is not file:
            source.close()
    return LoadedFile(path, state, header, tuple(problems), migrated_from)


def check_event_data(file: h5py.File, state: records.ProjectState) -> list[Problem]:
    """Read every raw event block of the file (Fletcher-32 checks each chunk)."""
    problems = []
    for block_id, raw in state.raw_event_blocks().items():
        where = f"/{EVENTS_GROUP}/{block_id}"
        if not isinstance(raw.location, InFile):
            continue
        try:
            dataset = file[where]
            for start in range(0, raw.count, 65536):
                dataset[start : start + 65536]
        except H5_READ_ERRORS as error:
            problems.append(Problem(where, f"raw events are damaged ({error})"))
    return problems


def sniff(path: Path) -> None:
    """Tell apart "no such file", "empty", "not HDF5 at all (and what it looks like)"."""
    if not path.exists():
        raise ProjectNotFoundError(
            path,
            f"There is no file {path.name} in {path.parent}.",
            "Check the name and folder; the file may have been moved or renamed.",
        )
    if path.is_dir():
        raise NotAProjectError(path, f"{path.name} is a folder, not a project file.")
    size = path.stat().st_size
    if size == 0:
        raise CorruptProjectError(
            path,
            f"{path.name} is empty (0 bytes): a copy or save of it was interrupted.",
            _backup_hint(path),
        )
    with open(path, "rb") as f:
        head = f.read(4096)
        # HDF5 allows a user block before the superblock, at 0, 512, 1024, 2048, …
        offset = 0
        while offset < size:
            f.seek(offset)
            if f.read(8) == HDF5_SIGNATURE:
                return
            offset = 512 if offset == 0 else offset * 2
    raise NotAProjectError(
        path,
        f"{path.name} is not a FieldCal project: {_looks_like(head)}.",
        "Open a .fieldcal project file. Control points and instrument files are imported "
        "from within a project.",
    )


def _looks_like(head: bytes) -> str:
    if head.startswith(b"PK\x03\x04"):
        return "it is a ZIP archive (perhaps a compressed copy of a project — unpack it first)"
    if head.startswith(b"%PDF"):
        return "it is a PDF document"
    try:
        text = head.decode("utf-8-sig")
    except UnicodeDecodeError:
        return "it is not an HDF5 file"
    first = next((line.strip() for line in text.splitlines() if line.strip()), "")
    return f"it is a text file (it begins {first[:60]!r})"


def open_error(path: Path, error: Exception) -> CorruptProjectError:
    text = str(error)
    if "truncated file" in text:
        size = path.stat().st_size
        expected = _stored_eof(text)
        what = f" — it has {size} bytes but should have {expected}" if expected else ""
        return CorruptProjectError(
            path,
            f"{path.name} is truncated{what}. It was cut off while being copied or saved.",
            _backup_hint(path),
        )
    return CorruptProjectError(
        path,
        f"{path.name} is damaged and cannot be opened (HDF5 reports: {text[:160]}).",
        _backup_hint(path),
    )


def _stored_eof(text: str) -> int | None:
    marker = "stored_eof = "
    if marker not in text:
        return None
    digits = text.split(marker, 1)[1].split()[0].strip(",)")
    return int(digits) if digits.isdigit() else None


def _backup_hint(path: Path) -> str:
    backup = backup_path(path)
    if backup.exists():
        return f"Open the previous version, {backup.name}, next to it."
    return "Restore it from a backup copy."


# ---------------------------------------------------------------------------- documents
class ProjectDocument:
    """A project open in a session: the :class:`~core.project.model.Project`, its file, its
    lock, and why it may be read-only. Call its methods from the one I/O thread."""

    def __init__(
        self,
        project: model.Project,
        path: Path | None,
        *,
        lock: ProjectLock | None = None,
        read_only_reason: str | None = None,
        newer_schema: int | None = None,
        migrated_from: int | None = None,
        problems=(),
        notices=(),
    ):
        self.project = project
        self.path = Path(path).absolute() if path is not None else None
        self.lock = lock
        self.read_only_reason = read_only_reason
        self.newer_schema = newer_schema
        self.migrated_from = migrated_from
        self.problems: tuple[Problem, ...] = tuple(problems)
        self.notices: tuple[str, ...] = tuple(notices)

    @property
    def read_only(self) -> bool:
        return self.read_only_reason is not None

    def save(self, snapshot: records.ProjectState | None = None, **options) -> SaveReport:
        """Save to the document's own file (the previous version becomes the backup)."""
        if self.path is None:
            raise ProjectSaveError(None, "This project has no file yet.", "Use Save As.")
        self._refuse_newer(self.path)
        if self.read_only:
            raise ReadOnlyProjectError(
                self.path,
                f"{self.path.name} is open read-only ({self.read_only_reason}).",
                "Use Save As to save a copy under another name.",
            )
        if self.lock is None or not self.lock.held():
            raise ProjectSaveError(
                self.path,
                f"The lock on {self.path.name} was lost (removed by someone else?), so "
                "saving could overwrite another person's work.",
                "Use Save As to save under another name.",
            )
        backup = (
            migration_backup_path(self.path, self.migrated_from)
            if self.migrated_from is not None
            else backup_path(self.path)
        )
        report = self._write(self.path, snapshot, backup, options)
        if self.migrated_from is not None:
            self.notices = (
                *self.notices,
                f"The original (format {self.migrated_from}) was kept as {backup.name}.",
            )
            self.migrated_from = None
        return report

    def save_as(self, path, snapshot: records.ProjectState | None = None, **options) -> SaveReport:
        """Save to another file, which this document then edits (its old lock is released)."""
        path = Path(path).absolute()
        self._refuse_newer(path)
        if self.path is not None and path == self.path:
            return self.save(snapshot, **options)
        try:
            lock = ProjectLock.acquire(path)
        except LockUnavailableError as error:
            raise ProjectSaveError(
                path,
                f"{path.name} cannot be saved in {path.parent}: {error.cause}. Nothing was "
                "written.",
                error.hint,
            ) from error
        try:
            report = self._write(path, snapshot, backup_path(path), options)
        except BaseException:
            lock.release()
            raise
        if self.lock is not None:
            self.lock.release()
        self.path, self.lock, self.read_only_reason, self.migrated_from = path, lock, None, None
        return report

    def _write(self, path: Path, snapshot, backup: Path, options: dict) -> SaveReport:
        snapshot = snapshot if snapshot is not None else self.project.snapshot()
        report = write_project_file(snapshot, path, backup=backup, **options)
        self.project.mark_saved(snapshot.revision, path, report.blocks)
        return report

    def _refuse_newer(self, path: Path) -> None:
        if self.newer_schema is not None:
            raise NewerSchemaError(
                path,
                f"This project is in format {self.newer_schema}, newer than this FieldCal's "
                f"({schema.SCHEMA_VERSION}); saving it would lose what this version does not "
                "understand.",
                "Save it with the newer FieldCal that wrote it.",
                file_version=self.newer_schema,
                supported=schema.SCHEMA_VERSION,
            )

    def close(self) -> None:
        if self.lock is not None:
            self.lock.release()
            self.lock = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _read_only_reason_and_notices(
    path: Path, loaded: LoadedFile, read_only: bool, cannot_lock: str | None
) -> tuple[str | None, list[str]]:
    """Why a document opens read-only (None: it does not), and what the crew is told."""
    header = loaded.header
    reason, notices = None, []
    if header.newer_than_supported:
        newer = header.schema_version
        reason = f"written in the newer project format {newer}"
        notices.append(
            f"{path.name} was written by FieldCal {header.program_version} in a newer "
            f"format ({newer}); it is open read-only and cannot be saved with this version."
        )
    elif read_only:
        reason = "opened for review"
    elif cannot_lock is not None:
        reason = cannot_lock
        notices.append(
            f"{path.name} is open read-only: {cannot_lock}. Use Save As to keep your "
            "changes elsewhere."
        )
    if loaded.migrated_from is not None:
        notices.append(
            f"{path.name} is in the older project format {loaded.migrated_from}; it was "
            f"upgraded to format {schema.SCHEMA_VERSION} in memory. The file itself is "
            "unchanged until you save; the original is then kept as "
            f"{migration_backup_path(path, loaded.migrated_from).name}."
        )
    return reason, notices


def create_project(path, project: model.Project, **options) -> ProjectDocument:
    """Save a new project to ``path`` for the first time and keep it open for editing."""
    path = Path(path).absolute()
    if path.exists():
        raise ProjectSaveError(
            path,
            f"{path.name} already exists.",
            "Choose another name, or open the existing project.",
        )
    document = ProjectDocument(project, None)
    document.save_as(path, **options)
    return document


def open_project(
    path,
    *,
    read_only: bool = False,
    user: str | None = None,
    spool=None,
    force_lock: bool = False,
    allow_problems: bool = False,
) -> ProjectDocument:
    """Open a project: for editing (locked) by default, or ``read_only`` for review.

    A file another program has open for editing raises :class:`ProjectLockedError` (open it
    read-only instead); a damaged one raises :class:`CorruptProjectError` listing every
    problem found — unless ``read_only`` and ``allow_problems``, which opens what could be
    read, to salvage it. A newer-format file opens read-only; an older one is upgraded in
    memory and the original is kept as a backup when it is first saved.
    """
    path = Path(path).absolute()
    lock = None
    cannot_lock = None
    if not read_only:
        sniff(path)
        try:
            lock = ProjectLock.acquire(path, force=force_lock)
        except LockUnavailableError as error:  # a read-only medium or folder, a full disk
            cannot_lock = f"its folder cannot be written to ({error.cause})"
    try:
        loaded = read_project_file(path)
        if loaded.errors and not (read_only and allow_problems):
            raise CorruptProjectError(
                path,
                f"{path.name} is damaged: {len(loaded.errors)} problem(s) were found.",
                _backup_hint(path) + " Or open it read-only to salvage what is readable.",
                loaded.errors,
            )
        newer = loaded.header.schema_version if loaded.header.newer_than_supported else None
        if newer is not None and lock is not None:
            lock.release()  # a newer format is never written: nobody needs the lock
            lock = None
        reason, notices = _read_only_reason_and_notices(path, loaded, read_only, cannot_lock)
        if lock is not None and lock.broke is not None:
            notices.append(f"Took over a stale lock of {lock.broke.describe()}.")
        warnings = [p for p in loaded.problems if p.severity != "error"]
        project = model.Project(loaded.state, user=user, spool=spool)
        if lock is not None and lock.broke is not None:
            project.log("take over stale lock", "", lock.broke.describe())
            project.saved_revision = project.revision  # not a change to the content
        return ProjectDocument(
            project,
            path,
            lock=lock,
            read_only_reason=reason,
            newer_schema=newer,
            migrated_from=loaded.migrated_from,
            problems=(*loaded.errors, *warnings),
            notices=notices,
        )
    except BaseException:
        if lock is not None:
            lock.release()
        raise
