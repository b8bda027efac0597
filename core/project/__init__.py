"""Project files: the in-memory project, its HDF5 file, safe saving, recovery and review.

The format is described in ``docs/project-format.md``. A session typically does::

    from core.project import Project, RecoverySession, create_project, open_project

    session = RecoverySession.start(recovery_root)           # spool + autosave folder
    document = open_project(path, spool=session.spool)       # or create_project(path, project)
    project = document.project                               # change it through its methods
    document.save(project.snapshot())                        # on the I/O thread
    session.autosave_if_due(project)                          # on a timer, same thread
    document.close(); session.close()

and a review, read-only and lazy::

    review = ProjectReview.open(path)
    review.summary.postures, review.posture(pid), review.events(pid), review.resolve_docking(did)
"""

from core.project.errors import (
    CorruptProjectError,
    NewerSchemaError,
    NotAProjectError,
    Problem,
    ProjectFileError,
    ProjectLockedError,
    ProjectNotFoundError,
    ProjectSaveError,
    ReadOnlyProjectError,
    RecoveryError,
    UnsupportedSchemaError,
)
from core.project.model import Project
from core.project.rawevents import RawEvents
from core.project.records import (
    ArrayRecord,
    ControlPointRecord,
    DockingRecord,
    DockingSettings,
    Instrument,
    LogEntry,
    MeasuredPoint,
    Metadata,
    NetworkRecord,
    NetworkSettings,
    ParameterUncertainty,
    Posture,
    ProjectState,
    SolveSettings,
    TransmitterRecord,
)
from core.project.recovery import (
    RecoverableSession,
    RecoveredProject,
    RecoverySession,
    discard,
    find_recoverable,
    recover,
)
from core.project.review import ProjectReview, ProjectSummary
from core.project.schema import FORMAT_NAME, SCHEMA_VERSION
from core.project.spool import EventSpool
from core.project.store import (
    ProjectDocument,
    SaveReport,
    create_project,
    open_project,
    read_project_file,
    write_project_file,
)

__all__ = [
    "FORMAT_NAME",
    "SCHEMA_VERSION",
    "ArrayRecord",
    "ControlPointRecord",
    "CorruptProjectError",
    "DockingRecord",
    "DockingSettings",
    "EventSpool",
    "Instrument",
    "LogEntry",
    "MeasuredPoint",
    "Metadata",
    "NetworkRecord",
    "NetworkSettings",
    "NewerSchemaError",
    "NotAProjectError",
    "ParameterUncertainty",
    "Posture",
    "Problem",
    "Project",
    "ProjectDocument",
    "ProjectFileError",
    "ProjectLockedError",
    "ProjectNotFoundError",
    "ProjectReview",
    "ProjectSaveError",
    "ProjectState",
    "ProjectSummary",
    "RawEvents",
    "ReadOnlyProjectError",
    "RecoverableSession",
    "RecoveredProject",
    "RecoveryError",
    "RecoverySession",
    "SaveReport",
    "SolveSettings",
    "TransmitterRecord",
    "UnsupportedSchemaError",
    "create_project",
    "discard",
    "find_recoverable",
    "open_project",
    "read_project_file",
    "recover",
    "write_project_file",
]
