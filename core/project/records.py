"""The project's records: immutable dataclasses for everything a project file holds.

Records are frozen dataclasses. A :class:`ProjectState` is one immutable snapshot of them;
:class:`core.project.model.Project` builds a new state for every change. Nothing here
solves anything: the records name the options of the solvers they store results of, and
:mod:`core.project.solve` turns stored inputs into results.

Raw events never live here: a posture holds a :class:`~core.project.rawevents.RawEvents`
handle (in the spool while capturing, in the project file once saved).
"""

from __future__ import annotations

import inspect
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from types import MappingProxyType

import numpy as np

from core import network
from core.capture import AveragedAngles, average_sweeps
from core.docking import estimate as helmert
from core.docking.checks import DEFAULT_CHECK_K, CheckTolerance
from core.docking.control_points import ControlPointSet
from core.errors import InputError
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import Transmitter
from core.project.rawevents import RawEvents
from core.station.postures import PostureSet
from core.station.probe import ProbeCalibration, calibrate_probe
from core.station.resection import DEFAULT_SIGMA, ResectionResult
from core.units import DisplayUnits

SPOOL_RECORD_EVENTS = 65536
PARAMETER_SOURCES = ("factory file", "entered", "calibrated")
_AVERAGING_OPTIONS = frozenset(inspect.signature(average_sweeps).parameters) - {
    "events",
    "tick_hz",
    "receiver_ids",
    "transmitter_id",
}
_POINT_OPTIONS = frozenset({"position_sigma", "alpha", "apriori"})
_PROBE_OPTIONS = frozenset(inspect.signature(calibrate_probe).parameters) - {
    "postures",
    "tx",
    "array",
}
SIGMA_SOURCES = ("capture", "fixed")
#: The smallest angle sigma a capture's standard error is given (rad): 1e-7 rad is 0.02″,
#: far below what a transmitter delivers.
CAPTURE_SIGMA_FLOOR = 1e-7


def utc_now() -> str:
    """The current time as ISO 8601 UTC with milliseconds, e.g. 2026-12-14T17:11:00.123Z."""
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _check_choice(value: str, choices: tuple[str, ...], what: str) -> None:
    if value not in choices:
        raise InputError(f"Unknown {what} {value!r}; use one of {', '.join(choices)}.")


# ---------------------------------------------------------------------------- metadata
@dataclass(frozen=True)
class Instrument:
    """One instrument of the set-up (transmitter, receiver array, total station, …)."""

    role: str
    model: str = ""
    serial: str = ""


@dataclass(frozen=True)
class Metadata:
    """Site metadata, shown on every report."""

    project_name: str = ""
    site: str = ""
    operator: str = ""
    instruments: tuple[Instrument, ...] = ()
    notes: str = ""
    length_unit: str = "m"  # how the GUI and reports show numbers (core.units.DisplayUnits;
    angle_unit: str = "deg"  # core itself works in mm and rad)

    def __post_init__(self) -> None:
        DisplayUnits(self.length_unit, self.angle_unit)  # its check: mm or m; deg, gon, arcsec
        object.__setattr__(self, "instruments", tuple(self.instruments))

    @property
    def display_units(self) -> DisplayUnits:
        return DisplayUnits(self.length_unit, self.angle_unit)


# ---------------------------------------------------------------------------- instruments
@dataclass(frozen=True, eq=False)
class ParameterUncertainty:
    """Covariance of named parameters, e.g. 001's (phi1, phi2, theta_off, delta_z) in
    rad and mm, as a factory certificate or a network calibration gives it."""

    names: tuple[str, ...]
    covariance: np.ndarray

    def __post_init__(self) -> None:
        cov = np.array(self.covariance, dtype=float)
        k = len(self.names)
        if cov.shape != (k, k):
            raise InputError(f"A covariance of {k} parameters must be {k}×{k}; got {cov.shape}.")
        if not np.all(np.isfinite(cov)) or not np.allclose(cov, cov.T, rtol=1e-9, atol=0):
            raise InputError("A parameter covariance must be finite and symmetric.")
        if k and np.linalg.eigvalsh(cov).min() < -1e-12 * max(np.abs(cov).max(), 1e-300):
            raise InputError("A parameter covariance must be positive semi-definite.")
        cov.flags.writeable = False
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "covariance", cov)

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.diag(self.covariance))


