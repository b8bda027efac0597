"""PROJ ``helmert`` operation strings: parsing and writing, in PROJ's own units.

PROJ's 3-D Helmert (``+proj=helmert``) takes translations ``x, y, z`` in the coordinates'
unit (metres for the coordinate systems PROJ knows), rotations ``rx, ry, rz`` in arc-seconds,
the scale difference ``s`` in ppm (factor ``1 + s·1e-6``), the rotation convention
(``position_vector`` or ``coordinate_frame``, mandatory once a rotation is given), ``exact`` for
the full rotation matrix instead of the small-angle one, and ``inv`` to run it in reverse.
``towgs84=x,y,z[,rx,ry,rz,s]`` is PROJ's older spelling and is always position vector.

This module only turns text into numbers and back; what the numbers mean as a transform is
:class:`core.docking.transform.Helmert`'s business. Both the plain operation
(``+proj=helmert ...``) and a pipeline holding one helmert step
(``+proj=pipeline +step +proj=helmert ...``) are read; the gie style without ``+`` and with
spaces around ``=`` is read too.
"""

from __future__ import annotations

import re
from typing import NamedTuple

import numpy as np

from core.errors import InputError

CONVENTIONS = ("position_vector", "coordinate_frame")

_VALUE_KEYS = ("x", "y", "z", "rx", "ry", "rz", "s")
# Time-dependent (15-parameter) terms: FieldCal's site frames are static, so these are read
# only to refuse them with a clear message, unless every rate is zero.
_RATE_KEYS = ("dx", "dy", "dz", "drx", "dry", "drz", "ds")
_EPOCH_KEYS = ("t_epoch", "t_obs")
_FLAG_KEYS = ("exact", "inv")
_PROJ_HINT = "Write it as '+proj=helmert +x=… +y=… +z=… +rx=… +ry=… +rz=… +s=… +convention=…'."


class ProjHelmert(NamedTuple):
    """The numbers of one PROJ helmert operation, in PROJ's units."""

    translation_m: tuple[float, float, float]
    rotation_arcsec: tuple[float, float, float]
    scale_ppm: float
    convention: str | None  # None when no rotation was given
    exact: bool
    inverse: bool


def _tokens(text: str) -> list[str]:
    if not isinstance(text, str):
        raise InputError(f"A PROJ string must be text; got {type(text).__name__}.")
    cleaned = re.sub(r"\s*=\s*", "=", text.strip())
    if not cleaned:
        raise InputError("The PROJ string is empty.", _PROJ_HINT)
    return [t[1:] if t.startswith("+") else t for t in cleaned.split()]


def _split_steps(tokens: list[str]) -> tuple[list[str], list[list[str]]]:
    """Global pipeline options and the list of steps (a plain operation is one step)."""
    if "proj=pipeline" not in tokens:
        if "step" in tokens:
            raise InputError("'+step' appears outside a '+proj=pipeline'.", _PROJ_HINT)
        return [], [tokens]
    head, steps, current = [], [], None
    for token in tokens:
        if token == "proj=pipeline":
            continue
        if token == "step":
            current = []
            steps.append(current)
        elif current is None:
            head.append(token)
        else:
            current.append(token)
    return head, steps


def _number(key: str, value: str) -> float:
    try:
        number = float(value)
    except ValueError:
        raise InputError(f"PROJ parameter '{key}={value}' is not a number.", _PROJ_HINT) from None
    if not np.isfinite(number):
        raise InputError(f"PROJ parameter '{key}={value}' is not a finite number.")
    return number


def parse_helmert(text: str) -> ProjHelmert:
    """Read a PROJ helmert operation (plain or as the one step of a pipeline).

    Raises :class:`InputError` for anything FieldCal cannot reproduce exactly: other
    operations, several steps, time-dependent rates, the 2-D ``theta`` form, unknown
    parameters, rotations without a convention.
    """
    head, steps = _split_steps(_tokens(text))
    pipeline_inverse = _pipeline_inverse(head)
    step = _the_helmert_step(steps)
    values, given, convention, flags, towgs84 = _read_step(step)
    if towgs84 is not None:
        if given:
            raise InputError("Give either 'towgs84=…' or x, y, z, rx, …, not both.")
        if convention not in (None, "position_vector"):
            raise InputError("towgs84 is always position vector; drop the other convention.")
        towgs84 += [0.0] * (7 - len(towgs84))
        values = dict(zip(_VALUE_KEYS, towgs84, strict=True))
        convention = "position_vector"
    rotation = (values["rx"], values["ry"], values["rz"])
    if any(rotation) and convention is None:
        raise InputError(
            "A PROJ helmert with rotations must state its convention: the sign of the "
            "rotations depends on it.",
            "Add '+convention=position_vector' or '+convention=coordinate_frame'.",
        )
    return ProjHelmert(
        translation_m=(values["x"], values["y"], values["z"]),
        rotation_arcsec=rotation,
        scale_ppm=values["s"],
        convention=convention,
        exact=flags["exact"],
        inverse=flags["inv"] != pipeline_inverse,
    )


