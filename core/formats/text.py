"""The one reader of delimited text: files, lines, fields, numbers, delimiter and decimal mark.

Control points (:mod:`core.formats.delimited`, :mod:`core.docking.control_points`) and known
distances (:mod:`core.network.frames`) both read their files with :func:`read_text_file` and
:func:`decode`, sort the lines with :func:`split_lines`, split them with :func:`split_fields`
and sniff the layout with :func:`sniff_delimiter` and :func:`sniff_decimal`; only the shape
of a data line differs, and each passes its own.

Every import is bounded: a file must be a regular file (a pipe would block for ever) under
a size limit, and a line longer than :data:`MAX_LINE_CHARS` refuses the file with its line
number. Writing quotes every text field (:func:`format_line`): an ID that begins with ``#``
or ``//`` would otherwise read back as a comment, and one holding the delimiter as two
fields.
"""

from __future__ import annotations

import csv
import os
import pathlib
import re
import stat
from dataclasses import dataclass

from core.errors import InputError

DELIMITERS = {";": "semicolon", "\t": "tab", ",": "comma", "|": "bar", " ": "blank"}
COMMENT_PREFIXES = ("#", "//", "!", "%")
#: Lines longer than this hold no data: Python's csv module refuses fields of 128 KiB, and a
#: line of points or distances is a few dozen characters.
MAX_LINE_CHARS = 128 * 1024

_MISSING = {"", "-", "*", "na", "n/a", "nan", "null", "none", "?"}
_UNIT_STATEMENT = re.compile(r"\bunits?\s*[:=]?\s*(mm|cm|m|ft|usft)\b", re.IGNORECASE)
DECIMAL_COMMA = re.compile(r"^[+-]?(\d{1,3}(\.\d{3})+|\d+),\d+$")
DECIMAL_POINT = re.compile(r"^[+-]?(\d{1,3}([,'’]\d{3})+|\d+)\.\d+$")
_THOUSANDS = re.compile(r"^[+-]?\d{1,3}([,'’]\d{3})+(\.\d+)?$")
# Characters that make a number more than a plain float literal (separators, marks).
_NOT_PLAIN = re.compile(r"[,'’]")
_UNIT_SUFFIX = re.compile(r"(.*?\d)\s*(mm|cm|m|ft)", re.IGNORECASE)
_UNREADABLE = re.compile(r"[\x00-\x08\x0b-\x1f\x7f\ufffd]")
# A blank-separated field: quoted (a doubled quote inside stands for one) or non-blanks.
_BLANK_FIELD = re.compile(r'"((?:[^"]|"")*)"|(\S+)')


# ---------------------------------------------------------------------------- files
def read_text_file(path, *, max_bytes: int, what: str) -> bytes:
    """The bytes of a file to import, refusing what cannot be a file of ``what``: a folder,
    a pipe (FIFO) or a device — reading those blocks or never ends — and a file over
    ``max_bytes``. The file is opened without blocking and checked again once open, so that
    a path swapped for a pipe in between is refused too."""
    p = pathlib.Path(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0)
    try:
        _check_regular(p, os.stat(p), max_bytes, what)
        fd = os.open(p, flags)
        with os.fdopen(fd, "rb") as f:
            _check_regular(p, os.fstat(f.fileno()), max_bytes, what)
            return f.read(max_bytes + 1)
    except OSError as error:
        raise InputError(
            f"Cannot read {p}: {error.strerror or error}.",
            "Check the path and that the file is not open elsewhere.",
        ) from None


def _check_regular(p: pathlib.Path, info: os.stat_result, max_bytes: int, what: str) -> None:
    if stat.S_ISDIR(info.st_mode):
        raise InputError(
            f"{p.name} is a folder, not a file of {what}.", f"Choose a file of {what}."
        )
    if not stat.S_ISREG(info.st_mode):
        kind = "a pipe (FIFO)" if stat.S_ISFIFO(info.st_mode) else "a device, not a regular file"
        raise InputError(
            f"{p.name} is {kind}: reading it could wait for ever, so it is not read as {what}.",
            f"Choose a file of {what} saved on a disk.",
        )
    if info.st_size > max_bytes:
        raise InputError(
            f"{p.name} is larger than {max_bytes // (1024 * 1024)} MB; that is no file of {what}.",
            f"Choose a file of {what}: a scanner export or a point cloud is not one.",
        )


def decode(data: bytes) -> str:
    """Text of an imported file: UTF-8 (with or without BOM), UTF-16 with BOM, or a Windows
    code page; raises InputError for binary data."""
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        try:
            return data.decode("utf-16")
        except UnicodeDecodeError:
            raise InputError("The file claims to be UTF-16 but is not readable as such.") from None
    if b"\x00" in data[:4096]:
        raise InputError(
            "This is not a text file (it contains binary data).",
            "Export the control points from the instrument as CSV, TXT or GSI.",
        )
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        return data.decode("cp1252", errors="replace")


# ---------------------------------------------------------------------------- lines
@dataclass(frozen=True)
class TextLines:
    """The lines of a text sorted by kind, each with its 1-based line number."""

    count: int
    content: tuple[tuple[int, str], ...]  # the lines that may hold data
    comments: tuple[tuple[int, str], ...]
    unreadable: tuple[tuple[int, str], ...]  # control characters: binary data?
    blank: int


def is_comment(line: str) -> bool:
    return line.lstrip().startswith(COMMENT_PREFIXES)


