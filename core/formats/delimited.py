"""Delimited control-point text (CSV, TXT): column order, delimiter, decimal mark, units.

Field files differ: ``P,N,E,Z`` or ``P,E,N,Z`` or ``P,X,Y,Z`` (an optional trailing code
column, ``D``), commas, semicolons, tabs or blanks between fields, decimal points or commas,
thousands separators (``106,367.8``, ``106'367.8``), metres or millimetres, header and comment
lines. What is not stated is detected where that is safe, and the import report says what
was assumed. Every line that cannot be read comes back with its line number and the reason.

Site axes: x = East, y = North, z = height (right-handed). ``P,X,Y,Z`` files are taken as
(x, y, z) as they stand.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass

from core.errors import InputError

#: Millimetres per unit.
UNITS_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "ft": 304.8, "usft": 1200000.0 / 3937.0}
DELIMITERS = {";": "semicolon", "\t": "tab", ",": "comma", "|": "bar", " ": "blank"}
COMMENT_PREFIXES = ("#", "//", "!", "%")
_MISSING = {"", "-", "*", "na", "n/a", "nan", "null", "none", "?"}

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
_UNIT_STATEMENT = re.compile(r"\bunits?\s*[:=]?\s*(mm|cm|m|ft|usft)\b", re.IGNORECASE)
_DECIMAL_COMMA = re.compile(r"^[+-]?(\d{1,3}(\.\d{3})+|\d+),\d+$")
_DECIMAL_POINT = re.compile(r"^[+-]?(\d{1,3}([,'’]\d{3})+|\d+)\.\d+$")
_THOUSANDS = re.compile(r"^[+-]?\d{1,3}([,'’]\d{3})+(\.\d+)?$")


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


def split_fields(line: str, delimiter: str) -> list[str]:
    if delimiter == " ":
        return line.split()
    return [f.strip() for f in next(csv.reader([line], delimiter=delimiter))]


def is_comment(line: str) -> bool:
    return line.lstrip().startswith(COMMENT_PREFIXES)


def parse_number(text: str, decimal: str) -> float:
    """A coordinate field as a float; raises ValueError with a reason."""
    t = text.strip().replace("\u2212", "-")
    if t.lower() in _MISSING:
        raise ValueError("missing")
    if decimal == "," and "," in t:
        if "." in t:  # 1.234,5: dots are thousands separators
            t = t.replace(".", "")
        t = t.replace(",", ".")
    elif _THOUSANDS.match(t):
        t = re.sub(r"[,'’]", "", t)
    elif decimal == "." and _DECIMAL_COMMA.match(t):
        raise ValueError(f"'{text}' has a decimal comma in a file that uses decimal points")
    try:
        value = float(t)
    except ValueError:
        raise ValueError(f"'{text}' is not a number") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise ValueError(f"'{text}' is not a finite number")
    return value


def _split_unit_suffix(text: str) -> tuple[str, str | None]:
    m = re.fullmatch(r"(.*?\d)\s*(mm|cm|m|ft)", text.strip(), re.IGNORECASE)
    return (m.group(1), m.group(2).lower()) if m else (text, None)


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


def _numeric_score(lines, delimiter: str) -> int:
    score = 0
    for _, text in lines:
        fields = split_fields(text, delimiter)
        if len(fields) < 4:
            continue
        good = 0
        for f in fields[1:4]:
            try:
                parse_number(_split_unit_suffix(f)[0], ",")
                good += 1
            except ValueError:
                pass
        score += 2 if good == 3 and len(fields) <= 6 else int(good == 3)
    return score


def detect_layout(lines, *, delimiter=None, decimal=None, order=None, unit=None) -> Layout:
    """Work out the layout from the content lines [(line number, text)], honouring what the
    caller chose. Raises InputError only for contradictory choices."""
    assumed = []
    content = [(n, t) for n, t in lines if t.strip() and not is_comment(t)]
    if delimiter is None:
        scores = {d: _numeric_score(content[:200], d) for d in DELIMITERS}
        delimiter = max(scores, key=scores.get) if max(scores.values()) > 0 else ","
    elif delimiter not in DELIMITERS:
        raise InputError(
            f"Unsupported delimiter {delimiter!r}.", "Use ',', ';', tab, '|' or ' ' (any blanks)."
        )
    header_order = header_unit = None
    for _, text in content[:5]:
        o, u = _header_columns(split_fields(text, delimiter))
        if o:
            header_order, header_unit = o, u
            break
    stated_unit = None
    for _, text in lines[:50]:
        m = _UNIT_STATEMENT.search(text) if is_comment(text) else None
        if m:
            stated_unit = m.group(1).lower()
            break
    if order is None:
        order = header_order
        if order is None:
            order = "PNEZ"
            assumed.append("column order not stated: P, N, E, Z assumed")
    order = normalize_order(order)
    if unit is None:
        unit = header_unit or stated_unit
        if unit is None:
            unit = "m"
            assumed.append("unit not stated: metres assumed")
    elif unit not in UNITS_MM:
        raise InputError(f"Unknown unit {unit!r}.", f"Use one of {', '.join(UNITS_MM)}.")
    if decimal is None:
        decimal = "."
        if delimiter != ",":
            commas = dots = 0
            for _, text in content[:200]:
                for f in split_fields(text, delimiter)[1:4]:
                    commas += bool(_DECIMAL_COMMA.match(f.strip()))
                    dots += bool(_DECIMAL_POINT.match(f.strip()))
            if commas > dots:
                decimal = ","
    elif decimal not in (".", ","):
        raise InputError(f"Unsupported decimal mark {decimal!r}.", "Use '.' or ','.")
    return Layout(delimiter, decimal, order, unit, tuple(assumed))


def parse_line(number: int, text: str, layout: Layout) -> TextRecord:
    """One data line; raises ValueError with the reason when it cannot be read."""
    fields = split_fields(text, layout.delimiter)
    letters = layout.order
    needed = len(letters.removesuffix("D"))
    names = {"P": "point ID", "N": "North", "E": "East", "Z": "height", "X": "X", "Y": "Y"}
    if len(fields) < needed:
        listed = ", ".join(letters[:needed])
        raise ValueError(f"{len(fields)} field(s) where {needed} ({listed}) are needed")
    point_id = fields[letters.index("P")].strip().strip('"')
    if not point_id:
        raise ValueError("no point ID")
    values, problems, units = {}, [], set()
    for position, letter in enumerate(letters[:needed]):
        if letter == "P":
            continue
        raw, suffix = _split_unit_suffix(fields[position])
        try:
            value = parse_number(raw, layout.decimal)
        except ValueError as error:
            problems.append(
                f"{names[letter]} {error}"
                if str(error) != "missing"
                else f"{names[letter]} is missing"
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
    return TextRecord(number, point_id, values, code, warning)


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
    """Rows (lists of fields) for a delimited file, in ``order`` and ``unit``."""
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