@dataclass(frozen=True, eq=False)
class TransmitterRecord:
    """A transmitter of the set-up with where its internal parameters came from."""

    id: str
    transmitter: Transmitter
    source: str  # "factory file", "entered" or "calibrated"
    source_file: str = ""  # factory file name, or the calibration the parameters came from
    source_sha256: str = ""
    uncertainty: ParameterUncertainty | None = None
    channel: int = 0  # its ID on the shared optical channel (events' "transmitter" field)
    serial: str = ""
    notes: str = ""
    # Instrument versions: a change to a transmitter that postures were solved with makes
    # a new record (version + 1) that names the one it supersedes; the old one stays, so
    # that every stored result still names the exact parameters it was solved with.
    version: int = 1
    supersedes: str = ""

    def __post_init__(self) -> None:
        _check_choice(self.source, PARAMETER_SOURCES, "parameter source")


@dataclass(frozen=True)
class SolveSettings:
    """How a posture's raw events became its result — enough to do it again.

    ``sigma_source="capture"`` weights each angle by its standard error from averaging,
    floored at ``sigma_floor`` (rad: a receiver whose angles were unusually steady, or a fast
    clock's tiny standard errors, must not get an unbounded weight) and, where averaging gave
    no standard error (NaN: too few revolutions), ``missing_sigma``; ``"fixed"`` uses
    ``sigma`` (rad) for all. The resection options are those of
    :func:`core.station.resection.resect`; ``averaging`` holds the options given to the
    averaging. The live capture and every re-solve apply these through
    :func:`core.project.solve.resect_averaged`.
    """

    sigma_source: str = "capture"
    sigma: float = DEFAULT_SIGMA
    method: str = "so3"
    initial: str = "auto"
    scale_by_variance_factor: bool = True
    reject_gross_errors: bool = False
    alpha: float = 0.001
    penalty: float = 1e8
    max_evaluations: int = 200
    averaging: Mapping = field(default_factory=dict)
    sigma_floor: float = CAPTURE_SIGMA_FLOOR
    missing_sigma: float = DEFAULT_SIGMA

    def __post_init__(self) -> None:
        _check_choice(self.sigma_source, SIGMA_SOURCES, "sigma source")
        if not (np.isfinite(self.sigma_floor) and self.sigma_floor >= 0):
            raise InputError(
                f"The angle sigma floor must be zero or a positive number of radians; got "
                f"{self.sigma_floor}."
            )
        if not (np.isfinite(self.missing_sigma) and self.missing_sigma > 0):
            raise InputError(
                f"The sigma of angles without a standard error must be a positive number of "
                f"radians; got {self.missing_sigma}."
            )
        _check_choice(self.method, ("so3", "paper"), "resection method")
        _check_choice(self.initial, ("auto", "linear", "p3p"), "initial estimate")
        if not (np.isfinite(self.sigma) and self.sigma > 0):
            raise InputError("The angle sigma must be a positive number of radians.")
        unknown = sorted(set(self.averaging) - _AVERAGING_OPTIONS)
        if unknown:
            raise InputError(f"Unknown averaging option(s): {', '.join(unknown)}.")
        averaging = dict(self.averaging)
        if "noted_gaps" in averaging:  # stored as tuples, compared as tuples
            averaging["noted_gaps"] = tuple(tuple(map(float, g)) for g in averaging["noted_gaps"])
        object.__setattr__(self, "averaging", MappingProxyType(averaging))

    def resect_options(self) -> dict:
        return {
            "method": self.method,
            "initial": self.initial,
            "scale_by_variance_factor": self.scale_by_variance_factor,
            "reject_gross_errors": self.reject_gross_errors,
            "alpha": self.alpha,
            "penalty": self.penalty,
            "max_evaluations": self.max_evaluations,
        }


@dataclass(frozen=True, eq=False)
class Posture:
    """One capture of the array in one position: raw events, how they were solved, results."""

    id: str
    transmitter_id: str
    array_id: str
    events: RawEvents
    settings: SolveSettings
    averaged: AveragedAngles | None = None  # the averaged scan angles of the capture
    resection: ResectionResult | None = None
    captured_utc: str = ""
    label: str = ""
    # Left out of its estimate (its point's, or its array's probe calibration): by the user,
    # or from the start when its resection failed its global test.
    excluded: bool = False
    notes: str = ""


