"""Control points: named 3-D points with their source, import report, matching and export.

A :class:`ControlPointSet` holds point IDs and coordinates in mm — in the ``site`` frame
(x = East, y = North, z = height) for total-station files, or in the ``tx`` frame for points
the transmitter measured — with optional covariances. Files are read by
:func:`read_control_points` (delimited text, see :mod:`core.formats.delimited`; Leica GSI-8
and GSI-16, see :mod:`core.formats.gsi`). Nothing is silently dropped: each line that
was not imported is listed in the :class:`ImportReport` with its line number and reason,
and a file that is mostly fine still imports its good lines.
"""

from __future__ import annotations

import os
import pathlib
from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from core.errors import InputError
from core.formats import delimited as text_format
from core.formats import gsi
from core.formats.report import ImportIssue, ImportReport
from core.formats.text import TextLines, decode, read_text_file, split_lines

__all__ = [
    "ControlPointSet",
    "ImportIssue",
    "ImportReport",
    "PointMatch",
    "decode",
    "match",
    "normalized_id",
    "parse_control_points",
    "read_control_points",
    "write_csv",
    "write_gsi",
]

# Two records of one ID closer than this are the same point written twice.
_SAME_POINT_MM = 0.5
# Site coordinates beyond this (20 000 km) are millimetres read as metres.
_IMPLAUSIBLE_MM = 2e10
_MAX_FILE_BYTES = 50 * 1024 * 1024


@dataclass(frozen=True, eq=False)
class ControlPointSet:
    """Named points (N, 3) in mm with optional (N, 3, 3) covariances in mm².

    Attributes:
        ids: unique point IDs; coordinates: (N, 3) mm; codes: free text per point;
        lines: source line per point (0 when not from a file); frame: "site" or "tx";
        covariance: (N, 3, 3) or None; report: the import report, if read from a file.
    """

    ids: tuple[str, ...]
    coordinates: np.ndarray
    codes: tuple[str, ...] = ()
    lines: tuple[int, ...] = ()
    frame: str = "site"
    covariance: np.ndarray | None = field(default=None, repr=False)
    report: ImportReport | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        ids = tuple(str(i).strip() for i in self.ids)
        xyz = np.array(self.coordinates, dtype=float).reshape(-1, 3)
        n = len(ids)
        if len(xyz) != n:
            raise InputError(f"{n} point IDs were given for {len(xyz)} coordinate rows.")
        if not np.all(np.isfinite(xyz)):
            raise InputError("Control-point coordinates contain NaN or infinity.")
        # Counted in one pass: ``ids.count`` per ID made an import of 10⁵ points take hours.
        duplicates = sorted(i for i, n in Counter(ids).items() if n > 1)
        if duplicates:
            raise InputError(f"Duplicate point IDs: {', '.join(duplicates)}.")
        if any(not i for i in ids):
            raise InputError("A control point has an empty ID.")
        codes = tuple(self.codes) if self.codes else ("",) * n
        lines = tuple(int(v) for v in self.lines) if self.lines else (0,) * n
        if len(codes) != n or len(lines) != n:
            raise InputError("Codes and line numbers must have one entry per point.")
        cov = None
        if self.covariance is not None:
            cov = np.array(self.covariance, dtype=float)
            if cov.shape != (n, 3, 3) or not np.all(np.isfinite(cov)):
                raise InputError(f"Point covariances must be a finite ({n}, 3, 3) array.")
            cov.flags.writeable = False
        xyz.flags.writeable = False
        object.__setattr__(self, "ids", ids)
        object.__setattr__(self, "coordinates", xyz)
        object.__setattr__(self, "codes", codes)
        object.__setattr__(self, "lines", lines)
        object.__setattr__(self, "covariance", cov)
        # Row of each ID, for lookups in constant time (matching sets of 10⁵ points).
        object.__setattr__(self, "_rows", {i: k for k, i in enumerate(ids)})

    def __len__(self) -> int:
        return len(self.ids)

    def __contains__(self, point_id) -> bool:
        return str(point_id) in self._rows

    def index(self, point_id) -> int:
        try:
            return self._rows[str(point_id)]
        except KeyError:
            raise InputError(f"No control point named {point_id!r}.") from None

    def point(self, point_id) -> np.ndarray:
        return self.coordinates[self.index(point_id)]

    def subset(self, point_ids) -> ControlPointSet:
        rows = [self.index(i) for i in point_ids]
        return ControlPointSet(
            tuple(self.ids[k] for k in rows),
            self.coordinates[rows],
            tuple(self.codes[k] for k in rows),
            tuple(self.lines[k] for k in rows),
            self.frame,
            None if self.covariance is None else self.covariance[rows],
        )

    def transformed(self, transform, frame: str = "site") -> ControlPointSet:
        """The points mapped by a transform (e.g. a docking's ``site_from_tx``), with the
        covariance of the points and of the transform propagated."""
        xyz, cov = transform.apply_with_covariance(self.coordinates, self.covariance)
        has_cov = self.covariance is not None or transform.covariance is not None
        return ControlPointSet(
            self.ids, xyz, self.codes, self.lines, frame, cov if has_cov else None
        )


