"""Lock files: one editor per project, and a clear word about who it is.

Opening a project for editing creates ``<file>.lock`` next to it, exclusively
(``O_CREAT | O_EXCL``, atomic on local disks and on SMB/NFS shares), holding the owner's
host, process id, process start time, user, program and time as JSON. Another FieldCal that
finds it reports who holds the project. A lock is *stale* — and is taken over — when it was
made on this computer by a process that no longer runs (or whose id now belongs to a process
started later). A lock from another computer cannot be checked from here; only the user can
decide to break it.

Why our own lock file and not HDF5's: HDF5's file locks are advisory ``flock`` locks, which
some network shares do not support (opening then fails outright), which say nothing about
who holds them, and which vanish with the process anyway. Project files are opened with
``locking=False`` throughout: this lock arbitrates the writers, and files are never modified
in place (a save writes a new file and renames it), so readers never see a file being written.
"""

from __future__ import annotations

import contextlib
import getpass
import json
import os
import socket
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from core.project.errors import LockUnavailableError, ProjectLockedError, describe_write_failure
from core.project.records import utc_now
from core.project.schema import program_version

LOCK_SUFFIX = ".lock"
# A lock file that is empty or unreadable is being written right now — unless it is older
# than this, in which case its writer died half-way.
_UNREADABLE_GRACE_S = 10.0


@dataclass(frozen=True)
class LockOwner:
    host: str
    pid: int
    process_started: str  # OS start time of the process, to tell a reused pid apart
    user: str
    program: str
    since_utc: str

    def describe(self) -> str:
        return f"{self.user} on {self.host} (process {self.pid}, since {self.since_utc})"


def lock_path(project_path) -> Path:
    project_path = Path(project_path)
    return project_path.with_name(project_path.name + LOCK_SUFFIX)


def current_owner() -> LockOwner:

    try:
        user = getpass.getuser()
    except (OSError, KeyError):
        user = "unknown"
    return LockOwner(
        socket.gethostname(),
        os.getpid(),
        process_start_time(os.getpid()),
        user,
        f"FieldCal {program_version()}",
        utc_now(),
    )


def read_owner(project_path) -> LockOwner | None:
    """The owner recorded in the project's lock file, or None if there is none/unreadable."""
    try:
        data = json.loads(lock_path(project_path).read_text(encoding="utf-8"))
        owner = LockOwner(**{k: data[k] for k in LockOwner.__dataclass_fields__})
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    # Another program (or a damaged file) may have written anything: a pid that is text,
    # a float or beyond any OS's range is an unreadable lock, not a crash in pid_alive.
    if type(owner.pid) is not int or not 0 < owner.pid < 2**32:
        return None
    if not all(isinstance(getattr(owner, k), str) for k in ("user", "host", "since_utc")):
        return None
    return owner


def is_stale(owner: LockOwner) -> bool | None:
    """True: its process is gone. False: it is alive. None: another host, cannot tell."""
    if owner.host != socket.gethostname():
        return None
    if not pid_alive(owner.pid):
        return True
    started = process_start_time(owner.pid)
    return bool(started and owner.process_started and started != owner.process_started)