def split_lines(text: str, *, source: str = "") -> TextLines:
    """Sort the lines of ``text`` into data, comments, blank and unreadable ones. A line too
    long to be data refuses the whole text (InputError, with its line number)."""
    content, comments, unreadable, blank = [], [], [], 0
    lines = text.splitlines()
    for number, line in enumerate(lines, start=1):
        if len(line) > MAX_LINE_CHARS:
            raise InputError(
                f"Line {number} of {source or 'the text'} is {len(line):,} characters long, "
                "far more than a line of data: this is not a file of points or distances.",
                "Choose the CSV or TXT export of the instrument.",
            )
        if not line.strip():
            blank += 1
        elif is_comment(line):
            comments.append((number, line))
        elif _UNREADABLE.search(line):
            unreadable.append((number, line))
        else:
            content.append((number, line))
    return TextLines(len(lines), tuple(content), tuple(comments), tuple(unreadable), blank)


def stated_unit(lines) -> str | None:
    """The unit stated in a comment among ``lines`` [(number, text)] (``# units: mm``)."""
    for _, text in lines:
        found = _UNIT_STATEMENT.search(text) if is_comment(text) else None
        if found:
            return found.group(1).lower()
    return None


# ---------------------------------------------------------------------------- fields
def split_fields(line: str, delimiter: str) -> list[str]:
    """The fields of one line, blanks around them and quotes removed (``"a,b"`` is one
    field; a doubled quote inside quotes is one quote). Raises ValueError for a line the
    csv module cannot split."""
    if delimiter == " ":
        return [
            bare if bare else quoted.replace('""', '"')
            for quoted, bare in _BLANK_FIELD.findall(line)
        ]
    try:
        row = next(csv.reader([line], delimiter=delimiter, skipinitialspace=True), [])
    except csv.Error as error:
        raise ValueError(f"the line cannot be split into fields ({error})") from None
    return [f.strip() for f in row]


def quote_field(text: str) -> str:
    """A text field in double quotes, quotes inside doubled: :func:`split_fields` reads it
    back exactly, whatever it holds (delimiters, comment marks, quotes, blanks)."""
    return '"' + str(text).replace('"', '""') + '"'


def format_line(fields, delimiter: str, quoted=frozenset()) -> str:
    """One line of delimited text; the fields at the positions in ``quoted`` are quoted."""
    return delimiter.join(quote_field(f) if k in quoted else str(f) for k, f in enumerate(fields))


def parse_number(text: str, decimal: str) -> float:
    """A numeric field as a float; raises ValueError with a reason ("missing" when empty)."""
    t = text.strip().replace("\u2212", "-")
    if t.lower() in _MISSING:
        raise ValueError("missing")
    if not _NOT_PLAIN.search(t):  # the common case, 1234.5678: no separators to sort out
        return _finite(_plain(t, text), text)
    if decimal == "," and "," in t:
        if "." in t:  # 1.234,5: dots are thousands separators
            t = t.replace(".", "")
        t = t.replace(",", ".")
    elif _THOUSANDS.match(t):
        t = re.sub(r"[,'’]", "", t)
    elif decimal == "." and DECIMAL_COMMA.match(t):
        raise ValueError(f"'{text}' has a decimal comma in a file that uses decimal points")
    return _finite(_plain(t, text), text)


def _plain(t: str, text: str) -> float:
    try:
        return float(t)
    except ValueError:
        raise ValueError(f"'{text}' is not a number") from None


def _finite(value: float, text: str) -> float:
    if value != value or value in (float("inf"), float("-inf")):
        raise ValueError(f"'{text}' is not a finite number")
    return value


def split_unit_suffix(text: str) -> tuple[str, str | None]:
    """``"104.2m"`` → ``("104.2", "m")``; text without a unit comes back with None."""
    if text[-1:].isdigit():  # the common case: no unit
        return text, None
    m = _UNIT_SUFFIX.fullmatch(text.strip())
    return (m.group(1), m.group(2).lower()) if m else (text, None)


# ---------------------------------------------------------------------------- sniffing
def sniff_delimiter(
    lines,
    numeric: slice,
    *,
    min_fields: int,
    max_fields: int | None = None,
    usual_fields: int | None = None,
) -> str:
    """The delimiter under which most lines [(number, text)] look like data: between
    ``min_fields`` and ``max_fields`` fields with numbers at the positions ``numeric``. A
    line of at most ``usual_fields`` fields counts double (a code column is common, a dozen
    columns is not). Comma when no delimiter fits a single line."""
    scores = dict.fromkeys(DELIMITERS, 0)
    for delimiter in DELIMITERS:
        for _, text in lines:
            try:
                fields = split_fields(text, delimiter)
            except ValueError:
                continue
            if len(fields) < min_fields or (max_fields is not None and len(fields) > max_fields):
                continue
            if all(_looks_numeric(f) for f in fields[numeric]):
                usual = usual_fields is not None and len(fields) <= usual_fields
                scores[delimiter] += 2 if usual else 1
    best = max(scores, key=scores.get)
    return best if scores[best] > 0 else ","


def _looks_numeric(field: str) -> bool:
    try:
        parse_number(split_unit_suffix(field)[0], ",")
    except ValueError:
        return False
    return True


def sniff_decimal(lines, delimiter: str, numeric: slice) -> str:
    """The decimal mark: "," when more fields at the positions ``numeric`` have a decimal
    comma than a decimal point; "." otherwise, and always in comma-separated text."""
    if delimiter == ",":
        return "."
    commas = dots = 0
    for _, text in lines:
        try:
            fields = split_fields(text, delimiter)[numeric]
        except ValueError:
            continue
        for f in fields:
            commas += bool(DECIMAL_COMMA.match(f))
            dots += bool(DECIMAL_POINT.match(f))
    return "," if commas > dots else "."