@dataclass(frozen=True, eq=False)
class PointMatch:
    """Points common to two sets, in the order of the first.

    ``renamed`` lists (first ID, second ID) pairs matched only after normalizing the IDs
    (blanks, case, leading zeros: GSI writes "12" as "0000000000000012").
    """

    ids: tuple[str, ...]
    first: np.ndarray
    second: np.ndarray
    first_index: np.ndarray
    second_index: np.ndarray
    only_in_first: tuple[str, ...]
    only_in_second: tuple[str, ...]
    renamed: tuple[tuple[str, str], ...] = ()


def normalized_id(point_id: str) -> str:
    return str(point_id).strip().upper().lstrip("0") or "0"


def match(first: ControlPointSet, second: ControlPointSet) -> PointMatch:
    """Pair the points of two sets by ID: exact IDs first, then normalized ones where that
    pairing is unambiguous."""
    pairs = {i: second.index(i) for i in first.ids if i in second}
    left = [i for i in first.ids if i not in pairs]
    used = set(pairs.values())
    free = {}
    for k, i in enumerate(second.ids):
        if k not in used:
            free.setdefault(normalized_id(i), []).append(k)
    renamed = []
    wanted: dict[str, list[str]] = {}
    for i in left:
        wanted.setdefault(normalized_id(i), []).append(i)
    for key, names in wanted.items():
        if len(names) == 1 and len(free.get(key, [])) == 1:
            pairs[names[0]] = free[key][0]
            renamed.append((names[0], second.ids[free[key][0]]))
    ids = tuple(i for i in first.ids if i in pairs)
    a = np.array([first.index(i) for i in ids], dtype=int)
    b = np.array([pairs[i] for i in ids], dtype=int)
    matched_second = set(b.tolist())
    return PointMatch(
        ids=ids,
        first=first.coordinates[a] if len(a) else np.zeros((0, 3)),
        second=second.coordinates[b] if len(b) else np.zeros((0, 3)),
        first_index=a,
        second_index=b,
        only_in_first=tuple(i for i in first.ids if i not in pairs),
        only_in_second=tuple(i for k, i in enumerate(second.ids) if k not in matched_second),
        renamed=tuple(renamed),
    )


# ---------------------------------------------------------------------------- reading
def read_control_points(
    path: str | os.PathLike,
    *,
    format: Literal["auto", "csv", "gsi"] = "auto",
    order: str | None = None,
    delimiter: str | None = None,
    decimal: str | None = None,
    unit: str | None = None,
) -> ControlPointSet:
    """Read a control-point file; see :func:`parse_control_points` for the options. A pipe,
    a device or a file over 50 MB is refused before it is read."""
    p = pathlib.Path(path)
    data = read_text_file(p, max_bytes=_MAX_FILE_BYTES, what="control points")
    return parse_control_points(
        data,
        source=p.name,
        format=format,
        order=order,
        delimiter=delimiter,
        decimal=decimal,
        unit=unit,
    )


@dataclass
class _Parsed:
    """What one reader (GSI or delimited text) made of the content lines."""

    records: list  # (line, id, (E, N, H) mm, code)
    format_name: str
    layout: text_format.Layout | None = None
    units_seen: frozenset = frozenset()
    header_lines: int = 0