@dataclass(frozen=True, eq=False)
class ArrayRecord:
    """A receiver array: its geometry, how its receivers appear in the events, and its
    probe calibration with the postures that gave it."""

    id: str
    array: ReceiverArray
    receiver_ids: tuple[int, ...]  # the events' receiver ID of each receiver, array order
    source: str = "entered"
    source_file: str = ""
    source_sha256: str = ""
    serial: str = ""
    probe_calibration: ProbeCalibration | None = None
    calibration_postures: tuple[Posture, ...] = ()
    # The geometry the calibration postures were solved with, when the calibration then
    # replaced ``array`` by the calibrated one (000 Table 2 frame); None: ``array`` itself.
    calibration_array: ReceiverArray | None = None
    calibration_options: Mapping = field(default_factory=dict)  # of calibrate_probe
    notes: str = ""
    version: int = 1  # as for TransmitterRecord: a changed array in use is a new record
    supersedes: str = ""
    # The transmitter (version) the probe calibration was solved with; "" in files written
    # before versions were recorded (then its calibration postures say it).
    calibration_transmitter_id: str = ""

    def __post_init__(self) -> None:
        _check_choice(self.source, PARAMETER_SOURCES, "array source")
        unknown = sorted(set(self.calibration_options) - _PROBE_OPTIONS)
        if unknown:
            raise InputError(f"Unknown probe-calibration option(s): {', '.join(unknown)}.")
        object.__setattr__(
            self, "calibration_options", MappingProxyType(dict(self.calibration_options))
        )
        ids = tuple(int(i) for i in self.receiver_ids)
        if len(ids) != len(self.array):
            raise InputError(
                f"{len(ids)} receiver IDs were given for an array of {len(self.array)}."
            )
        if len(set(ids)) != len(ids):
            raise InputError("Each receiver of an array needs its own receiver ID.")
        object.__setattr__(self, "receiver_ids", ids)
        object.__setattr__(self, "calibration_postures", tuple(self.calibration_postures))

    @property
    def calibration_included(self) -> tuple[Posture, ...]:
        """The calibration postures that take part in the probe calibration (not excluded,
        solved), in order — as :attr:`MeasuredPoint.included` for a point."""
        return tuple(
            p for p in self.calibration_postures if not p.excluded and p.resection is not None
        )

    def geometry_of(self, posture: Posture) -> ReceiverArray:
        """The array geometry a posture of this array was (and is re-)solved with."""
        calibrating = any(p.id == posture.id for p in self.calibration_postures)
        if calibrating and self.calibration_array is not None:
            return self.calibration_array
        return self.array


@dataclass(frozen=True, eq=False)
class MeasuredPoint:
    """A point the probe was held on, from one or more postures."""

    id: str
    name: str
    postures: tuple[Posture, ...] = ()
    estimate: PostureSet | None = None  # the combined estimate of its included postures
    description: str = ""
    estimate_options: Mapping = field(
        default_factory=dict
    )  # of core.station.postures.combine_postures

    def __post_init__(self) -> None:
        if not self.name.strip():
            raise InputError("A measured point needs a name.")
        unknown = sorted(set(self.estimate_options) - _POINT_OPTIONS)
        if unknown:
            raise InputError(f"Unknown point-estimate option(s): {', '.join(unknown)}.")
        object.__setattr__(self, "postures", tuple(self.postures))
        object.__setattr__(self, "estimate_options", MappingProxyType(dict(self.estimate_options)))

    @property
    def included(self) -> tuple[Posture, ...]:
        """The postures that take part in the estimate (not excluded, solved)."""
        return tuple(p for p in self.postures if not p.excluded and p.resection is not None)

    def posture(self, posture_id: str) -> Posture:
        for p in self.postures:
            if p.id == posture_id:
                return p
        raise InputError(f"Point {self.name} has no posture {posture_id}.")


@dataclass(frozen=True, eq=False)
class ControlPointRecord:
    """Control points from the total station, with the file they came from."""

    id: str
    points: ControlPointSet
    source_file: str = ""  # the file's name as imported
    source_sha256: str = ""  # of the file's bytes, so the report can name exactly which
    imported_utc: str = ""
    notes: str = ""


_DOCK_OPTIONS = frozenset(inspect.signature(helmert.estimate).parameters) - {
    "source",
    "target",
    "scale",
    "ids",
    "use",
}


