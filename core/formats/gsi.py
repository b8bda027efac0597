"""Leica GSI-8 and GSI-16 coordinate blocks: reading and writing, one line at a time.

A GSI line (a *block*) is a sequence of *words* separated by blanks. A GSI-8 word has 15
characters, a GSI-16 word 23, and a GSI-16 block starts with ``*``:

=========  =================================================================
positions  meaning
=========  =================================================================
1–2        word index (WI)
3–6        extra information: for WI 11 the block number; otherwise position 5 is
           the input mode and position 6 the unit code
7          sign, ``+`` or ``-``
8–15/23    data: 8 (GSI-8) or 16 (GSI-16) characters, zero-filled on the left
=========  =================================================================

Words read: **11** point ID, **81** Easting, **82** Northing, **83** Elevation (height),
**71** remark (kept as the point's code). Unit codes of lengths (position 6): ``0`` metre with
the last digit 1 mm, ``1`` foot / 1000, ``6`` metre / 10 000 (0.1 mm), ``7`` foot / 10 000,
``8`` metre / 100 000 (0.01 mm). Other words (angles, distances, codes) are skipped.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from core.errors import InputError

#: Millimetres per last digit for the GSI length unit codes.
UNIT_MM = {"0": 1.0, "1": 0.3048, "6": 0.1, "7": 0.03048, "8": 0.01}
UNIT_NAMES = {
    "0": "m (1 mm)",
    "1": "ft (1/1000)",
    "6": "m (0.1 mm)",
    "7": "ft (1/10000)",
    "8": "m (0.01 mm)",
}
_CODE_FOR_RESOLUTION = {1.0: "0", 0.1: "6", 0.01: "8"}
WORD_LENGTHS = {8: 15, 16: 23}
_COORDINATE_WORDS = {"81": 0, "82": 1, "83": 2}  # Easting, Northing, Elevation
_GSI_LINE = re.compile(r"^\*?\d{2}[0-9.]{4}[+-]")


def looks_like_gsi(line: str) -> bool:
    return bool(_GSI_LINE.match(line.strip()))


@dataclass(frozen=True)
class GsiRecord:
    """One control point from a GSI block: (E, N, H) in mm."""

    point_id: str
    easting_northing_height: tuple[float, float, float]
    code: str
    word_length: int
    units: frozenset[str]


class GsiLineError(Exception):
    """A block that cannot be read; ``reason`` says why (it goes into the import report)."""

    def __init__(self, reason: str, *, skip_note: bool = False):
        super().__init__(reason)
        self.reason = reason
        self.skip_note = skip_note  # a valid block without coordinates, not a fault


def parse_block(line: str) -> GsiRecord:
    """Read one GSI block; raises :class:`GsiLineError` with the reason when it cannot."""
    text = line.strip()
    gsi16 = text.startswith("*")
    words = text.lstrip("*").split()
    if not words:
        raise GsiLineError("empty GSI block")
    expected = WORD_LENGTHS[16 if gsi16 else 8]
    point_id = None
    code = ""
    coords = [None, None, None]
    units = set()
    for position, word in enumerate(words, start=1):
        if len(word) != expected:
            other = WORD_LENGTHS[8 if gsi16 else 16]
            kind = "GSI-16" if gsi16 else "GSI-8"
            hint = " (a GSI-16 word in a block without '*'?)" if len(word) == other else ""
            raise GsiLineError(
                f"word {position} ({word[:8]}…) has {len(word)} characters; a {kind} word has "
                f"{expected}{hint}"
            )
        wi, info, sign, data = word[:2], word[2:6], word[6], word[7:]
        if not wi.isdigit() or sign not in "+-":
            raise GsiLineError(f"word {position} ({word[:8]}…) is not a GSI word")
        if wi == "11":
            if point_id is not None:
                raise GsiLineError("two point IDs (WI 11) in one block")
            point_id = data.lstrip("0") or "0"
        elif wi == "71":
            code = data.lstrip("0")
        elif wi in _COORDINATE_WORDS:
            axis = _COORDINATE_WORDS[wi]
            if coords[axis] is not None:
                raise GsiLineError(f"WI {wi} appears twice in one block")
            unit = info[3]
            if unit not in UNIT_MM:
                raise GsiLineError(f"WI {wi} has unit code '{unit}', which is not a length unit")
            if not data.isdigit():
                raise GsiLineError(f"WI {wi} data '{data}' is not a number")
            coords[axis] = (-1.0 if sign == "-" else 1.0) * int(data) * UNIT_MM[unit]
            units.add(unit)
    if point_id is None:
        if all(c is None for c in coords):
            raise GsiLineError(
                "block without point ID or coordinates (e.g. a code block)", skip_note=True
            )
        raise GsiLineError("coordinates without a point ID (WI 11)")
    if all(c is None for c in coords):
        raise GsiLineError(
            f"point {point_id} has no coordinates (WI 81–83): a measurement block, not a "
            "control point",
            skip_note=True,
        )
    missing = [
        name
        for name, c in zip(("Easting (81)", "Northing (82)", "height (83)"), coords, strict=True)
        if c is None
    ]
    if missing:
        raise GsiLineError(f"point {point_id} has no {' and no '.join(missing)}")
    return GsiRecord(point_id, tuple(coords), code, 16 if gsi16 else 8, frozenset(units))


def _word(wi: str, info: str, value: str, word_length: int, sign: str = "+") -> str:
    return f"{wi}{info}{sign}{value.rjust(word_length, '0')}"


def format_block(
    block_number: int,
    point_id: str,
    easting_northing_height_mm,
    *,
    code: str = "",
    word_length: int = 16,
    resolution_mm: float = 1.0,
) -> str:
    """One GSI block (WI 11, 81, 82, 83, and 71 for a code) with its trailing blank;
    GSI-16 starts with '*'. A code that is no valid GSI datum (blanks, too long) is left
    out: GSI has no room for it."""
    if word_length not in WORD_LENGTHS:
        raise InputError(f"GSI word length must be 8 or 16; got {word_length}.")
    if resolution_mm not in _CODE_FOR_RESOLUTION:
        raise InputError(
            f"GSI resolution must be 1, 0.1 or 0.01 mm; got {resolution_mm}.",
        )
    pid = str(point_id)
    if not pid or len(pid) > word_length or not re.fullmatch(r"[!-~]+", pid):
        raise InputError(
            f"Point ID {pid!r} cannot be written as GSI-{word_length}: it must be 1 to "
            f"{word_length} printable characters without blanks.",
            "Rename the point, or use GSI-16 for longer IDs.",
        )
    unit = _CODE_FOR_RESOLUTION[resolution_mm]
    words = [_word("11", f"{block_number % 10000:04d}", pid, word_length)]
    for wi, value in zip(("81", "82", "83"), easting_northing_height_mm, strict=True):
        digits = int(np.rint(abs(value) / resolution_mm))
        if len(str(digits)) > word_length:
            raise InputError(
                f"Coordinate {value / 1000:.3f} m of point {pid} does not fit a GSI-"
                f"{word_length} word at {resolution_mm} mm.",
                "Use GSI-16, or a coarser resolution.",
            )
        sign = "-" if value < 0 and digits else "+"
        words.append(_word(wi, f"..0{unit}", str(digits), word_length, sign))
    if code and len(code) <= word_length and re.fullmatch(r"[!-~]+", code):
        words.append(_word("71", "....", code, word_length))
    return ("*" if word_length == 16 else "") + " ".join(words) + " "
