"""The control-point report as plain data, built from a saved project opened for review.

:func:`build_report` reads a :class:`~core.project.review.ProjectReview` (read-only: no
lock, nothing written) and computes every number the report shows — the check-point
verdicts through :func:`core.docking.checks.judge_checks`, the 95 % radii through
:func:`core.uncertainty.coverage.radial_quantile` — so that the PDF, the HTML, the exports
and the GUI all say the same thing and none of them does arithmetic. Lengths are mm and
angles rad here, as everywhere in ``core``; the renderers format them in the project's
display units and say which.

A docking is *accepted* when its record's label is ``"accepted"`` (what the Docking page's
"Accept" writes); with several, the last one made counts, as in the GUI.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from core.docking.checks import CheckJudgement, CheckTolerance, judge_checks
from core.docking.transform import CONVENTIONS, HelmertParameters
from core.errors import FieldCalError, InputError
from core.project import records
from core.project.review import ProjectReview
from core.project.schema import program_version
from core.report.text import clean
from core.station.postures import PostureSet, SelfVerificationTable
from core.uncertainty.coverage import PROBABILITY, radial_quantile
from core.units import DisplayUnits

ACCEPTED_LABEL = "accepted"

#: Kinds of warning the report lists today. Others (an instrument changed after the
#: measurement, a docking accepted over a failing check with its reason) are new kinds of
#: :class:`ReportWarning` when the project records them.
WARNING_KINDS = (
    "no accepted docking",
    "check point beyond tolerance",
    "no check points",
    "global test failed",
    "w-test suspect",
    "rejected point",
    "point left out",
    "excluded posture",
    "posture not solved",
    "inconsistent point",
    "probe calibration",
    "solver note",
    "not reproducible",
    "file problem",
)
SEVERITIES = ("fail", "warning", "note")


@dataclass(frozen=True)
class ReportWarning:
    """One thing the inspector must see: what kind, about what (a point, posture or
    record — user text, cleaned by the renderers), and what it means."""

    kind: str
    subject: str
    message: str
    severity: str = "warning"  # "fail", "warning" or "note"

    def __post_init__(self) -> None:
        if self.severity not in SEVERITIES:
            raise InputError(f"Unknown warning severity {self.severity!r}.")


# ---------------------------------------------------------------------------- sections
@dataclass(frozen=True)
class Header:
    project_name: str
    site: str
    operator: str
    notes: str
    instruments: tuple[records.Instrument, ...]
    transmitter_serials: tuple[str, ...]
    array_serials: tuple[str, ...]
    generated_utc: str
    generated_local: str
    fieldcal_version: str
    file_name: str
    file_sha256: str
    file_size_bytes: int
    file_revision: int
    file_modified_utc: str
    file_program_version: str
    project_id: str
    units: DisplayUnits


@dataclass(frozen=True)
class Verdict:
    """The summary box: accepted or not, the check points against their tolerance, the
    global test, and every warning."""

    accepted: bool
    headline: str
    docking_id: str
    checks: CheckJudgement | None
    check_rule: str
    global_test_passed: bool | None
    warnings: tuple[ReportWarning, ...]

    @property
    def check_verdict(self) -> str:
        return self.checks.verdict if self.checks is not None else "NO DOCKING"


@dataclass(frozen=True)
class Parameter:
    """A named value with its standard deviation (NaN: not known) and unit."""

    name: str
    value: float
    std: float
    unit: str


@dataclass(frozen=True)
class TransmitterInfo:
    id: str
    name: str
    serial: str
    source: str
    source_file: str
    source_sha256: str
    channel: int
    parametrization: str
    parameters: tuple[Parameter, ...]
    rotation_sign: int
    notes: str


@dataclass(frozen=True)
class ReceiverRow:
    name: str
    receiver_id: int
    position: np.ndarray  # (3,) mm, array frame


@dataclass(frozen=True)
class ProbeInfo:
    offset: np.ndarray
    offset_std: np.ndarray
    pivot: np.ndarray
    pivot_std: np.ndarray
    posture_labels: tuple[str, ...]
    residuals: np.ndarray  # (M, 3) mm
    residual_norms: np.ndarray
    rms_mm: float
    chi2: float
    dof: int
    p_value: float
    consistent: bool
    suspect: str | None
    systematic: bool
    verdict: str


@dataclass(frozen=True)
class ArrayInfo:
    id: str
    serial: str
    source: str
    source_file: str
    position_sigma: float  # mm per coordinate, the array's calibration σ
    receivers: tuple[ReceiverRow, ...]
    probe: ProbeInfo | None
    notes: str


@dataclass(frozen=True)
class PostureRow:
    label: str
    posture_id: str
    used: bool
    reason: str  # why not used, or what was noticed ("" when used without remark)
    events: int
    receivers_used: int
    captured_utc: str


@dataclass(frozen=True)
class PointInfo:
    id: str
    name: str
    description: str
    position: np.ndarray | None  # (3,) mm in the tx frame, None without an estimate
    std: np.ndarray | None
    postures: tuple[PostureRow, ...]
    table: SelfVerificationTable | None
    consistent: bool | None

    @property
    def used_count(self) -> int:
        return sum(p.used for p in self.postures)


@dataclass(frozen=True)
class DockingPointRow:
    id: str
    use: str
    target: np.ndarray  # (3,) the control point's site coordinates (E, N, Z), mm
    residual: np.ndarray  # (3,) target − transformed, mm (E, N, Z)
    length: float
    residual_std: np.ndarray
    w_max: float
    mdb_max: float
    redundancy: float
    weight: float
    flagged: bool  # |w| above the critical value
    rejected: bool  # a docking point the robust estimate gave weight 0


@dataclass(frozen=True)
class CheckRow:
    id: str
    difference: np.ndarray  # (3,) DX, DY, DZ = reference − transformed, mm
    length: float
    tolerance: float
    verdict: str


@dataclass(frozen=True)
class LeaveOneOutRow:
    id: str
    max_shift: float
    prediction_length: float
    scale_ppm: float


@dataclass(frozen=True)
class DockingInfo:
    id: str
    label: str
    accepted: bool
    solved_utc: str
    control_points_file: str
    control_points_sha256: str
    scale_setting: str
    control_points_sigma: str  # how the control points' uncertainty entered the docking
    parameters: dict[str, HelmertParameters]  # convention → parameters
    scale_rotation_correlation: np.ndarray  # (3,) corr(dS, rX/rY/rZ), position vector
    rotation_matrix: np.ndarray
    translation: np.ndarray
    scale: float
    covariance: np.ndarray | None  # (7, 7) over (ε, t, s), see core.docking.transform
    proj: str
    points: tuple[DockingPointRow, ...]
    checks: tuple[CheckRow, ...]
    check_mean: np.ndarray  # (4,) over DX, DY, DZ, ΔL
    check_rms: np.ndarray
    check_max: np.ndarray
    variance_factor: float
    redundancy: int
    chi2: float
    global_test_p: float
    alpha: float
    critical_value: float
    suspect: str | None
    leave_one_out: tuple[LeaveOneOutRow, ...]
    most_influential: str | None
    rejected: tuple[str, ...]
    robust: bool
    notes: tuple[str, ...]


@dataclass(frozen=True)
class SitePoint:
    """A measured point in the site frame: (E, N, Z) mm, its covariance and 95 % radius."""

    name: str
    site: np.ndarray
    site_covariance: np.ndarray
    radius95: float
    tx: np.ndarray
    tx_covariance: np.ndarray
    tx_radius95: float
    postures: int

    @property
    def site_std(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.site_covariance), 0.0, None))

    @property
    def tx_std(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.tx_covariance), 0.0, None))


@dataclass(frozen=True)
class Report:
    """Everything the report shows, in the order it shows it."""

    header: Header
    verdict: Verdict
    transmitters: tuple[TransmitterInfo, ...]
    arrays: tuple[ArrayInfo, ...]
    points: tuple[PointInfo, ...]
    docking: DockingInfo | None
    site_points: tuple[SitePoint, ...]
    tolerance: CheckTolerance
    probability: float = PROBABILITY

    @property
    def warnings(self) -> tuple[ReportWarning, ...]:
        return self.verdict.warnings

    @property
    def accepted(self) -> bool:
        return self.verdict.accepted


# ---------------------------------------------------------------------------- building
def accepted_docking(dockings: Sequence[records.DockingRecord]) -> records.DockingRecord | None:
    """The docking the crew accepted: the last record labelled ``"accepted"``."""
    accepted = [d for d in dockings if d.label == ACCEPTED_LABEL and d.estimate is not None]
    return accepted[-1] if accepted else None


def check_tolerance_of(metadata) -> CheckTolerance:
    """The project's check tolerance if its metadata holds one, else the default rule."""
    stored = getattr(metadata, "check_tolerance", None)
    return stored if isinstance(stored, CheckTolerance) else CheckTolerance()


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as file:
        for chunk in iter(lambda: file.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def build_report(
    review: ProjectReview,
    *,
    tolerance: CheckTolerance | None = None,
    reproduce: bool = False,
    now: datetime | None = None,
    progress: Callable[[float, str], None] | None = None,
) -> Report:
    """The report of the project ``review`` opened.

    Args:
        tolerance: the check-point rule; default the project's (or ``CheckTolerance()``).
        reproduce: also solve every stored result again from the raw events
            (:meth:`ProjectReview.check_reproducible`) and warn about each that differs —
            thorough, and as slow as solving the whole project again.
        now: the report's time (default: now), for reproducible output in tests.
        progress: called with (fraction, what) between steps.
    """
    step = progress or (lambda fraction, what: None)
    summary = review.summary
    metadata = summary.metadata
    rule = tolerance if tolerance is not None else check_tolerance_of(metadata)
    warnings: list[ReportWarning] = []

    step(0.0, "header")
    header = _header(review, now or datetime.now(UTC))
    transmitters = tuple(_transmitter(t) for t in summary.transmitters)
    arrays = tuple(_array(a, warnings) for a in summary.arrays)

    step(0.1, "measured points")
    points, estimates = _measured_points(review, summary, warnings, step)
    step(0.7, "docking")
    record, accepted, docking, judgement = _reported_docking(summary, rule, warnings)
    site = site_points(record.estimate if record else None, estimates)
    _outdated_warnings(summary, warnings)
    _file_warnings(summary, warnings)
    if reproduce:
        step(0.8, "solving again from the raw events")
        _reproducibility_warnings(review, warnings)
    step(0.95, "verdict")
    verdict = _verdict(accepted, docking, judgement, rule, warnings)
    step(1.0, "done")
    return Report(header, verdict, transmitters, arrays, tuple(points), docking, site, rule)


def _measured_points(review: ProjectReview, summary, warnings: list[ReportWarning], step):
    """Every measured point's section, and the estimates the site points come from
    (name → (estimate, postures used))."""
    points, estimates = [], {}
    stored = review.points()  # estimates only; the catalog lists the postures
    for k, point in enumerate(stored):
        info = _point(review, point, summary.postures_of(point.id), warnings)
        points.append(info)
        if isinstance(point.estimate, PostureSet):
            estimates[point.name] = (point.estimate, info.used_count)
        if k % 20 == 19:
            step(0.1 + 0.6 * (k + 1) / len(stored), "measured points")

    return points, estimates


def _reported_docking(summary, rule: CheckTolerance, warnings: list[ReportWarning]):
    """(record, accepted, docking section, check judgement) of the docking the report
    states: the accepted one, else the latest solved one under a "not accepted" warning."""
    record = accepted_docking(summary.dockings)
    accepted = record is not None
    if record is None:
        solved = [d for d in summary.dockings if d.estimate is not None]
        record = solved[-1] if solved else None
        warnings.insert(
            0,
            ReportWarning(
                "no accepted docking",
                record.id if record is not None else "project",
                "No docking was accepted: the site coordinates are not certified."
                + (f" Shown: the latest docking ({record.id}), not accepted." if record else ""),
                "fail",
            ),
        )
    docking = judgement = None
    if record is not None:
        control = {c.id: c for c in summary.control_points}.get(record.control_points_id)
        judgement = judge_checks(record.estimate.check, rule)
        docking = _docking(record, control, judgement, accepted, warnings)
        if accepted and record.acceptance_note and judgement.verdict == "FAIL":
            warnings.append(
                ReportWarning(
                    "accepted over a failing check",
                    record.id,
                    f"Docking {record.id} was accepted although its check points fail "
                    f"({judgement.summary()}). Reason recorded: "
                    f"{clean(record.acceptance_note, 600)}",
                    "fail",
                )
            )
    return record, accepted, docking, judgement


def _file_warnings(summary, warnings: list[ReportWarning]) -> None:
    """A warning per problem found when the file was read."""
    for problem in summary.problems:
        warnings.append(
            ReportWarning(
                "file problem",
                problem.location,
                problem.message,
                "fail" if problem.severity == "error" else "warning",
            )
        )


def _reproducibility_warnings(review: ProjectReview, warnings: list[ReportWarning]) -> None:
    """A warning per stored result that solving again from the raw events does not give."""
    for line in review.check_reproducible():
        warnings.append(
            ReportWarning(
                "not reproducible",
                line.split(":")[0],
                f"Solving again from the stored raw events does not give the stored result: {line}",
                "fail",
            )
        )


def _outdated_warnings(summary, warnings: list[ReportWarning]) -> None:
    """A warning for every result solved with an instrument version that a newer one has
    replaced since — the same rule as :meth:`core.project.records.ProjectState.outdated`,
    read from the review's records and posture catalog without opening the postures."""
    old = {r.supersedes for r in (*summary.transmitters, *summary.arrays) if r.supersedes}
    if not old:
        return
    stale = {
        row.posture_id
        for row in summary.postures
        if row.transmitter_id in old or row.array_id in old
    }
    calibrations = {
        a.id
        for a in summary.arrays
        if a.probe_calibration is not None
        and (
            a.id in old
            or a.calibration_transmitter_id in old
            or any(
                row.posture_id in stale
                for row in summary.postures
                if row.owner_kind == "calibration" and row.owner_id == a.id
            )
        )
    }
    points = {
        row.owner_id
        for row in summary.postures
        if row.owner_kind == "point"
        and (row.posture_id in stale or (row.array_id in calibrations and not row.excluded))
    }
    names = {p.point_id: p.name for p in summary.points}
    for array_id in sorted(calibrations):
        warnings.append(
            ReportWarning(
                "outdated",
                array_id,
                f"The probe calibration of array {array_id} was solved with an instrument "
                "version that has been changed since: re-solve it with the new instruments.",
                "fail",
            )
        )
    for point_id in sorted(points):
        warnings.append(
            ReportWarning(
                "outdated",
                names.get(point_id, point_id),
                f"Point {names.get(point_id, point_id)} was measured with an instrument version "
                "that has been changed since: re-solve it with the new instruments.",
                "fail",
            )
        )
    for docking in summary.dockings:
        if set(docking.point_ids.values()) & points:
            warnings.append(
                ReportWarning(
                    "outdated",
                    docking.id,
                    f"Docking {docking.id} uses points measured with an instrument version "
                    "that has been changed since: re-solve and dock again.",
                    "fail",
                )
            )


def _header(review: ProjectReview, now: datetime) -> Header:
    summary = review.summary
    meta = summary.metadata
    utc = now.astimezone(UTC)
    local = now.astimezone()
    offset = local.strftime("%z")
    return Header(
        project_name=meta.project_name,
        site=meta.site,
        operator=meta.operator,
        notes=meta.notes,
        instruments=tuple(meta.instruments),
        transmitter_serials=tuple(t.serial for t in summary.transmitters if t.serial),
        array_serials=tuple(a.serial for a in summary.arrays if a.serial),
        generated_utc=utc.strftime("%Y-%m-%d %H:%M:%S UTC"),
        generated_local=local.strftime("%Y-%m-%d %H:%M:%S ")
        + (f"{local.tzname() or ''} (UTC{offset[:3]}:{offset[3:]})".strip()),
        fieldcal_version=program_version(),
        file_name=review.path.name,
        file_sha256=file_sha256(review.path),
        file_size_bytes=summary.size_bytes,
        file_revision=summary.header.revision,
        file_modified_utc=summary.header.modified_utc,
        file_program_version=summary.header.program_version,
        project_id=summary.header.project_id,
        units=meta.display_units,
    )


_INCLINATION_NAMES = ("phi1", "phi2", "theta_off", "delta_z")
_ALPHA_NAMES = ("alpha0", "alpha1", "alpha2")


def _transmitter(record: records.TransmitterRecord) -> TransmitterInfo:
    """The internal parameters in the parametrization they came in: the stored uncertainty
    names it (001 inclinations, 003 alphas); otherwise the plane normals of 000 Table 1."""
    tx = record.transmitter
    names = record.uncertainty.names if record.uncertainty is not None else ()
    sigma = dict(zip(names, record.uncertainty.std, strict=True)) if names else {}
    nan = float("nan")
    parameters: list[Parameter] = []
    kind = "plane normals and offsets (000 Table 1)"
    try:
        if set(names) >= set(_INCLINATION_NAMES):
            values = tx.to_inclinations()
            kind = "inclinations φ1, φ2, θoff, Δz (001)"
            units = ("rad", "rad", "rad", "mm")
            for n, v, u in zip(_INCLINATION_NAMES, values, units, strict=True):
                parameters.append(Parameter(n, float(v), float(sigma.get(n, nan)), u))
        elif set(names) >= set(_ALPHA_NAMES):
            values = tx.to_alphas()
            kind = "angles α0, α1, α2 (003)"
            for n, v in zip(_ALPHA_NAMES, values, strict=True):
                parameters.append(Parameter(n, float(v), float(sigma.get(n, nan)), "rad"))
    except FieldCalError:
        parameters = []
        kind = "plane normals and offsets (000 Table 1)"
    if not parameters:
        for j in range(2):
            for axis, value in zip("abc", tx.normals[j], strict=True):
                parameters.append(Parameter(f"n{j + 1}.{axis}", float(value), nan, ""))
            parameters.append(Parameter(f"d{j + 1}", float(tx.offsets[j]), nan, "mm"))
    return TransmitterInfo(
        record.id,
        tx.name,
        record.serial,
        record.source,
        record.source_file,
        record.source_sha256,
        record.channel,
        kind,
        tuple(parameters),
        tx.rotation_sign,
        record.notes,
    )


def _array(record: records.ArrayRecord, warnings: list[ReportWarning]) -> ArrayInfo:
    geometry = record.array
    receivers = tuple(
        ReceiverRow(str(name), rid, np.array(pos, dtype=float))
        for name, rid, pos in zip(
            geometry.names, record.receiver_ids, geometry.positions, strict=True
        )
    )
    probe = None
    cal = record.probe_calibration
    if cal is not None:
        labels = tuple(p.label or p.id for p in record.calibration_postures)
        if len(labels) != cal.posture_count:
            labels = tuple(str(k + 1) for k in range(cal.posture_count))
        suspect = labels[cal.suspect] if cal.suspect is not None else None
        if cal.consistent:
            verdict = (
                f"PASS: the postures agree with their uncertainties (χ² = {cal.chi2:.1f} on "
                f"{cal.dof} degrees of freedom, p = {cal.p_value:.2f})."
            )
        else:
            verdict = (
                f"FAIL: the postures scatter more than their uncertainties allow (χ² = "
                f"{cal.chi2:.1f} on {cal.dof} degrees of freedom, p = {cal.p_value:.2g})."
            )
            if suspect is not None:
                verdict += f" Posture {suspect} disagrees with the others."
            if cal.systematic:
                verdict += " No single posture explains it: check the array or the nest."
            warnings.append(
                ReportWarning("probe calibration", record.serial or record.id, verdict, "warning")
            )
        probe = ProbeInfo(
            cal.offset,
            cal.offset_std,
            cal.pivot,
            cal.pivot_std,
            labels,
            cal.residuals,
            cal.residual_norms,
            cal.rms_mm,
            cal.chi2,
            cal.dof,
            cal.p_value,
            cal.consistent,
            suspect,
            cal.systematic,
            verdict,
        )
    return ArrayInfo(
        record.id,
        record.serial,
        record.source,
        record.source_file,
        float(geometry.position_sigma),
        receivers,
        probe,
        record.notes,
    )


def _point(
    review: ProjectReview, point: records.MeasuredPoint, catalog_rows, warnings: list[ReportWarning]
) -> PointInfo:
    estimate = point.estimate if isinstance(point.estimate, PostureSet) else None
    table = estimate.verification_table() if estimate is not None else None
    suspect_label = (
        estimate.labels[estimate.suspect]
        if estimate is not None and estimate.suspect is not None
        else None
    )
    postures = []
    for row in catalog_rows:
        label = row.label or row.posture_id
        if row.excluded:
            # Only an excluded posture's record is read: its notes may say why.
            note = review.posture(row.posture_id).notes
            reason = "excluded by the operator" + (f": {note}" if note else "")
            warnings.append(
                ReportWarning(
                    "excluded posture",
                    f"{point.name} / {label}",
                    f"Point {point.name}: posture “{label}” was left out of its estimate "
                    f"({reason}).",
                    "note",
                )
            )
        elif not row.solved:
            reason = "not solved (no resection)"
            warnings.append(
                ReportWarning(
                    "posture not solved",
                    f"{point.name} / {label}",
                    f"Point {point.name}: posture “{label}” has no solution and is not used.",
                    "warning",
                )
            )
        elif suspect_label is not None and label == suspect_label:
            reason = "used; disagrees with the other postures (local test)"
        else:
            reason = ""
        postures.append(
            PostureRow(
                label,
                row.posture_id,
                not row.excluded and row.solved,
                reason,
                row.event_count,
                row.receivers_used,
                row.captured_utc,
            )
        )
    if estimate is not None and (not estimate.consistent or estimate.suspect is not None):
        warnings.append(
            ReportWarning(
                "inconsistent point",
                point.name,
                f"Point {point.name}: {table.consistency}",
                "warning",
            )
        )
    return PointInfo(
        point.id,
        point.name,
        point.description,
        None if estimate is None else estimate.point.copy(),
        None if estimate is None else estimate.std.copy(),
        tuple(postures),
        table,
        None if estimate is None else bool(estimate.consistent),
    )


def _docking(
    record: records.DockingRecord,
    control,
    judgement: CheckJudgement,
    accepted: bool,
    warnings: list[ReportWarning],
) -> DockingInfo:
    est = record.estimate
    parameters = {c: est.parameters(c) for c in CONVENTIONS}
    corr = parameters["position_vector"].correlation
    scale_free = "scale" in est.estimated
    scale_corr = corr[6, 3:6] if corr is not None and scale_free else np.full(3, np.nan)
    rows, rejected = _docking_point_rows(est, warnings)
    checks = _check_rows(est, judgement, warnings)
    _docking_test_warnings(record, est, warnings)
    loo, most = _leave_one_out_rows(est)
    critical = est.critical_value
    scale = record.settings.scale
    scale_setting = (
        "estimated"
        if scale is True
        else ("held at 1" if scale is False else f"held at {float(scale):.9g}")
    )
    stated_sigma = record.settings.options.get("target_covariance")
    if stated_sigma is not None and np.ndim(stated_sigma) == 0:
        control_sigma = f"{float(stated_sigma):g} mm per axis (entered at docking)"
    elif stated_sigma is not None:
        control_sigma = "as given at docking, per point"
    elif control is not None and control.points.covariance is not None:
        control_sigma = "as stated in the control points' file"
    else:
        control_sigma = "none stated: the control points were taken as exact"
    return DockingInfo(
        id=record.id,
        label=record.label,
        accepted=accepted,
        solved_utc=record.solved_utc,
        control_points_file=control.source_file if control is not None else "",
        control_points_sha256=control.source_sha256 if control is not None else "",
        scale_setting=scale_setting,
        control_points_sigma=control_sigma,
        parameters=parameters,
        scale_rotation_correlation=scale_corr,
        rotation_matrix=np.array(est.rotation),
        translation=np.array(est.translation),
        scale=float(est.scale),
        covariance=None if est.covariance is None else np.array(est.covariance),
        proj=est.to_proj("position_vector", pipeline=True),
        points=tuple(rows),
        checks=tuple(checks),
        check_mean=np.array(est.check.mean),
        check_rms=np.array(est.check.rms),
        check_max=np.array(est.check.max_abs),
        variance_factor=float(est.variance_factor),
        redundancy=int(est.redundancy),
        chi2=float(est.chi2),
        global_test_p=float(est.global_test_p),
        alpha=float(est.alpha),
        critical_value=float(critical),
        suspect=est.suspect,
        leave_one_out=loo,
        most_influential=most,
        rejected=tuple(rejected),
        robust=bool(est.robust),
        notes=tuple(est.notes),
    )


def _docking_point_rows(est, warnings: list[ReportWarning]):
    """Each point's residual, w-test, MDB and weight; a warning per rejected, left-out or
    flagged point. Returns (rows, rejected ids)."""
    table = est.points
    critical = est.critical_value
    rows = []
    rejected = []
    w_max = table.w_max
    for k, point_id in enumerate(table.ids):
        use = table.use[k]
        is_rejected = use == "docking" and table.weights[k] == 0
        flagged = bool(np.isfinite(w_max[k]) and w_max[k] > critical)
        if is_rejected:
            rejected.append(point_id)
        mdb = table.mdb[k]
        rows.append(
            DockingPointRow(
                point_id,
                use,
                table.target[k].copy(),
                table.residuals[k].copy(),
                float(np.linalg.norm(table.residuals[k])),
                table.residual_std[k].copy(),
                float(w_max[k]),
                float(np.nanmax(mdb)) if np.isfinite(mdb).any() else float("nan"),
                float(table.redundancy[k]),
                float(table.weights[k]),
                flagged,
                is_rejected,
            )
        )
        if is_rejected:
            warnings.append(
                ReportWarning(
                    "rejected point",
                    point_id,
                    f"Docking point {point_id} was rejected by the robust estimate (weight 0; "
                    f"|w| = {w_max[k]:.2f}).",
                    "warning",
                )
            )
        elif use == "off":
            warnings.append(
                ReportWarning(
                    "point left out",
                    point_id,
                    f"Point {point_id} is in both point sets but was left out of the docking.",
                    "note",
                )
            )
        elif flagged and use == "docking":
            warnings.append(
                ReportWarning(
                    "w-test suspect",
                    point_id,
                    f"Docking point {point_id} fails the w-test (|w| = {w_max[k]:.2f} > "
                    f"{critical:.2f} at α = {est.alpha:g})"
                    + (": the suspected gross error." if est.suspect == point_id else "."),
                    "warning",
                )
            )
    return rows, rejected


def _check_rows(est, judgement: CheckJudgement, warnings: list[ReportWarning]) -> list:
    """Each check point's 000 Table 6 row with its tolerance and verdict; a warning for
    each one beyond its tolerance."""
    checks = []
    verdicts = judgement.point_verdicts()
    for k, point_id in enumerate(est.check.ids):
        checks.append(
            CheckRow(
                point_id,
                est.check.differences[k].copy(),
                float(est.check.lengths[k]),
                float(judgement.tolerance_mm[k]),
                verdicts[k],
            )
        )
        if verdicts[k] == "FAIL":
            tol = judgement.tolerance_mm[k]
            warnings.append(
                ReportWarning(
                    "check point beyond tolerance",
                    point_id,
                    f"Check point {point_id}: ΔL {est.check.lengths[k]:.1f} mm exceeds its "
                    + (
                        f"tolerance {tol:.1f} mm ({judgement.rule.describe()})."
                        if np.isfinite(tol)
                        else "tolerance, which cannot be computed (no predicted spread)."
                    ),
                    "fail",
                )
            )
    return checks


def _docking_test_warnings(record, est, warnings: list[ReportWarning]) -> None:
    """Warnings for a docking without check points, a failed global test, and the solver's
    own notes."""
    if not est.check.ids:
        warnings.append(
            ReportWarning(
                "no check points",
                record.id,
                "The docking has no check points: nothing tests the transform independently.",
                "warning",
            )
        )
    if est.redundancy > 0 and est.global_test_p < est.alpha:
        warnings.append(
            ReportWarning(
                "global test failed",
                record.id,
                f"The docking's residuals are larger than the point sigmas allow (σ̂0² = "
                f"{est.variance_factor:.2f}, p = {est.global_test_p:.2g} < α = {est.alpha:g}).",
                "warning",
            )
        )
    for note in est.notes:
        warnings.append(ReportWarning("solver note", record.id, note, "note"))


def _leave_one_out_rows(est):
    """(rows of the leave-one-out view, the most influential point) — empty without it."""
    loo = ()
    most = None
    if est.leave_one_out is not None:
        view = est.leave_one_out
        loo = tuple(
            LeaveOneOutRow(
                i,
                float(view.max_shift[k]),
                float(np.linalg.norm(view.prediction[k])),
                float(view.delta_scale_ppm[k]),
            )
            for k, i in enumerate(view.ids)
        )
        most = view.most_influential
    return loo, most


def site_points(estimate, estimates: dict) -> tuple[SitePoint, ...]:
    """The measured points in the site frame of a docking ``estimate``: ``estimates`` maps
    point names to (PostureSet, postures used). Empty without a docking or points.

    The quoted covariance is the posture set's conservative one (inflated when its postures
    scatter more than predicted, never deflated) with the transform's propagated.
    """
    if estimate is None or not estimates:
        return ()
    names = list(estimates)
    tx = np.array([estimates[n][0].point for n in names])
    tx_cov = np.array([estimates[n][0].covariance_scaled for n in names])
    site, site_cov = estimate.apply_with_covariance(tx, tx_cov)
    r_site = radial_quantile(site_cov)
    r_tx = radial_quantile(tx_cov)
    return tuple(
        SitePoint(
            n,
            site[k],
            site_cov[k],
            float(r_site[k]),
            tx[k],
            tx_cov[k],
            float(r_tx[k]),
            int(estimates[n][1]),
        )
        for k, n in enumerate(names)
    )


def _verdict(accepted, docking, judgement, rule, warnings) -> Verdict:
    order = {s: k for k, s in enumerate(SEVERITIES)}
    ranked = tuple(sorted(warnings, key=lambda w: order[w.severity]))
    global_ok = None
    if docking is not None and docking.redundancy > 0:
        global_ok = bool(docking.global_test_p >= docking.alpha)
    checks = judgement.verdict if judgement is not None else "NO DOCKING"
    if not accepted:
        headline = "NOT ACCEPTED"
    elif checks == "PASS":
        headline = "ACCEPTED — CHECK POINTS PASS"
    elif checks == "FAIL":
        headline = "ACCEPTED — CHECK POINTS FAIL"
    else:
        headline = "ACCEPTED — NO INDEPENDENT CHECK"
    return Verdict(
        accepted,
        headline,
        docking.id if docking is not None else "",
        judgement,
        rule.describe(),
        global_ok,
        ranked,
    )