@dataclass(frozen=True)
class DockingSettings:
    """How a docking was solved: the scale (True: estimated, False: 1, a number: held) and
    keyword options of :func:`core.docking.estimate.dock` (robust, alpha, lock, covariances …)."""

    scale: bool | float = True
    options: Mapping = field(default_factory=dict)
    check_tolerance: str = "predicted"
    check_k: float = DEFAULT_CHECK_K
    check_fixed_mm: float | None = None

    def __post_init__(self) -> None:
        unknown = sorted(set(self.options) - _DOCK_OPTIONS)
        if unknown:
            raise InputError(f"Unknown docking option(s): {', '.join(unknown)}.")
        object.__setattr__(self, "options", MappingProxyType(dict(self.options)))
        self.tolerance()  # CheckTolerance's own checks

    def tolerance(self) -> CheckTolerance:
        """How the check points are judged: ``check_tolerance`` "predicted" (``check_k``
        times the predicted spread of each discrepancy) or "fixed" (``check_fixed_mm``)."""
        return CheckTolerance(self.check_tolerance, float(self.check_k), self.check_fixed_mm)


@dataclass(frozen=True, eq=False)
class DockingRecord:
    """A docking of the transmitter to control points: the inputs as solved, the settings,
    and the estimate (parameters, covariance, per-point residuals and use, check table).

    ``source`` holds the transmitter-frame points as they were docked (with covariances), so
    that the docking can be solved again exactly; ``point_ids`` says which measured point
    each came from; ``use`` maps point IDs to "docking", "check" or "off".
    ``acceptance_note`` is the reason the crew gave when they accepted the docking although
    its verdict (:func:`core.docking.checks.judge_docking`) was not PASS; empty otherwise.
    """

    id: str
    control_points_id: str
    source: ControlPointSet
    use: Mapping[str, str]
    settings: DockingSettings
    estimate: object | None = None
    point_ids: Mapping[str, str] = field(default_factory=dict)
    solved_utc: str = ""
    label: str = ""
    notes: str = ""
    acceptance_note: str = ""
    # The instrument versions (transmitter and array record ids) the docked points were
    # solved with, as they were when the docking was solved: a docking is outdated when
    # one of them is replaced, even if its points were re-solved since. Empty in files
    # written before issue 18; those dockings are outdated through their points only.
    instruments: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "use", MappingProxyType(dict(self.use)))
        object.__setattr__(self, "point_ids", MappingProxyType(dict(self.point_ids)))
        object.__setattr__(self, "instruments", tuple(sorted(set(self.instruments))))


_NETWORK_OPTIONS = frozenset(inspect.signature(network.calibrate_network).parameters) - {
    "problem",
    "initial",
    "swarm",
    "search_box",
    "progress",  # a GUI's progress bar, not a setting of the result
}


@dataclass(frozen=True)
class NetworkSettings:
    """Keyword options of :func:`core.network.calibrate_network` (algorithm, form, jacobian,
    scale_by_variance_factor, allow_weak, max_evaluations, rng seed)."""

    options: Mapping = field(default_factory=dict)

    def __post_init__(self) -> None:
        unknown = sorted(set(self.options) - _NETWORK_OPTIONS)
        if unknown:
            raise InputError(f"Unknown network-calibration option(s): {', '.join(unknown)}.")
        rng = self.options.get("rng", 0)
        if rng is not None and not isinstance(rng, int):
            raise InputError("A stored network calibration needs an integer seed (rng).")
        object.__setattr__(self, "options", MappingProxyType(dict(self.options)))


@dataclass(frozen=True, eq=False)
class NetworkRecord:
    """A network calibration: the problem it was solved from (transmitters, angles, sigmas,
    distances, known points, what was estimated), the settings, and the result.
    ``postures`` names the postures whose captures gave the angles, if any."""

    id: str
    problem: network.NetworkProblem
    settings: NetworkSettings
    calibration: object | None = None
    postures: tuple[str, ...] = ()
    solved_utc: str = ""
    label: str = ""
    notes: str = ""


@dataclass(frozen=True)
class LogEntry:
    """One thing the user did: when (UTC), who, on which computer, what, to what."""

    time_utc: str
    user: str
    host: str
    action: str
    target: str = ""
    detail: str = ""


# ---------------------------------------------------------------------------- the state
@dataclass(frozen=True)
class Outdated:
    """Ids of the results solved with instrument versions that were replaced since."""

    postures: frozenset[str] = frozenset()
    calibrations: frozenset[str] = frozenset()  # array ids whose probe calibration is
    points: frozenset[str] = frozenset()
    dockings: frozenset[str] = frozenset()

    def __bool__(self) -> bool:
        return bool(self.postures or self.calibrations or self.points or self.dockings)

    def describe(self) -> str:
        parts = [
            (len(self.postures), "posture"),
            (len(self.calibrations), "probe calibration"),
            (len(self.points), "point"),
            (len(self.dockings), "docking"),
        ]
        return ", ".join(f"{n} {what}{'s' if n != 1 else ''}" for n, what in parts if n)


