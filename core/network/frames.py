"""Known distances of a calibration frame or of scale bars: from its geometry or from text.

A frame whose receivers were measured (a laser tracker, a CMM) gives every distance between
them: :func:`distances_from_geometry`. A file of distances — certified scale bars, a frame's
certificate — is read by :func:`read_known_distances`. A line names two receivers and the
distance between them, optionally its standard uncertainty::

    # units: mm
    from, to, distance, sigma
    R1, R2, 400.00, 0.01
    R1; R3; 300,00            (semicolons and decimal commas are read too)

Delimiter (comma, semicolon, tab, bar or blanks) and decimal mark are detected; the unit
comes from the caller, a header (``distance [m]``), or a comment (``# units: m``), else
millimetres are assumed and the report says so — frames and bars are certified in mm.
Known receiver coordinates are control points with X, Y, Z columns: read them with
:func:`core.docking.control_points.read_control_points` (``order="PXYZ"``).

Nothing is dropped silently: every line that is not imported is in the report with its
line number and the reason, in the style of :mod:`core.docking.control_points`.
"""

from __future__ import annotations

import os
import pathlib
import re
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from core.errors import InputError
from core.formats.delimited import UNITS_MM
from core.formats.report import ImportIssue, ImportReport
from core.formats.text import (
    DELIMITERS,
    decode,
    parse_number,
    read_text_file,
    sniff_decimal,
    sniff_delimiter,
    split_fields,
    split_lines,
    stated_unit,
)
from core.network.model import DistanceConstraint

_MAX_FILE_BYTES = 10 * 1024 * 1024
_UNIT_IN_HEADER = re.compile(r"[\[(]\s*(mm|cm|m|ft|usft)\s*[\])]", re.IGNORECASE)
# A data line: from, to, distance and an optional σ.
_DISTANCE_FIELDS = {"numeric": slice(2, 3), "min_fields": 3, "max_fields": 4}


@dataclass(frozen=True, eq=False)
class DistanceImport:
    """Distances read from a file, as constraints on the given receivers (0-based
    indices), with the receivers' names per distance and the import report."""

    distances: tuple[DistanceConstraint, ...]
    pairs: tuple[tuple[str, str], ...]
    report: ImportReport

    def summary(self) -> str:
        """One sentence: what was imported, what was not, what was assumed."""
        r = self.report
        parts = [f"{r.imported} distance(s) imported from {r.source or 'the text'} ({r.format})"]
        if r.errors:
            parts.append(f"{len(r.errors)} line(s) not imported")
        parts.extend(r.assumed)
        return ", ".join(parts) + "."


def distances_from_geometry(points, sigma: float = 0.0) -> tuple[DistanceConstraint, ...]:
    """Every distance between the receivers of a measured frame (M, 3) mm, as constraints.

    ``sigma`` (mm) is the standard uncertainty of each coordinate of the measured points,
    independent: a distance then has σ_d = √2 σ (its direction picks one coordinate
    difference of two points). With ``sigma`` 0 the distances get the default σ of
    :class:`~core.network.model.DistanceConstraint` (a certified frame)."""
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < 2 or not np.all(np.isfinite(P)):
        raise InputError(
            f"A frame's geometry is a finite (M, 3) array of at least two receivers in mm; got "
            f"shape {P.shape}."
        )
    if not (np.isfinite(sigma) and sigma >= 0):
        raise InputError(f"The frame's coordinate σ must be ≥ 0 mm; got {sigma}.")
    out = []
    for i, j in combinations(range(len(P)), 2):
        d = float(np.linalg.norm(P[i] - P[j]))
        if d <= 0:
            raise InputError(f"Receivers {i + 1} and {j + 1} of the frame share one position.")
        out.append(
            DistanceConstraint(i, j, d, np.sqrt(2.0) * sigma)
            if sigma > 0
            else DistanceConstraint(i, j, d)
        )
    return tuple(out)


def _number_fields(line: str, delimiter: str, decimal: str) -> bool:
    try:
        parse_number(split_fields(line, delimiter)[2], decimal)
    except (ValueError, IndexError):
        return False
    return True


def parse_known_distances(
    content: bytes | str,
    receiver_names,
    *,
    source: str = "",
    unit: str | None = None,
    default_sigma: float | None = None,
) -> DistanceImport:
    """Known distances between the named receivers from file content.

    Args:
        receiver_names: the receivers of the network, in problem order; names in the file
            are matched exactly, then ignoring case and leading zeros where unambiguous.
        unit: "mm", "m", "cm", "ft" or "usft"; default from the header or a comment, else mm.
        default_sigma: σ (mm) for lines without one; default
            :class:`~core.network.model.DistanceConstraint`'s.

    Raises :class:`InputError` when not a single distance could be read (saying why);
    otherwise every skipped line is in ``result.report``.
    """
    try:
        text = decode(content) if isinstance(content, bytes) else str(content)
    except InputError as error:
        raise InputError(
            f"{source or 'The file'}: {error.message}",
            "Choose a text file of known distances (CSV or TXT: from, to, distance).",
        ) from None
    names = [str(n) for n in receiver_names]
    lines = split_lines(text, source=source)
    issues = [
        ImportIssue(number, "unreadable characters (binary data?)", line[:120])
        for number, line in lines.unreadable
    ]
    content_lines = list(lines.content)
    stated = stated_unit(lines.comments)
    delimiter = sniff_delimiter(content_lines[:200], **_DISTANCE_FIELDS)
    decimal = sniff_decimal(content_lines[:200], delimiter, slice(2, 4))
    assumed = []
    headers, header_unit = _take_header(content_lines, delimiter, decimal, issues)
    if unit is None:
        unit = header_unit or stated
        if unit is None:
            unit = "mm"
            assumed.append("unit not stated: millimetres assumed")
    if unit not in UNITS_MM:
        raise InputError(f"Unknown unit {unit!r}.", f"Use one of {', '.join(UNITS_MM)}.")
    sigma_default = DistanceConstraint(0, 1, 1.0).sigma if default_sigma is None else default_sigma
    if not (sigma_default > 0):
        raise InputError("The default sigma of a distance must be positive (mm).")

    scale = UNITS_MM[unit]
    distances, pairs = _read_distances(
        content_lines, delimiter, decimal, names, scale, sigma_default, issues
    )
    report = ImportReport(
        source=source,
        format=f"text, {DELIMITERS[delimiter]}-separated",
        lines=lines.count,
        imported=len(distances),
        issues=tuple(sorted(issues, key=lambda issue: issue.line)),
        delimiter=delimiter,
        decimal=decimal,
        order="from, to, distance, sigma",
        unit=unit,
        assumed=tuple(assumed),
        header_lines=headers,
        comment_lines=len(lines.comments),
        blank_lines=lines.blank,
    )
    if not distances:
        listed = "; ".join(str(i) for i in report.issues if i.severity != "note")
        raise InputError(
            f"No known distance could be read from {source or 'the text'}: "
            f"{listed[:400] or 'the file holds no data lines'}.",
            "Each line needs two receiver names and a distance: “R1, R2, 400.00”.",
        )
    return DistanceImport(tuple(distances), tuple(pairs), report)