def parse_control_points(
    content: bytes | str,
    *,
    source: str = "",
    format: Literal["auto", "csv", "gsi"] = "auto",
    order: str | None = None,
    delimiter: str | None = None,
    decimal: str | None = None,
    unit: str | None = None,
) -> ControlPointSet:
    """Control points from file content (bytes or text).

    Args:
        format: "csv" (any delimited text), "gsi" (Leica GSI-8/16) or "auto".
        order: column order of delimited text, "PNEZ", "PENZ", "PXYZ" (+ "D" for a code
            column); default from the header line, else P, N, E, Z (and the report says so).
        delimiter, decimal: default detected from the content.
        unit: "m", "mm", "cm", "ft" or "usft" for delimited text; default from the header
            ("E [m]") or a comment ("# units: mm"), else metres. GSI words carry their own.

    Raises InputError when not a single point could be imported (listing why), or for a
    line far too long to be data; otherwise every skipped line is in ``result.report``.
    """
    text = decode(content) if isinstance(content, bytes) else str(content)
    lines = split_lines(text, source=source)
    issues = [
        ImportIssue(number, "unreadable characters (binary data?)", _clip(line))
        for number, line in lines.unreadable
    ]
    format = _choose_format(lines, format)
    if format == "gsi":
        parsed = _read_gsi(lines, issues)
    else:
        parsed = _read_text(text, lines, issues, delimiter, decimal, order, unit)
    points, duplicate_issues = _resolve_duplicates(parsed.records)
    issues.extend(duplicate_issues)
    issues.extend(_implausible(points))
    issues.sort(key=lambda i: i.line)
    report = _report(source, lines, parsed, len(points), issues)
    if not points:
        listed = "; ".join(str(i) for i in issues[:5]) or "the file is empty"
        raise InputError(
            f"No control point could be read from {source or 'the text'}: {listed}.",
            "Check the file format, column order, delimiter and unit, or choose them explicitly.",
        )
    return ControlPointSet(
        ids=tuple(p[1] for p in points),
        coordinates=np.array([p[2] for p in points]),
        codes=tuple(p[3] for p in points),
        lines=tuple(p[0] for p in points),
        frame="site",
        report=report,
    )


def _choose_format(lines: TextLines, format: str) -> str:
    if format == "auto":
        gsi_lines = sum(gsi.looks_like_gsi(t) for _, t in lines.content)
        return "gsi" if lines.content and gsi_lines * 2 > len(lines.content) else "csv"
    if format not in ("csv", "gsi"):
        raise InputError(f"Unknown control-point format {format!r}.", "Use 'csv', 'gsi' or 'auto'.")
    return format


def _read_gsi(lines: TextLines, issues: list[ImportIssue]) -> _Parsed:
    """The points of GSI blocks; other lines are issues."""
    records, lengths, units_seen = [], set(), set()
    for number, line in lines.content:
        if not gsi.looks_like_gsi(line):
            issues.append(ImportIssue(number, "not a GSI block", _clip(line)))
            continue
        try:
            record = gsi.parse_block(line)
        except gsi.GsiLineError as error:
            severity = "note" if error.skip_note else "error"
            issues.append(ImportIssue(number, error.reason, _clip(line), severity))
            continue
        lengths.add(record.word_length)
        units_seen |= record.units
        feet = {"1", "7"} & record.units
        if feet and record.units - {"1", "7"}:
            issues.append(
                ImportIssue(number, "mixes feet and metres in one block", _clip(line), "warning")
            )
        records.append((number, record.point_id, record.easting_northing_height, record.code))
    format_name = "GSI-" + "/".join(str(n) for n in sorted(lengths)) if lengths else "GSI"
    return _Parsed(records, format_name, units_seen=frozenset(units_seen))


def _read_text(text, lines: TextLines, issues, delimiter, decimal, order, unit) -> _Parsed:
    """The points of delimited text. Text lines before the first data line are headers
    (reported as notes); a line with numbers in it is bad data wherever it is."""
    numbered = list(enumerate(text.splitlines(), start=1))
    layout = text_format.detect_layout(
        numbered, delimiter=delimiter, decimal=decimal, order=order, unit=unit
    )
    records, headers, started = [], 0, False
    columns = ", ".join(layout.order.removesuffix("D"))
    for number, line in lines.content:
        try:
            record = text_format.parse_line(number, line, layout)
        except ValueError as error:
            if not started and not _has_numbers(line, layout):
                headers += 1
                issues.append(ImportIssue(number, "header line (not data)", _clip(line), "note"))
            else:
                issues.append(ImportIssue(number, str(error), _clip(line)))
            continue
        started = True
        v = record.values_mm
        enh = (v.get("E", v.get("X")), v.get("N", v.get("Y")), v["Z"])
        if record.unit_warning:
            issues.append(ImportIssue(number, record.unit_warning, _clip(line), "warning"))
        if record.surplus_fields:
            issues.append(
                ImportIssue(
                    number,
                    f"{record.surplus_fields} more field(s) than {columns} and a code: "
                    f"read together as the code {record.code!r}",
                    _clip(line),
                    "warning",
                )
            )
        records.append((number, record.point_id, enh, record.code))
    format_name = f"text, {text_format.DELIMITERS[layout.delimiter]}-separated"
    return _Parsed(records, format_name, layout=layout, header_lines=headers)


def _implausible(points) -> list[ImportIssue]:
    if not points:
        return []
    far = np.abs(np.array([p[2] for p in points], dtype=float)).max(axis=1) > _IMPLAUSIBLE_MM
    return [
        ImportIssue(
            number,
            f"point {pid} lies more than 20 000 km away: millimetres read as metres?",
            "",
            "warning",
        )
        for (number, pid, _, _), is_far in zip(points, far, strict=True)
        if is_far
    ]