COLLECTIONS = ("transmitters", "arrays", "points", "control_points", "dockings", "networks")


@dataclass(frozen=True, eq=False)
class ProjectState:
    """Everything a project holds, immutable. Collections map record id → record in the
    order the records were made."""

    project_id: str
    created_utc: str
    metadata: Metadata = field(default_factory=Metadata)
    transmitters: Mapping[str, TransmitterRecord] = field(default_factory=dict)
    arrays: Mapping[str, ArrayRecord] = field(default_factory=dict)
    points: Mapping[str, MeasuredPoint] = field(default_factory=dict)
    control_points: Mapping[str, ControlPointRecord] = field(default_factory=dict)
    dockings: Mapping[str, DockingRecord] = field(default_factory=dict)
    networks: Mapping[str, NetworkRecord] = field(default_factory=dict)
    log: tuple[LogEntry, ...] = ()
    next_ids: Mapping[str, int] = field(default_factory=dict)
    revision: int = 0

    def __post_init__(self) -> None:
        for name in (*COLLECTIONS, "next_ids"):
            object.__setattr__(self, name, MappingProxyType(dict(getattr(self, name))))
        object.__setattr__(self, "log", tuple(self.log))

    def postures(self) -> Iterator[tuple[str, Posture]]:
        """Every posture with the id of its owner (a point or, for calibration, an array)."""
        for array in self.arrays.values():
            for p in array.calibration_postures:
                yield array.id, p
        for point in self.points.values():
            for p in point.postures:
                yield point.id, p

    def find_posture(self, posture_id: str) -> tuple[str, Posture]:
        for owner, p in self.postures():
            if p.id == posture_id:
                return owner, p
        raise InputError(f"The project has no posture {posture_id}.")

    # ------------------------------------------------------------ instrument versions
    def superseded(self) -> frozenset[str]:
        """Ids of transmitter and array records a newer version replaces."""
        return frozenset(
            r.supersedes
            for r in (*self.transmitters.values(), *self.arrays.values())
            if r.supersedes
        )

    def current(self, collection: str) -> tuple:
        """The current versions of ``"transmitters"`` or ``"arrays"`` (not superseded)."""
        old = self.superseded()
        return tuple(r for r in getattr(self, collection).values() if r.id not in old)

    def current_version_of(self, collection: str, record_id: str):
        """The newest version of the instrument ``record_id`` is a version of."""
        records = getattr(self, collection)
        newer = {r.supersedes: r for r in records.values() if r.supersedes}
        record = records[record_id]
        while record.id in newer:
            record = newer[record.id]
        return record

    def outdated(self) -> Outdated:
        """What was solved with an instrument version that a newer one has replaced."""
        old = self.superseded()

        def stale(p: Posture) -> bool:
            return p.transmitter_id in old or p.array_id in old

        postures = frozenset(p.id for _, p in self.postures() if stale(p))
        calibrations = frozenset(
            a.id
            for a in self.arrays.values()
            if a.probe_calibration is not None
            and (
                a.id in old
                or a.calibration_transmitter_id in old
                or any(p.id in postures for p in a.calibration_postures)
            )
        )
        points = frozenset(
            pt.id
            for pt in self.points.values()
            if any(p.id in postures for p in pt.postures)
            or any(p.array_id in calibrations for p in pt.included)
        )
        dockings = frozenset(
            d.id
            for d in self.dockings.values()
            if set(d.point_ids.values()) & points or set(d.instruments) & old
        )
        return Outdated(postures, calibrations, points, dockings)

    def instruments_of_points(self, point_ids) -> tuple[str, ...]:
        """The instrument versions the points' estimates rest on: the transmitters and
        arrays of their included postures, and those of the arrays' probe calibrations."""
        used: set[str] = set()
        for point_id in point_ids:
            point = self.points.get(point_id)
            for posture in point.included if point is not None else ():
                used |= {posture.transmitter_id, posture.array_id}
                array = self.arrays.get(posture.array_id)
                if array is not None and array.calibration_transmitter_id:
                    used.add(array.calibration_transmitter_id)
        return tuple(sorted(used))

    def raw_event_blocks(self) -> dict[str, RawEvents]:
        return {p.events.block_id: p.events for _, p in self.postures()}

    @property
    def event_count(self) -> int:
        return sum(p.events.count for _, p in self.postures())