def _pipeline_inverse(head) -> bool:
    """Whether the pipeline's own options invert it (``+inv``, possibly twice)."""
    inverse = False
    for token in head:
        if token != "inv":
            raise InputError(f"Unsupported pipeline option '+{token}'.", _PROJ_HINT)
        inverse = not inverse
    return inverse


def _the_helmert_step(steps) -> list[str]:
    """The one helmert step among the steps (no-ops aside), or a clear refusal."""
    helmert_steps = [s for s in steps if "proj=helmert" in s]
    others = [s for s in steps if "proj=helmert" not in s and s != ["proj=noop"]]
    if len(helmert_steps) != 1 or others:
        found = ", ".join(next((t for t in s if t.startswith("proj=")), "?") for s in steps)
        raise InputError(
            f"Expected exactly one 'proj=helmert' operation; found: {found or 'none'}.",
            _PROJ_HINT,
        )
    return helmert_steps[0]


def _read_step(step):
    """The parameters of one helmert step: (values, which were given, convention, flags,
    towgs84 or None); refuses what FieldCal cannot reproduce exactly."""
    values = dict.fromkeys(_VALUE_KEYS, 0.0)
    given: set[str] = set()
    convention = None
    flags = dict.fromkeys(_FLAG_KEYS, False)
    towgs84 = None
    for token in step:
        key, _, value = token.partition("=")
        if key == "proj":
            continue
        if key in _VALUE_KEYS:
            values[key] = _number(key, value)
            given.add(key)
        elif key in _FLAG_KEYS and not value:
            flags[key] = not flags[key] if key == "inv" else True
        elif key == "convention":
            if value not in CONVENTIONS:
                raise InputError(
                    f"Unknown Helmert convention '{value}'.",
                    "Use 'position_vector' or 'coordinate_frame'.",
                )
            convention = value
        elif key == "towgs84":
            towgs84 = [_number(key, v) for v in value.split(",")]
            if len(towgs84) not in (3, 7):
                raise InputError(f"towgs84 needs 3 or 7 values; got {len(towgs84)}.")
        elif key in _RATE_KEYS:
            if _number(key, value) != 0.0:
                raise InputError(
                    f"Time-dependent Helmert terms ('{key}') are not supported: a site frame "
                    "does not drift.",
                    "Evaluate the transformation at your epoch and enter the static 7 parameters.",
                )
        elif key in _EPOCH_KEYS:
            _number(key, value)
        elif key == "theta":
            raise InputError(
                "The 2-D Helmert form ('theta') is not supported; FieldCal docks in 3-D.",
                _PROJ_HINT,
            )
        else:
            raise InputError(f"Unknown or unsupported helmert parameter '+{token}'.", _PROJ_HINT)
    return values, given, convention, flags, towgs84


def format_number(value: float) -> str:
    """Shortest text that reads back as the same double, without an exponent."""
    value = float(value) + 0.0  # folds −0.0 into 0.0
    return np.format_float_positional(value, unique=True, trim="-")


def format_helmert(
    translation_m,
    rotation_arcsec,
    scale_ppm: float,
    convention: str,
    *,
    exact: bool,
    pipeline: bool = False,
) -> str:
    """A PROJ helmert operation; with ``pipeline=True`` wrapped as a one-step pipeline."""
    if convention not in CONVENTIONS:
        raise InputError(f"Unknown Helmert convention '{convention}'.")
    parts = ["+proj=helmert"]
    for key, value in zip(("x", "y", "z"), translation_m, strict=True):
        parts.append(f"+{key}={format_number(value)}")
    for key, value in zip(("rx", "ry", "rz"), rotation_arcsec, strict=True):
        parts.append(f"+{key}={format_number(value)}")
    parts.append(f"+s={format_number(scale_ppm)}")
    if exact:
        parts.append("+exact")
    parts.append(f"+convention={convention}")
    text = " ".join(parts)
    return f"+proj=pipeline +step {text}" if pipeline else text