def _report(source: str, lines: TextLines, parsed: _Parsed, imported: int, issues) -> ImportReport:
    layout = parsed.layout
    if layout is None:
        unit = ", ".join(gsi.UNIT_NAMES[u] for u in sorted(parsed.units_seen)) or None
    else:
        unit = layout.unit
    return ImportReport(
        source=source,
        format=parsed.format_name,
        lines=lines.count,
        imported=imported,
        issues=tuple(issues),
        delimiter=None if layout is None else layout.delimiter,
        decimal=None if layout is None else layout.decimal,
        order=None if layout is None else layout.order,
        unit=unit,
        assumed=() if layout is None else layout.assumed,
        header_lines=parsed.header_lines,
        comment_lines=len(lines.comments),
        blank_lines=lines.blank,
    )


def _has_numbers(line: str, layout) -> bool:
    """Whether a line has any number where coordinates belong (then it is bad data, not a
    header)."""
    try:
        fields = text_format.split_fields(line, layout.delimiter)
    except ValueError:
        return False
    for f in fields[1:4]:
        try:
            text_format.parse_number(f, layout.decimal)
            return True
        except ValueError:
            pass
    return False


def _clip(line: str, width: int = 120) -> str:
    line = line.rstrip()
    return line if len(line) <= width else line[: width - 1] + "…"


def _resolve_duplicates(records):
    """Keep the first record of each ID; report every later one (identical or not)."""
    first: dict[str, tuple] = {}
    kept, issues = [], []
    for record in records:
        number, pid, enh, _ = record
        if pid not in first:
            first[pid] = record
            kept.append(record)
            continue
        earlier = first[pid]
        gap = float(np.linalg.norm(np.subtract(enh, earlier[2])))
        if gap <= _SAME_POINT_MM:
            issues.append(
                ImportIssue(
                    number,
                    f"point {pid} repeats line {earlier[0]} with the same coordinates; "
                    "imported once",
                    "",
                    "warning",
                )
            )
        else:
            issues.append(
                ImportIssue(
                    number,
                    f"duplicate point ID {pid} (first on line {earlier[0]}), "
                    f"{gap:.1f} mm away from it: not imported, the first is kept",
                    "",
                )
            )
    return kept, issues


# ---------------------------------------------------------------------------- writing
def write_csv(
    points: ControlPointSet,
    path: str | os.PathLike | None = None,
    *,
    order: str = "PNEZ",
    unit: str = "m",
    decimals: int | None = None,
    delimiter: str = ",",
    header: bool = True,
) -> str:
    """Points as delimited text (default P, N, E, Z in metres to 0.1 mm); also written to
    ``path`` when given. Returns the text. IDs and codes are quoted, so that every ID reads
    back exactly (one that begins with ``#`` is no comment, one with a comma no two fields).
    """
    if decimals is None:
        decimals = {"mm": 1, "cm": 2, "m": 4, "ft": 4, "usft": 4}.get(unit, 4)
    rows = text_format.format_rows(
        points.ids,
        points.coordinates,
        points.codes,
        order=order,
        unit=unit,
        decimals=decimals,
        delimiter=delimiter,
        header=header,
    )
    lines = text_format.format_lines(rows, delimiter, header=header)
    text = "".join(line + "\r\n" for line in lines)
    if path is not None:
        _write(path, text)
    return text


def write_gsi(
    points: ControlPointSet,
    path: str | os.PathLike | None = None,
    *,
    word_length: int = 16,
    resolution_mm: float = 1.0,
) -> str:
    """Points as Leica GSI blocks (WI 11, 81 E, 82 N, 83 H, 71 code) for stake-out; GSI-16
    by default, at 1 mm (unit code 0; 0.1 and 0.01 mm give codes 6 and 8). Codes with blanks
    or longer than a word are not written (GSI cannot hold them)."""
    rows = zip(points.ids, points.coordinates, points.codes, strict=True)
    blocks = [
        gsi.format_block(
            k, pid, enh, code=code, word_length=word_length, resolution_mm=resolution_mm
        )
        for k, (pid, enh, code) in enumerate(rows, 1)
    ]
    text = "".join(b + "\r\n" for b in blocks)
    if path is not None:
        _write(path, text)
    return text


def _write(path, text: str) -> None:
    try:
        pathlib.Path(path).write_text(text, encoding="utf-8", newline="")
    except OSError as error:
        raise InputError(
            f"Cannot write {path}: {error.strerror or error}.",
            "Choose another folder or file name.",
        ) from None