def _take_header(content_lines: list, delimiter: str, decimal: str, issues: list):
    """Remove a first line without a distance (a header) from ``content_lines``: (1 and
    the unit it names, or None) — or (0, None) when the first line is data."""
    if not content_lines or _number_fields(content_lines[0][1], delimiter, decimal):
        return 0, None
    number, line = content_lines.pop(0)
    found = _UNIT_IN_HEADER.search(line)
    issues.append(ImportIssue(number, "header line (not data)", line[:120], "note"))
    return 1, found.group(1).lower() if found else None


def _read_distances(content_lines, delimiter, decimal, names, scale, sigma_default, issues):
    """The distances of the data lines, in mm; bad lines and repeated pairs go to
    ``issues``."""
    lookup = _name_lookup(names)
    distances, pairs, seen = [], [], {}
    for number, line in content_lines:
        try:
            i, j, distance, sigma = _parse_line(line, delimiter, decimal, lookup, names)
        except ValueError as error:
            issues.append(ImportIssue(number, str(error), line[:120]))
            continue
        key = frozenset((i, j))
        if key in seen:
            issues.append(
                ImportIssue(
                    number,
                    f"{names[i]}–{names[j]} is already given on line {seen[key]}",
                    line[:120],
                )
            )
            continue
        seen[key] = number
        distances.append(
            DistanceConstraint(
                i, j, distance * scale, sigma_default if sigma is None else sigma * scale
            )
        )
        pairs.append((names[i], names[j]))
    return distances, pairs


def read_known_distances(path: str | os.PathLike, receiver_names, **options) -> DistanceImport:
    """Read a file of known distances; see :func:`parse_known_distances`. A pipe, a device
    or a file over 10 MB is refused before it is read."""
    p = pathlib.Path(path)
    data = read_text_file(p, max_bytes=_MAX_FILE_BYTES, what="known distances")
    return parse_known_distances(data, receiver_names, source=p.name, **options)


def _name_lookup(names: list[str]) -> dict[str, int]:
    """Exact names, then names without case and leading zeros where that is unambiguous."""
    lookup = {n: k for k, n in enumerate(names)}
    loose: dict[str, list[int]] = {}
    for k, n in enumerate(names):
        loose.setdefault(_loose(n), []).append(k)
    for key, ks in loose.items():
        if len(ks) == 1 and key not in lookup:
            lookup[key] = ks[0]
    return lookup


def _loose(name: str) -> str:
    return re.sub(r"(?<![0-9])0+(?=[0-9])", "", str(name).strip().upper())


def _resolve(name: str, lookup: dict[str, int], names: list[str]) -> int:
    name = name.strip().strip('"')
    if not name:
        raise ValueError("a receiver name is missing")
    if name in lookup:
        return lookup[name]
    if _loose(name) in lookup:
        return lookup[_loose(name)]
    listed = ", ".join(names[:8]) + (" …" if len(names) > 8 else "")
    raise ValueError(f"no receiver is called {name} (the receivers are {listed})")


def _parse_line(line, delimiter, decimal, lookup, names):
    fields = split_fields(line, delimiter)  # a ValueError is the line's reason
    if len(fields) < 3:
        raise ValueError(f"{len(fields)} field(s) where 3 (from, to, distance) are needed")
    if len(fields) > 4:
        raise ValueError(f"{len(fields)} fields; expected from, to, distance and an optional σ")
    i = _resolve(fields[0], lookup, names)
    j = _resolve(fields[1], lookup, names)
    if i == j:
        raise ValueError(f"a distance from {names[i]} to itself")
    try:
        distance = parse_number(fields[2], decimal)
    except ValueError as error:
        raise ValueError(f"distance {error}") from None
    if distance <= 0:
        raise ValueError(f"the distance {fields[2]} is not positive")
    sigma = None
    if len(fields) == 4 and fields[3].strip():
        try:
            sigma = parse_number(fields[3], decimal)
        except ValueError as error:
            raise ValueError(f"sigma {error}") from None
        if sigma <= 0:
            raise ValueError(f"the sigma {fields[3]} is not positive")
    return i, j, distance, sigma
