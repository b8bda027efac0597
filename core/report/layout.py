"""The report laid out once, as sections of plain blocks, for every renderer.

:func:`report_sections` turns a :class:`~core.report.content.Report` into sections of
headings, field lists, tables, paragraphs, the verdict box, figures and the signature
block, with every number formatted (units written out). The PDF and HTML writers only
draw these blocks, so both formats carry the same content by construction. All text here
is plain (user text cleaned by :mod:`core.report.text`, not escaped): each renderer
escapes it for its own markup.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from core.docking.transform import ARCSEC
from core.report.content import Report
from core.report.figures import Figure, report_figures
from core.report.text import clean, name
from core.units import (
    ANGLE_SYMBOLS,
    DEFAULT_ANGLE_DECIMALS,
    DEFAULT_LENGTH_DECIMALS,
    angle_from_rad,
    length_from_mm,
)

DASH = "—"


# ---------------------------------------------------------------------------- blocks
@dataclass(frozen=True)
class Heading:
    text: str
    level: int = 2


@dataclass(frozen=True)
class Para:
    text: str
    kind: str = "body"  # "body", "small", "code", "fail", "good"


@dataclass(frozen=True)
class Fields:
    """Label → value pairs, shown as a two-column table."""

    rows: tuple[tuple[str, str], ...]


@dataclass(frozen=True)
class Table:
    """A table; ``align`` is "l" or "r" per column, ``marks`` per row: "" (plain),
    "fail", "bold" (summary rows) or "muted"."""

    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    align: str
    marks: tuple[str, ...] = ()
    widths: tuple[float, ...] = ()  # relative column widths; () = even
    caption: str = ""

    def mark(self, k: int) -> str:
        return self.marks[k] if k < len(self.marks) else ""


@dataclass(frozen=True)
class VerdictBox:
    headline: str
    passed: bool
    lines: tuple[tuple[str, str], ...]  # (severity or "", text)


@dataclass(frozen=True)
class FigureBlock:
    figure: Figure


@dataclass(frozen=True)
class Signature:
    fields: tuple[str, ...]


@dataclass(frozen=True)
class Section:
    key: str  # a stable name: "summary", "instruments", "points", "docking", …
    title: str
    blocks: tuple


# ---------------------------------------------------------------------------- numbers
def num(value, decimals: int = 1, signed: bool = False) -> str:
    """A number for a table; "—" for NaN or None."""
    if value is None:
        return DASH
    value = float(value)
    if not math.isfinite(value):
        return DASH
    value = round(value, decimals)
    if value == 0:
        value = 0.0  # no "−0.0" for a value that rounds to zero
    text = f"{value:+.{decimals}f}" if signed else f"{value:.{decimals}f}"
    return text.replace("-", "−")


class Formats:
    """The project's display units for lengths and angles."""

    def __init__(self, units):
        self.length = units.length
        self.angle = units.angle
        self.length_decimals = DEFAULT_LENGTH_DECIMALS[self.length]
        self.angle_decimals = DEFAULT_ANGLE_DECIMALS[self.angle]

    def coordinate(self, mm) -> str:
        return num(length_from_mm(float(mm), self.length), self.length_decimals)

    def angle_value(self, rad) -> str:
        return num(angle_from_rad(float(rad), self.angle), self.angle_decimals)

    @property
    def angle_symbol(self) -> str:
        return ANGLE_SYMBOLS[self.angle]


def _yes(flag) -> str:
    return "yes" if flag else "no"


# ---------------------------------------------------------------------------- sections
def report_sections(report: Report) -> tuple[Section, ...]:
    f = Formats(report.header.units)
    return (
        _summary(report),
        _instruments(report, f),
        _points(report, f),
        _docking(report, f),
        _figures(report),
        _site(report, f),
        _warnings(report),
    )