class ProjectLock:
    """A held lock on one project file. Release it when the project is closed."""

    def __init__(self, project_path, owner: LockOwner, broke: LockOwner | None = None):
        self.project_path = Path(project_path)
        self.path = lock_path(project_path)
        self.owner = owner
        #: The stale lock this one replaced, for the log ("took over from …").
        self.broke = broke

    @classmethod
    def acquire(cls, project_path, *, force: bool = False) -> ProjectLock:
        """Lock ``project_path`` for this process, taking over a stale lock.

        ``force=True`` breaks any lock — only after the user confirmed that the other
        computer no longer has the project open.
        """
        path = lock_path(project_path)
        me = current_owner()
        broke = None
        for _ in range(3):
            try:
                fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                owner = read_owner(project_path)
                if owner is None:
                    if not force and _younger_than(path, _UNREADABLE_GRACE_S):
                        raise _locked(project_path, None) from None
                elif owner.host == me.host and owner.pid == me.pid:
                    raise ProjectLockedError(
                        project_path,
                        f"{Path(project_path).name} is already open in this FieldCal window.",
                        "Switch to the window that has it open.",
                        owner,
                    ) from None
                elif not force and not is_stale(owner):
                    raise _locked(project_path, owner) from None
                broke = owner
                with contextlib.suppress(FileNotFoundError):
                    os.remove(path)
                continue
            except OSError as error:
                # A read-only folder or medium, a full disk: nobody can save here, so
                # nobody can conflict; the caller opens read-only or refuses the save.
                raise _unavailable(project_path, error) from error
            try:
                with os.fdopen(fd, "w", encoding="utf-8") as f:
                    json.dump(asdict(me), f, indent=1)
                    f.flush()
                    os.fsync(f.fileno())
            except OSError as error:
                # A full disk creates the (empty) file and then refuses its content. An
                # empty lock reads as "being opened right now" for the next ten seconds, so
                # it must not stay.
                with contextlib.suppress(OSError):
                    os.remove(path)
                raise _unavailable(project_path, error) from error
            return cls(project_path, me, broke)
        raise _locked(project_path, read_owner(project_path))

    def held(self) -> bool:
        """True while the lock file on disk is still ours."""
        owner = read_owner(self.project_path)
        return owner is not None and (owner.host, owner.pid, owner.since_utc) == (
            self.owner.host,
            self.owner.pid,
            self.owner.since_utc,
        )

    def release(self) -> None:
        if self.held():
            # A medium that became read-only keeps the file; nothing else can be done.
            with contextlib.suppress(OSError):
                os.remove(self.path)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def _younger_than(path: Path, seconds: float) -> bool:
    try:
        return time.time() - path.stat().st_mtime < seconds
    except FileNotFoundError:
        return False


def _unavailable(project_path, error: OSError) -> LockUnavailableError:
    reason, hint = describe_write_failure(error)
    folder = Path(project_path).absolute().parent
    return LockUnavailableError(
        project_path,
        f"Cannot create the lock file of {Path(project_path).name} in {folder}: {reason}.",
        hint,
        cause=reason,
    )


def _locked(project_path, owner: LockOwner | None) -> ProjectLockedError:
    name = Path(project_path).name
    if owner is None:
        return ProjectLockedError(
            project_path,
            f"{name} is being opened by another program right now.",
            "Wait a moment and try again, or open it read-only.",
        )
    other_host = owner.host != socket.gethostname()
    hint = (
        "Open it read-only to look at it. If that computer crashed or no longer has the "
        "project open, you may take over the lock."
        if other_host
        else "Open it read-only, or close it in the other FieldCal first."
    )
    return ProjectLockedError(
        project_path, f"{name} is open for editing by {owner.describe()}.", hint, owner
    )


# ---------------------------------------------------------------------------- processes
def pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    if sys.platform == "win32":
        return _windows_pid_alive(pid)
    try:
        os.kill(pid, 0)  # signal 0: only checks that the process exists
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # exists, owned by someone else
    return True


def _windows_pid_alive(pid: int) -> bool:
    # os.kill(pid, 0) would *terminate* the process on Windows; ask the kernel instead.
    import ctypes

    kernel32 = ctypes.windll.kernel32
    handle = kernel32.OpenProcess(0x1000, False, pid)  # PROCESS_QUERY_LIMITED_INFORMATION
    if not handle:
        return False
    try:
        code = ctypes.c_ulong()
        kernel32.GetExitCodeProcess(handle, ctypes.byref(code))
        return code.value == 259  # STILL_ACTIVE
    finally:
        kernel32.CloseHandle(handle)


def process_start_time(pid: int) -> str:
    """The kernel's start time of a process (Linux), so that a reused pid is noticed; ""
    where the system does not tell."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return ""
    # The command name (field 2) may contain spaces and parentheses: split after its ")".
    fields = stat.rsplit(")", 1)[-1].split()
    return fields[19] if len(fields) > 19 else ""
