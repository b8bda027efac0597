"""Delimited control-point text (CSV, TXT): column order, delimiter, decimal mark, units.

Field files differ: ``P,N,E,Z`` or ``P,E,N,Z`` or ``P,X,Y,Z`` (an optional trailing code
column, ``D``), commas, semicolons, tabs or blanks between fields, decimal points or commas,
thousands separators (``106,367.8``, ``106'367.8``), metres or millimetres, header and comment
lines. What is not stated is detected where that is safe, and the import report says what
was assumed. Every line that cannot be read comes back with its line number and the reason.

Site axes: x = East, y = North, z = height (right-handed). ``P,X,Y,Z`` files are taken as
(x, y, z) as they stand. Files, lines, fields and sniffing are :mod:`core.formats.text`'s,
shared with every other delimited import.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from core.errors import InputError
from core.formats.text import (
    COMMENT_PREFIXES,
    DELIMITERS,
    format_line,
    is_comment,
    parse_number,
    sniff_decimal,
    sniff_delimiter,
    split_fields,
    split_unit_suffix,
    stated_unit,
)

__all__ = [
    "COMMENT_PREFIXES",
    "DELIMITERS",
    "UNITS_MM",
    "Layout",
    "TextRecord",
    "detect_layout",
    "format_lines",
    "format_rows",
    "is_comment",
    "normalize_order",
    "parse_line",
    "parse_number",
    "split_fields",
]

#: Millimetres per unit.
UNITS_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "ft": 304.8, "usft": 1200000.0 / 3937.0}

_HEADER_NAMES = {
    "P": {
        "p",
        "pt",
        "pnt",
        "point",
        "pointid",
        "point_id",
        "pointname",
        "id",
        "name",
        "nr",
        "no",
        "number",
        "punkt",
        "punktnr",
        "station",
        "ptid",
        "pt_id",
    },
    "N": {"n", "north", "northing", "nord", "hochwert", "y_north"},
    "E": {"e", "east", "easting", "ost", "rechtswert", "x_east"},
    "Z": {
        "z",
        "h",
        "height",
        "elev",
        "elevation",
        "hoehe",
        "höhe",
        "alt",
        "altitude",
        "rl",
        "level",
    },
    "X": {"x"},
    "Y": {"y"},
    "D": {"d", "code", "desc", "description", "remark", "comment", "attr", "attribute"},
}
_UNIT_IN_NAME = re.compile(r"^(.*?)[\s_]*[\[(]\s*(mm|cm|m|ft|usft)\s*[\])]$", re.IGNORECASE)
_INTEGER = re.compile(r"^[+-]?\d+$")
_DIGITS = re.compile(r"^\d+$")


def normalize_order(order: str) -> str:
    """Validate a column order such as "PNEZ", "PENZ", "PXYZ", "PENH", "PNEZD"."""
    o = str(order).upper().replace(",", "").replace(" ", "").replace("H", "Z")
    valid = {"PNEZ", "PENZ", "PXYZ", "PYXZ"}
    if o.removesuffix("D") not in valid:
        raise InputError(
            f"Unknown column order {order!r}.",
            "Use one of P,N,E,Z / P,E,N,Z / P,X,Y,Z, optionally followed by D (a code).",
        )
    return o


@dataclass(frozen=True)
class Layout:
    """How a delimited file is laid out; ``assumed`` lists what was not stated in it."""

    delimiter: str
    decimal: str
    order: str
    unit: str
    assumed: tuple[str, ...] = ()


@dataclass(frozen=True)
class TextRecord:
    line: int
    point_id: str
    values_mm: dict  # axis letter → mm
    code: str
    unit_warning: str = ""
    #: Fields beyond the coordinates and one code (joined into the code).
    surplus_fields: int = 0


def _header_columns(fields: list[str]) -> tuple[str | None, str | None]:
    """(order, unit) from a header line, or (None, None) if it is not one we understand."""
    letters, unit = [], None
    for field in fields:
        name = field.strip().strip('"').strip()
        m = _UNIT_IN_NAME.match(name)
        if m:
            name, unit = m.group(1), m.group(2).lower()
        key = name.lower().replace(" ", "").replace(".", "")
        letter = next((k for k, names in _HEADER_NAMES.items() if key in names), None)
        if letter is None:
            return None, None
        letters.append(letter)
    order = "".join(letters)
    try:
        return normalize_order(order), unit
    except InputError:
        return None, None


def detect_layout(lines, *, delimiter=None, decimal=None, order=None, unit=None) -> Layout:
    """Work out the layout from the content lines [(line number, text)], honouring what the
    caller chose. Raises InputError only for contradictory choices."""
    assumed = []
    content = [(n, t) for n, t in lines if t.strip() and not is_comment(t)]
    if delimiter is None:
        delimiter = sniff_delimiter(content[:200], slice(1, 4), min_fields=4, usual_fields=6)
    elif delimiter not in DELIMITERS:
        raise InputError(
            f"Unsupported delimiter {delimiter!r}.", "Use ',', ';', tab, '|' or ' ' (any blanks)."
        )
    header_order = header_unit = None
    for _, text in content[:5]:
        try:
            o, u = _header_columns(split_fields(text, delimiter))
        except ValueError:
            continue
        if o:
            header_order, header_unit = o, u
            break
    comment_unit = stated_unit(lines[:50])
    if order is None:
        order = header_order
        if order is None:
            order = "PNEZ"
            assumed.append("column order not stated: P, N, E, Z assumed")
    order = normalize_order(order)
    if unit is None:
        unit = header_unit or comment_unit
        if unit is None:
            unit = "m"
            assumed.append("unit not stated: metres assumed")
    elif unit not in UNITS_MM:
        raise InputError(f"Unknown unit {unit!r}.", f"Use one of {', '.join(UNITS_MM)}.")
    if decimal is None:
        decimal = sniff_decimal(content[:200], delimiter, slice(1, 4))
    elif decimal not in (".", ","):
        raise InputError(f"Unsupported decimal mark {decimal!r}.", "Use '.' or ','.")
    return Layout(delimiter, decimal, order, unit, tuple(assumed))


_AXIS_NAMES = {"P": "point ID", "N": "North", "E": "East", "Z": "height", "X": "X", "Y": "Y"}


def parse_line(number: int, text: str, layout: Layout) -> TextRecord:
    """One data line; raises ValueError with the reason when it cannot be read.

    Fields after the coordinates are the point's code. More of them than one code in a
    comma-separated line with a decimal point is refused when a coordinate and the field
    after it could be one number written with a decimal comma (``A,1,5,104.0,10.05``: N is
    1 or 1.5): reading on would shift every coordinate without a word.
    """
    fields = split_fields(text, layout.delimiter)
    letters = layout.order
    needed = len(letters.removesuffix("D"))
    if len(fields) < needed:
        listed = ", ".join(letters[:needed])
        raise ValueError(f"{len(fields)} field(s) where {needed} ({listed}) are needed")
    point_id = fields[letters.index("P")]
    if not point_id:
        raise ValueError("no point ID")
    if len(fields) > needed and layout.delimiter == "," and layout.decimal == ".":
        _refuse_split_decimal_comma(fields, needed)
    values, problems, units = {}, [], set()
    for position, letter in enumerate(letters[:needed]):
        if letter == "P":
            continue
        raw, suffix = split_unit_suffix(fields[position])
        try:
            value = parse_number(raw, layout.decimal)
        except ValueError as error:
            problems.append(
                f"{_AXIS_NAMES[letter]} {error}"
                if str(error) != "missing"
                else f"{_AXIS_NAMES[letter]} is missing"
            )
            continue
        unit = suffix or layout.unit
        units.add(unit)
        values[letter] = value * UNITS_MM[unit]
    if problems:
        raise ValueError("; ".join(problems))
    extra = fields[needed:]
    code = layout.delimiter.join(extra).strip() if layout.delimiter != " " else " ".join(extra)
    warning = f"mixed units on one line ({', '.join(sorted(units))})" if len(units) > 1 else ""
    # A blank-separated code may hold blanks; any other delimiter in a code was not quoted.
    surplus = len(extra) - 1 if layout.delimiter != " " and len(extra) > 1 else 0
    return TextRecord(number, point_id, values, code, warning, surplus)


def _refuse_split_decimal_comma(fields: list[str], needed: int) -> None:
    for position in range(1, needed):
        whole, after = fields[position], fields[position + 1]
        if _INTEGER.match(whole) and _DIGITS.match(after):
            raise ValueError(
                f"'{whole},{after}' may be one number with a decimal comma, split in two by "
                "the commas between the fields: the coordinates of this line cannot be told "
                "apart. Quote such numbers, or export with semicolons or tabs"
            )


def format_rows(
    ids,
    easting_northing_height_mm,
    codes,
    *,
    order: str,
    unit: str,
    decimals: int,
    delimiter: str,
    header: bool,
) -> list[list[str]]:
    """Rows (lists of fields) for a delimited file, in ``order`` and ``unit``; write them
    with :func:`format_lines`, which quotes the IDs and codes."""
    order = normalize_order(order)
    if unit not in UNITS_MM:
        raise InputError(f"Unknown unit {unit!r}.", f"Use one of {', '.join(UNITS_MM)}.")
    with_codes = order.endswith("D") or any(codes)
    letters = order.removesuffix("D")
    rows = []
    if header:
        labels = {
            "P": "P",
            "N": f"N [{unit}]",
            "E": f"E [{unit}]",
            "Z": f"Z [{unit}]",
            "X": f"X [{unit}]",
            "Y": f"Y [{unit}]",
        }
        rows.append([labels[c] for c in letters] + (["Code"] if with_codes else []))
    axis = {"E": 0, "X": 0, "N": 1, "Y": 1, "Z": 2}
    factor = 1.0 / UNITS_MM[unit]
    for pid, enh, code in zip(ids, easting_northing_height_mm, codes, strict=True):
        row = [pid if c == "P" else f"{enh[axis[c]] * factor:.{decimals}f}" for c in letters]
        rows.append(row + ([code] if with_codes else []))
    return rows


def format_lines(rows: list[list[str]], delimiter: str, *, header: bool) -> list[str]:
    """The lines of :func:`format_rows`' rows: each point's ID and code quoted (a comment
    mark, a quote or the delimiter in them reads back as it was), numbers bare."""
    lines = []
    for k, row in enumerate(rows):
        if header and k == 0:  # labels are quoted only where they hold the delimiter
            spaced = {i for i, label in enumerate(row) if delimiter in label}
            lines.append(format_line(row, delimiter, quoted=spaced))
        else:
            # Every order starts with P; a fifth field is the code.
            lines.append(format_line(row, delimiter, quoted={0, 4} if len(row) > 4 else {0}))
    return lines