def _summary(report: Report) -> Section:
    h = report.header
    instruments = "; ".join(
        " ".join(x for x in (clean(i.role, 40), clean(i.model, 40), clean(i.serial, 40)) if x)
        for i in h.instruments
    )
    fields = (
        ("Project", clean(h.project_name, 200) or DASH),
        ("Site", clean(h.site, 200) or DASH),
        ("Operator", clean(h.operator, 200) or DASH),
        ("Instruments", instruments or DASH),
        ("Transmitter serial", ", ".join(name(s) for s in h.transmitter_serials) or DASH),
        ("Receiver array serial", ", ".join(name(s) for s in h.array_serials) or DASH),
        ("Report made (UTC)", h.generated_utc),
        ("Report made (local)", h.generated_local),
        ("FieldCal version", h.fieldcal_version),
        ("Project file", clean(h.file_name, 200)),
        ("SHA-256 of the file", h.file_sha256),
        (
            "File saved",
            f"{h.file_modified_utc} (revision {h.file_revision}, FieldCal "
            f"{h.file_program_version})",
        ),
        ("Project ID", h.project_id),
        (
            "Units",
            f"coordinates in {h.units.length}, angles in "
            f"{ANGLE_SYMBOLS[h.units.angle]}, uncertainties in mm (1σ unless stated)",
        ),
    )
    v = report.verdict
    lines: list[tuple[str, str]] = []
    if report.docking is not None:
        d = report.docking
        lines.append(
            (
                "" if v.accepted else "fail",
                f"Docking {d.id}: {'accepted' if v.accepted else 'NOT accepted'} "
                f"(solved {d.solved_utc or 'at an unknown time'}).",
            )
        )
        if v.checks is not None:
            lines.append(("fail" if v.check_verdict == "FAIL" else "", v.checks.summary()))
        if v.global_test_passed is not None:
            lines.append(
                (
                    "" if v.global_test_passed else "warning",
                    f"Global test {'passed' if v.global_test_passed else 'FAILED'}: σ̂0² = "
                    f"{d.variance_factor:.2f}, p = {d.global_test_p:.2g} (α = {d.alpha:g}).",
                )
            )
    counts = {s: sum(w.severity == s for w in v.warnings) for s in ("fail", "warning", "note")}
    lines.append(
        (
            "",
            f"{len(v.warnings)} warning(s): {counts['fail']} failing, {counts['warning']} "
            f"to check, {counts['note']} note(s).",
        )
    )
    for w in v.warnings:
        lines.append(
            (
                w.severity,
                f"{w.severity.upper()} · {w.kind} · {_subject(w)}: {clean(w.message, 400)}",
            )
        )
    passed = v.accepted and v.check_verdict == "PASS" and counts["fail"] == 0
    blocks = [
        Fields(fields),
        VerdictBox(v.headline, passed, tuple(lines)),
    ]
    if h.notes:
        blocks.append(Heading("Site notes", 3))
        blocks.append(Para(clean(h.notes, 1500, keep_lines=True)))
    blocks.append(Signature(("Checked by (name)", "Date", "Signature", "Remarks")))
    return Section("summary", "Control-point calibration report", tuple(blocks))


def _subject(w) -> str:
    return clean(w.subject, 80) or DASH


def _instruments(report: Report, f: Formats) -> Section:
    blocks: list = []
    for t in report.transmitters:
        blocks += _transmitter_blocks(t, f)
    for a in report.arrays:
        blocks += _array_blocks(a)
        blocks += _probe_blocks(a.probe)
    if not blocks:
        blocks.append(Para("The project holds no instruments.", "fail"))
    return Section("instruments", "Instruments", tuple(blocks))


def _transmitter_blocks(t, f: Formats) -> list:
    """A transmitter: where its parameters came from, and the parameters ± σ."""
    blocks: list = []
    blocks.append(Heading(f"Transmitter {name(t.serial or t.name or t.id)}", 3))
    blocks.append(
        Fields(
            (
                ("Record", t.id),
                ("Name", clean(t.name, 200) or DASH),
                ("Serial", name(t.serial)),
                (
                    "Parameters from",
                    t.source + (f": {clean(t.source_file, 200)}" if t.source_file else ""),
                ),
                ("SHA-256 of that file", t.source_sha256 or DASH),
                ("Optical channel", str(t.channel)),
                (
                    "Head turns",
                    "counter-clockwise seen from +Z"
                    if t.rotation_sign == 1
                    else "clockwise seen from +Z",
                ),
                ("Parametrization", t.parametrization),
            )
        )
    )
    rows = []
    for p in t.parameters:
        if p.unit == "rad":
            rows.append((p.name, f.angle_value(p.value), num(p.std / ARCSEC, 2), f.angle_symbol))
        elif p.unit == "mm":
            rows.append((p.name, num(p.value, 4), num(p.std, 4), "mm"))
        else:
            rows.append((p.name, num(p.value, 9), num(p.std, 9), DASH))
    blocks.append(
        Table(
            ("Parameter", "Value", "σ (angles in ″)", "Unit"),
            tuple(rows),
            "lrrl",
            caption="σ: the uncertainty that came with the parameters (— where none did).",
        )
    )
    if t.notes:
        blocks.append(Para(clean(t.notes), "small"))
    return blocks


