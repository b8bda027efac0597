"""Units for people: converting and formatting lengths and angles, parsing what users type.

Inside ``core`` lengths are millimetres and angles radians. The GUI and the reports show
lengths in mm or m and angles in degrees, gon or arc-seconds, always with the unit written
out. Parsing accepts a number with or without a unit; without one, the caller's default unit
applies. Decimal commas are accepted ("12,5 mm"), since field laptops run in many locales.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Literal

from core.errors import InputError

LengthUnit = Literal["mm", "m"]
AngleUnit = Literal["deg", "gon", "arcsec", "rad"]

#: One arc-second in radians: the one definition every module uses (000's tables and
#: PROJ's helmert rotations are in ″).
ARCSEC = math.pi / 648000.0

LENGTH_UNITS: dict[str, float] = {"mm": 1.0, "m": 1000.0}  # mm per unit
ANGLE_UNITS: dict[str, float] = {  # rad per unit
    "rad": 1.0,
    "deg": math.pi / 180.0,
    "gon": math.pi / 200.0,
    "arcsec": ARCSEC,
}
LENGTH_SYMBOLS = {"mm": "mm", "m": "m"}
ANGLE_SYMBOLS = {"rad": "rad", "deg": "°", "gon": "gon", "arcsec": "″"}
ANGLE_NAMES = {"rad": "radians", "deg": "degrees", "gon": "gon", "arcsec": "arc-seconds"}

# Decimals that show the resolution a surveyor cares about in each unit.
DEFAULT_LENGTH_DECIMALS = {"mm": 1, "m": 4}
DEFAULT_ANGLE_DECIMALS = {"rad": 7, "deg": 5, "gon": 5, "arcsec": 1}

_LENGTH_ALIASES = {
    "mm": "mm",
    "millimetre": "mm",
    "millimeter": "mm",
    "m": "m",
    "metre": "m",
    "meter": "m",
}
_ANGLE_ALIASES = {
    "rad": "rad",
    "radian": "rad",
    "radians": "rad",
    "°": "deg",
    "deg": "deg",
    "degree": "deg",
    "degrees": "deg",
    "gon": "gon",
    "grad": "gon",
    "g": "gon",
    "″": "arcsec",
    '"': "arcsec",
    "''": "arcsec",
    "arcsec": "arcsec",
}

_NUMBER = r"[-+]?(?:\d+(?:[.,]\d*)?|[.,]\d+)(?:[eE][-+]?\d+)?"
_QUANTITY = re.compile(rf"^\s*(?P<number>{_NUMBER})\s*(?P<unit>[^\d\s][^\s]*)?\s*$")


@dataclass(frozen=True)
class DisplayUnits:
    """The units a project shows numbers in (a project setting)."""

    length: LengthUnit = "mm"
    angle: AngleUnit = "deg"

    def __post_init__(self) -> None:
        if self.length not in LENGTH_UNITS:
            raise InputError(f"Unknown length unit {self.length!r}; use mm or m.")
        if self.angle not in ANGLE_UNITS or self.angle == "rad":
            raise InputError(f"Unknown display angle unit {self.angle!r}; use deg, gon or arcsec.")


def length_from_mm(value_mm: float, unit: LengthUnit) -> float:
    return value_mm / LENGTH_UNITS[unit]


def length_to_mm(value: float, unit: LengthUnit) -> float:
    return value * LENGTH_UNITS[unit]


def angle_from_rad(value_rad: float, unit: AngleUnit) -> float:
    return value_rad / ANGLE_UNITS[unit]


def angle_to_rad(value: float, unit: AngleUnit) -> float:
    return value * ANGLE_UNITS[unit]


def _fixed(value: float, decimals: int) -> str:
    if not math.isfinite(value):
        return "—"
    text = f"{value:.{decimals}f}"
    # "−0.0" reads as a sign error in a deviation column.
    if float(text) == 0.0:
        text = text.lstrip("-")
    return text.replace("-", "−")


def format_length(
    value_mm: float, unit: LengthUnit = "mm", decimals: int | None = None, *, with_unit=True
) -> str:
    d = DEFAULT_LENGTH_DECIMALS[unit] if decimals is None else decimals
    text = _fixed(length_from_mm(value_mm, unit), d)
    return f"{text} {LENGTH_SYMBOLS[unit]}" if with_unit else text


def format_angle(
    value_rad: float, unit: AngleUnit = "deg", decimals: int | None = None, *, with_unit=True
) -> str:
    d = DEFAULT_ANGLE_DECIMALS[unit] if decimals is None else decimals
    text = _fixed(angle_from_rad(value_rad, unit), d)
    if not with_unit:
        return text
    symbol = ANGLE_SYMBOLS[unit]
    return f"{text}{symbol}" if unit in ("deg", "arcsec") else f"{text} {symbol}"


def format_length_with_sigma(
    value_mm: float, sigma_mm: float, unit: LengthUnit = "mm", decimals: int | None = None
) -> str:
    """``9558.6 ± 0.9 mm``; in metres the uncertainty stays in mm (``9.5586 m ± 0.02 mm``),
    where a crew reads it and where it does not round to zero."""
    d = DEFAULT_LENGTH_DECIMALS[unit] if decimals is None else decimals
    value = _fixed(length_from_mm(value_mm, unit), d)
    if unit == "m":
        return f"{value} m ± {_fixed(sigma_mm, 2)} mm"
    sigma = _fixed(length_from_mm(sigma_mm, unit), d)
    return f"{value} ± {sigma} {LENGTH_SYMBOLS[unit]}"


def _split(text: str, what: str) -> tuple[float, str | None]:
    if not isinstance(text, str):
        raise InputError(f"Expected a {what} as text, got {type(text).__name__}.")
    cleaned = text.strip().replace("−", "-").replace("\u00a0", " ")
    match = _QUANTITY.match(cleaned)
    if not match:
        raise InputError(
            f"“{text}” is not a {what}.",
            f"Type a number, optionally followed by its unit, e.g. {_EXAMPLES[what]}.",
        )
    number = float(match["number"].replace(",", "."))
    if not math.isfinite(number):
        raise InputError(f"“{text}” is not a finite {what}.")
    return number, match["unit"]


_EXAMPLES = {"length": "“12.5 mm” or “0.0125 m”", "angle": "“45.5°”, “50.56 gon” or “12.3″”"}


def parse_length(text: str, default_unit: LengthUnit = "mm") -> float:
    """A length typed by a user, in mm. ``"12,5"`` with default mm → 12.5."""
    number, unit = _split(text, "length")
    if unit is None:
        return length_to_mm(number, default_unit)
    key = _LENGTH_ALIASES.get(unit.lower())
    if key is None:
        raise InputError(f"“{unit}” is not a length unit here.", "Use mm or m.")
    return length_to_mm(number, key)


def parse_angle(text: str, default_unit: AngleUnit = "deg") -> float:
    """An angle typed by a user, in rad. ``"45°"``, ``"50 gon"``, ``"12.3″"`` or a number."""
    number, unit = _split(text, "angle")
    if unit is None:
        return angle_to_rad(number, default_unit)
    key = _ANGLE_ALIASES.get(unit.lower())
    if key is None:
        raise InputError(
            f"“{unit}” is not an angle unit FieldCal reads.",
            "Use ° (deg), gon, ″ (arc-seconds) or rad.",
        )
    return angle_to_rad(number, key)
