"""What can go wrong with a project file, each with what to do about it.

All are :class:`core.errors.FieldCalError` subclasses, so the GUI shows ``str(error)`` and the
``hint`` and never a traceback. Each carries the ``path`` of the file concerned.
"""

from __future__ import annotations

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


class RecoveryError(ProjectFileError):
    """An autosave or a crash-recovery folder cannot be used."""