def _array_blocks(a) -> list:
    """A receiver array: where its geometry came from, its calibration σ, the receivers."""
    blocks: list = []
    blocks.append(Heading(f"Receiver array {name(a.serial or a.id)}", 3))
    blocks.append(
        Fields(
            (
                ("Record", a.id),
                (
                    "Geometry from",
                    a.source + (f": {clean(a.source_file, 200)}" if a.source_file else ""),
                ),
                (
                    "Calibration σ of each receiver",
                    f"{num(a.position_sigma, 3)} mm per coordinate",
                ),
                ("Receivers", str(len(a.receivers))),
            )
        )
    )
    blocks.append(
        Table(
            ("Receiver", "ID", "x (mm)", "y (mm)", "z (mm)"),
            tuple(
                (name(r.name), str(r.receiver_id), *(num(v, 3) for v in r.position))
                for r in a.receivers
            ),
            "lrrrr",
            caption="Positions in the array frame (probe tip at the origin once calibrated).",
        )
    )
    return blocks


def _probe_blocks(p) -> list:
    """A probe calibration: tip and nest ± σ, residuals per posture, the verdict."""
    blocks: list = []
    if p is None:
        blocks.append(Para("No probe calibration is stored for this array.", "fail"))
        return blocks
    blocks.append(Heading("Probe calibration", 3))
    blocks.append(
        Fields(
            (
                ("Tip in the array frame (mm)", _vector(p.offset, p.offset_std)),
                ("Nest in the transmitter frame (mm)", _vector(p.pivot, p.pivot_std)),
                ("RMS of the posture residuals", f"{num(p.rms_mm, 3)} mm"),
            )
        )
    )
    blocks.append(
        Table(
            ("Posture", "rX (mm)", "rY (mm)", "rZ (mm)", "|r| (mm)", ""),
            tuple(
                (
                    name(label),
                    *(num(v, 3, True) for v in p.residuals[k]),
                    num(p.residual_norms[k], 3),
                    "disagrees" if label == p.suspect else "",
                )
                for k, label in enumerate(p.posture_labels)
            ),
            "lrrrrl",
            tuple("fail" if label == p.suspect else "" for label in p.posture_labels),
            caption="Residuals R_i p + T_i − q per posture, transmitter frame.",
        )
    )
    blocks.append(Para(p.verdict, "good" if p.consistent else "fail"))
    return blocks


def _vector(values, sigmas) -> str:
    return ", ".join(f"{num(v, 3)} ± {num(s, 3)}" for v, s in zip(values, sigmas, strict=True))


