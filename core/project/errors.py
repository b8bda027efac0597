"""What can go wrong with a project file, each with what to do about it.

All are :class:`core.errors.FieldCalError` subclasses, so the GUI shows ``str(error)`` and the
``hint`` and never a traceback. Each carries the ``path`` of the file concerned.
"""

from __future__ import annotations

import errno
import re
from dataclasses import dataclass
from pathlib import Path

from core.errors import FieldCalError


@dataclass(frozen=True)
class Problem:
    """One thing validation found wrong, at ``location`` (an HDF5 path or a record id)."""

    location: str
    message: str
    severity: str = "error"  # "error": the file cannot be trusted there; "warning": usable

    def __str__(self) -> str:
        return f"{self.location}: {self.message}"


class ProjectFileError(FieldCalError):
    """Base of every project-file problem."""

    def __init__(self, path, message: str, hint: str | None = None):
        self.path = Path(path) if path is not None else None
        super().__init__(message, hint)


class ProjectNotFoundError(ProjectFileError):
    """There is no file at the given path."""


class NotAProjectError(ProjectFileError):
    """The file is of another format (not HDF5, or HDF5 written by another program)."""


class CorruptProjectError(ProjectFileError):
    """The file is truncated or damaged. ``problems`` lists everything that was found."""

    def __init__(self, path, message: str, hint: str | None = None, problems=()):
        self.problems: tuple[Problem, ...] = tuple(problems)
        if self.problems:
            shown = "\n".join(f"  • {p}" for p in self.problems[:20])
            more = len(self.problems) - 20
            message = f"{message}\n{shown}" + (f"\n  … and {more} more." if more > 0 else "")
        super().__init__(path, message, hint)


class NewerSchemaError(ProjectFileError):
    """The file was written by a newer FieldCal. Reading may still be possible (read-only);
    writing never is, since this program would drop what it does not understand."""

    def __init__(self, path, message: str, hint: str | None, *, file_version: int, supported: int):
        self.file_version = file_version
        self.supported = supported
        super().__init__(path, message, hint)


class UnsupportedSchemaError(ProjectFileError):
    """The file is in a format so old that this program has no migration from it."""


class ReadOnlyProjectError(ProjectFileError):
    """A save was asked of a project that was opened read-only."""


class ProjectLockedError(ProjectFileError):
    """Another FieldCal (or another computer) has the project open for editing.

    ``owner`` is the :class:`core.project.lock.LockOwner` read from the lock file, or None
    when the lock file could not be read.
    """

    def __init__(self, path, message: str, hint: str | None = None, owner=None):
        self.owner = owner
        super().__init__(path, message, hint)


class ProjectSaveError(ProjectFileError):
    """Saving failed (disk full, no permission, verification failed). The previous version
    of the file is untouched."""


class LockUnavailableError(ProjectFileError):
    """The lock file of a project cannot be written: a read-only medium or folder, a full
    disk. Nobody can save there; opening falls back to read-only, saving refuses.
    ``cause`` says why in a few words ("the disk is read-only")."""

    def __init__(self, path, message: str, hint: str | None = None, cause: str = ""):
        self.cause = cause
        super().__init__(path, message, hint)


class RecoveryError(ProjectFileError):
    """An autosave or a crash-recovery folder cannot be used."""


# ---------------------------------------------------------------------------- write failures
_WRITE_FAILURES = {
    errno.ENOSPC: ("the disk is full", "Free some space on it, or save to another drive."),
    errno.EDQUOT: ("your disk quota is used up", "Free some space, or save to another drive."),
    errno.EROFS: ("the disk is read-only", "Save to another drive or folder."),
    errno.EACCES: ("permission was denied", "Save to a folder you may write to."),
    errno.EPERM: ("permission was denied", "Save to a folder you may write to."),
    errno.EIO: (
        "the disk reported an input/output error",
        "Save to another drive; this one may be failing or was unplugged.",
    ),
    errno.ENAMETOOLONG: ("the file name is too long", "Choose a shorter name or folder."),
}
#: HDF5 reports the operating system's error inside its own message ("… errno = 28, …").
_HDF5_ERRNO = re.compile(r"errno\s*=\s*(\d+)")
#: Messages of HDF5 write failures that carry no errno of their own.
HDF5_WRITE_FAILURES = (
    "Unable to synchronously copy object",
    "Disable slist on flush dest failure",
    "file write failed",
    "unable to flush",
    "Can't close",
    "unable to write",
    "Unable to synchronously create",
    "Unable to synchronously write",
)


def failure_errno(error: BaseException) -> int | None:
    """The operating-system error number behind a failed write: an ``OSError``'s own, or the
    one HDF5 quotes in the text of an h5py ``RuntimeError``/``OSError``."""
    if isinstance(error, OSError) and error.errno:
        return error.errno
    found = _HDF5_ERRNO.search(str(error))
    return int(found.group(1)) if found else None


def is_hdf5_write_failure(error: BaseException) -> bool:
    """Whether an exception from h5py during a write is the library failing to write (a
    full or vanished disk), as opposed to a programming error."""
    if isinstance(error, OSError):
        return True
    if not isinstance(error, RuntimeError):
        return False
    text = str(error)
    return failure_errno(error) is not None or any(m in text for m in HDF5_WRITE_FAILURES)


def describe_write_failure(error: BaseException) -> tuple[str, str]:
    """(what went wrong, what to do) for a failed write, in the user's words."""
    number = failure_errno(error)
    if number in _WRITE_FAILURES:
        return _WRITE_FAILURES[number]
    if isinstance(error, PermissionError):
        return (
            "another program has the file open or permission was denied",
            "Close other programs that use the file, or save under another name.",
        )
    text = getattr(error, "strerror", None) or str(error).splitlines()[0][:160]
    return (
        f"the disk refused the write ({text})",
        "Save again, or save to another drive.",
    )