def _points(report: Report, f: Formats) -> Section:
    blocks: list = []
    for p in report.points:
        blocks.append(Heading(f"Point {name(p.name)}", 3))
        # One paragraph per point (a table per point would cost more time than it helps).
        parts = [p.id]
        if p.description:
            parts.append(clean(p.description, 300))
        if p.position is None:
            parts.append("no estimate")
        else:
            parts.append(f"X, Y, Z (mm, transmitter frame) = {_vector(p.position, p.std)}")
        used = [q for q in p.postures if q.used]
        parts.append(
            f"{len(used)} of {len(p.postures)} postures used: "
            + ", ".join(
                f"{name(q.label)} ({q.events} events, {q.receivers_used} receivers)" for q in used
            )
        )
        blocks.append(Para(" · ".join(parts), "small"))
        remarks = [f"{name(q.label)}: {clean(q.reason, 300)}" for q in p.postures if q.reason]
        if remarks:
            blocks.append(Para("Not used or noted — " + "; ".join(remarks) + ".", "fail"))
        t = p.table
        if t is not None:
            rows = []
            marks = []
            for r in (*t.rows, t.average, t.combined):
                rows.append(
                    (
                        name(r.label),
                        num(r.x, 1),
                        num(r.y, 1),
                        num(r.z, 1),
                        num(r.dx, 1, True) if r is not t.average else num(r.dx, 1),
                        num(r.dy, 1, True) if r is not t.average else num(r.dy, 1),
                        num(r.dz, 1, True) if r is not t.average else num(r.dz, 1),
                        num(r.dl, 1),
                        num(r.sx, 2),
                        num(r.sy, 2),
                        num(r.sz, 2),
                    )
                )
                marks.append(
                    "fail" if r.flagged else ("bold" if r in (t.average, t.combined) else "")
                )
            blocks.append(
                Table(
                    ("Posture", "X", "Y", "Z", "ΔX", "ΔY", "ΔZ", "ΔL", "σX", "σY", "σZ"),
                    tuple(rows),
                    "lrrrrrrrrrr",
                    tuple(marks),
                    (1.4, 1.2, 1.2, 1.2, 0.8, 0.8, 0.8, 0.8, 0.7, 0.7, 0.7),
                )
            )
            blocks.append(Para(t.consistency, "good" if p.consistent else "fail"))
    if not blocks:
        blocks.append(Para("The project holds no measured points.", "fail"))
    else:
        blocks.insert(
            0,
            Para(
                "Per point: its transmitter-frame coordinates ± σ, the postures used, and the "
                "self-verification table in the style of 000 Table 4 (mm, transmitter frame): "
                "each posture's X, Y, Z, its deviations ΔX, ΔY, ΔZ, ΔL from the reference (the "
                "true point when known, else the combined estimate) and its σ; Average: mean "
                "coordinates and mean absolute deviations; Combined: covariance-weighted.",
                "small",
            ),
        )
    return Section("points", "Measured points", tuple(blocks))


def _docking(report: Report, f: Formats) -> Section:
    d = report.docking
    if d is None:
        return Section(
            "docking",
            "Docking",
            (Para("The project holds no docking: there is no site frame.", "fail"),),
        )
    blocks: list = [_docking_fields(d)]
    blocks += _transform_blocks(d, f)
    blocks += _residual_blocks(d)
    blocks += _check_blocks(report, d)
    blocks += _statistics_blocks(d)
    return Section("docking", "Docking", tuple(blocks))


def _docking_fields(d) -> Fields:
    """What was docked to what, and how."""
    return Fields(
        (
            ("Docking", f"{d.id}" + (f" ({clean(d.label, 60)})" if d.label else "")),
            ("Accepted", _yes(d.accepted)),
            ("Solved (UTC)", d.solved_utc or DASH),
            (
                "Control points",
                (clean(d.control_points_file, 200) or DASH)
                + (f", SHA-256 {d.control_points_sha256}" if d.control_points_sha256 else ""),
            ),
            ("Control points σ", d.control_points_sigma),
            ("Scale", d.scale_setting),
            ("Estimate", "robust (IGG reweighting)" if d.robust else "least squares"),
            ("Model", "X_site = t + (1 + dS) · R · X_tx, site axes E, N, Z"),
        )
    )


def _transform_blocks(d, f: Formats) -> list:
    """The seven parameters in both rotation conventions, their correlation, PROJ."""
    blocks: list = []
    pv, cf = d.parameters["position_vector"], d.parameters["coordinate_frame"]
    rows = []
    for k, label in enumerate(pv.names):
        if k < 3:
            unit = f.length
            values = [length_from_mm(p.values[k], f.length) for p in (pv, cf)]
            text = [num(v, f.length_decimals + 1) for v in values]
            sig = [num(p.std[k], 2) + " mm" for p in (pv, cf)]
        elif k < 6:
            unit = f.angle_symbol
            text = [f.angle_value(p.values[k]) for p in (pv, cf)]
            sig = [num(p.std[k] / ARCSEC, 2) + " ″" for p in (pv, cf)]
        else:
            unit = "ppm"
            text = [num(p.values[k], 2) for p in (pv, cf)]
            sig = [num(p.std[k], 2) + " ppm" for p in (pv, cf)]
        rows.append((label, text[0], sig[0], text[1], sig[1], unit))
    blocks.append(
        Table(
            ("", "Position vector (EPSG 9606)", "σ", "Coordinate frame (EPSG 9607)", "σ", "Unit"),
            tuple(rows),
            "lrrrrl",
            widths=(0.6, 1.8, 1.1, 1.8, 1.1, 0.6),
            caption=(
                "R = Rx(rX)·Ry(rY)·Rz(rZ) for position vector; coordinate frame has the same "
                "angles with opposite signs. σ after scaling by σ̂0²."
            ),
        )
    )
    c = d.scale_rotation_correlation
    blocks.append(
        Para(
            "Correlation of the scale with the rotations (position vector): "
            + ", ".join(
                f"ρ(dS, {a}) = {num(v, 3, True)}"
                for a, v in zip(("rX", "rY", "rZ"), c, strict=True)
            )
            + ".",
            "small",
        )
    )
    blocks.append(Heading("PROJ pipeline", 3))
    blocks.append(Para(d.proj, "code"))
    return blocks


def _residual_blocks(d) -> list:
    """The docking points' residuals, w-tests, MDBs and weights."""
    blocks: list = []
    blocks.append(Heading("Docking residuals", 3))
    residual_rows, marks = [], []
    for r in d.points:
        remark = (
            "rejected (weight 0)"
            if r.rejected
            else ("fails the w-test" if r.flagged and r.use == "docking" else "")
        )
        if r.use == "off":
            remark = "left out"
        residual_rows.append(
            (
                name(r.id),
                r.use,
                *(num(v, 1, True) for v in r.residual),
                num(r.length, 1),
                num(r.w_max, 2),
                num(r.mdb_max, 1),
                num(r.redundancy, 2),
                num(r.weight, 2),
                remark,
            )
        )
        marks.append(
            "fail"
            if (r.rejected or (r.flagged and r.use == "docking"))
            else ("muted" if r.use == "off" else "")
        )
    blocks.append(
        Table(
            ("Point", "Use", "dE", "dN", "dZ", "|d|", "|w| max", "MDB", "r", "Weight", "Remark"),
            tuple(residual_rows),
            "llrrrrrrrrl",
            tuple(marks),
            (1.3, 0.9, 0.7, 0.7, 0.7, 0.7, 0.8, 0.7, 0.6, 0.7, 1.6),
            caption=(
                "Residuals site − transformed in mm. |w|: Baarda's w (critical "
                f"{d.critical_value:.2f} at α = {d.alpha:g}); MDB: largest minimal detectable bias "
                "(mm); r: the point's share of the redundancy."
            ),
        )
    )
    return blocks


def _check_blocks(report: Report, d) -> list:
    """The check points in 000 Table 6's layout, with their tolerance and verdict."""
    blocks: list = []
    blocks.append(Heading("Check points (000 Table 6)", 3))
    if d.checks:
        check_rows = [
            (
                name(c.id),
                *(num(v, 1, True) for v in c.difference),
                num(c.length, 1),
                num(c.tolerance, 1),
                c.verdict,
            )
            for c in d.checks
        ]
        marks = ["fail" if c.verdict == "FAIL" else "" for c in d.checks]
        for label, values in (("Mean", d.check_mean), ("RMS", d.check_rms), ("Max", d.check_max)):
            check_rows.append(
                (label, *(num(v, 1, label != "RMS") for v in values[:3]), num(values[3], 1), "", "")
            )
            marks.append("bold")
        blocks.append(
            Table(
                ("Point", "DX (E)", "DY (N)", "DZ", "ΔL", "Tolerance", "Verdict"),
                tuple(check_rows),
                "lrrrrrl",
                tuple(marks),
                caption=(
                    "DX, DY, DZ = total station − transformed (mm), as in 000 Table 6; "
                    f"tolerance: {report.verdict.check_rule}. Max keeps the sign of the "
                    "largest magnitude."
                ),
            )
        )
    else:
        blocks.append(Para("No check points: nothing tests the transform independently.", "fail"))
    return blocks


def _statistics_blocks(d) -> list:
    """σ̂0², the global test, suspects, rejections, leave-one-out and the solver's notes."""
    blocks: list = []
    blocks.append(Heading("Statistics", 3))
    global_text = (
        DASH
        if d.redundancy == 0
        else ("passed" if d.global_test_p >= d.alpha else "FAILED")
        + f" (p = {d.global_test_p:.2g}, α = {d.alpha:g})"
    )
    blocks.append(
        Fields(
            (
                ("σ̂0² (variance factor)", num(d.variance_factor, 3)),
                ("Redundancy", str(d.redundancy)),
                ("χ²", num(d.chi2, 2)),
                ("Global test", global_text),
                ("w-test suspect", name(d.suspect) if d.suspect else "none"),
                ("Rejected points", ", ".join(name(i) for i in d.rejected) or "none"),
                (
                    "Most influential point",
                    name(d.most_influential) if d.most_influential else DASH,
                ),
            )
        )
    )
    if d.leave_one_out:
        blocks.append(
            Table(
                ("Left out", "Largest shift (mm)", "Its prediction |d| (mm)", "ΔdS (ppm)"),
                tuple(
                    (
                        name(r.id),
                        num(r.max_shift, 2),
                        num(r.prediction_length, 1),
                        num(r.scale_ppm, 2, True),
                    )
                    for r in d.leave_one_out
                ),
                "lrrr",
                caption=(
                    "Leave-one-out: how far the docking's points move when each docking point is "
                    "left out, and that point's cross-validation residual."
                ),
            )
        )
    if d.notes:
        blocks.append(Heading("Solver notes", 3))
        for note in d.notes:
            blocks.append(Para(clean(note, 600), "small"))
    return blocks


def _figures(report: Report) -> Section:
    figures = report_figures(report)
    if not figures:
        return Section("figures", "Figures", (Para("No docking: nothing to draw.", "small"),))
    return Section("figures", "Figures", tuple(FigureBlock(fig) for fig in figures))


def _site(report: Report, f: Formats) -> Section:
    if not report.site_points:
        return Section(
            "site",
            "Final site coordinates",
            (
                Para(
                    "No site coordinates: the project has no docking or no measured points.", "fail"
                ),
            ),
        )
    unit = f.length
    rows = tuple(
        (
            name(p.name),
            f.coordinate(p.site[1]),
            f.coordinate(p.site[0]),
            f.coordinate(p.site[2]),
            num(p.site_std[1], 2),
            num(p.site_std[0], 2),
            num(p.site_std[2], 2),
            num(p.radius95, 2),
            str(p.postures),
        )
        for p in report.site_points
    )
    caption = (
        f"N, E, Z in {unit}; σ in mm (1σ), the point's own uncertainty and the transform's; "
        f"95 %: the radius of the sphere that holds the true point with {report.probability:.0%}."
    )
    if not report.accepted:
        caption += " NOT CERTIFIED: the docking was not accepted."
    return Section(
        "site",
        "Final site coordinates",
        (
            Table(
                (
                    "Point",
                    f"N ({unit})",
                    f"E ({unit})",
                    f"Z ({unit})",
                    "σN",
                    "σE",
                    "σZ",
                    "95 %",
                    "Postures",
                ),
                rows,
                "lrrrrrrrr",
                widths=(1.6, 1.4, 1.4, 1.2, 0.6, 0.6, 0.6, 0.7, 0.8),
                caption=caption,
            ),
        ),
    )


def _warnings(report: Report) -> Section:
    if not report.warnings:
        return Section("warnings", "Warnings", (Para("No warnings.", "good"),))
    rows = tuple(
        (w.severity.upper(), w.kind, _subject(w), clean(w.message, 600)) for w in report.warnings
    )
    marks = tuple("fail" if w.severity == "fail" else "" for w in report.warnings)
    return Section(
        "warnings",
        "Warnings",
        (
            Table(
                ("Severity", "Kind", "About", "What it means"),
                rows,
                "llll",
                marks,
                (0.8, 1.3, 1.2, 4.0),
            ),
        ),
    )
