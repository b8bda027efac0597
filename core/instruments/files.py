"""Instrument definition files: transmitter internal parameters and receiver-array geometry.

Transmitter factory files are JSON (``*.fctx.json``) in any of the three parametrizations:

```json
{"format": "fieldcal-transmitter", "version": 1, "model": "...", "serial": "...",
 "parametrization": "normals",            // or "inclinations" (001) or "alphas" (003)
 "rotation": "counter-clockwise",          // or "clockwise"
 "normals": [[a1, b1, c1], [a2, b2, c2]], "offsets_mm": [d1, d2],
 "inclinations_deg": {"phi1": 45, "phi2": -45, "theta_off": -90}, "delta_z_mm": 0.1,
 "alphas_deg": {"alpha0": 90, "alpha1": 150, "alpha2": 30},
 "uncertainty": {"angle_arcsec": 0.1, "delta_z_mm": 0.01},
 "calibrated": "2026-03-01", "notes": "..."}
```

Array files are CSV (``name, x, y, z`` in mm, header optional, ``#`` comments) or JSON
(``{"format": "fieldcal-array", "receivers": [{"name": "P0", "xyz_mm": [0, 0, -943.99]}],
"position_sigma_mm": 0.1}``). Errors name the file, the line or key, and what is wrong.
"""

from __future__ import annotations

import csv
import json
import math
import pathlib
from dataclasses import dataclass, field

import numpy as np

from core.errors import FieldCalError, InputError
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import Transmitter

TRANSMITTER_FORMAT = "fieldcal-transmitter"
ARRAY_FORMAT = "fieldcal-array"


@dataclass(frozen=True)
class TransmitterFile:
    """A transmitter definition with what the file says about it."""

    transmitter: Transmitter
    model: str = ""
    serial: str = ""
    parametrization: str = "normals"
    uncertainty: dict = field(default_factory=dict)
    calibrated: str = ""
    notes: str = ""


def _fail(path, message, hint=None):
    raise InputError(f"{pathlib.Path(path).name}: {message}", hint)


def _number(value, path, key):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        _fail(path, f"“{key}” must be a finite number, not {value!r}.")
    return float(value)


def _vector(value, n, path, key):
    if not isinstance(value, (list, tuple)) or len(value) != n:
        _fail(path, f"“{key}” must be a list of {n} numbers.")
    return [_number(v, path, f"{key}[{i}]") for i, v in enumerate(value)]


def read_transmitter_file(path) -> TransmitterFile:
    path = pathlib.Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8-sig"))
    except FileNotFoundError:
        _fail(path, "the file does not exist.")
    except UnicodeDecodeError:
        _fail(path, "this is not a text file.", "Choose a FieldCal transmitter file (.json).")
    except json.JSONDecodeError as error:
        _fail(path, f"not valid JSON (line {error.lineno}, column {error.colno}: {error.msg}).")
    return transmitter_from_dict(data, path)


def transmitter_from_dict(data, path="transmitter") -> TransmitterFile:
    if not isinstance(data, dict) or data.get("format") != TRANSMITTER_FORMAT:
        _fail(
            path,
            f'this is not a FieldCal transmitter file (missing "format": "{TRANSMITTER_FORMAT}").',
        )
    if data.get("version", 1) > 1:
        _fail(path, f"written by a newer FieldCal (version {data['version']}).", "Update FieldCal.")
    rotation = data.get("rotation", "counter-clockwise")
    if rotation not in ("counter-clockwise", "clockwise"):
        _fail(path, f"“rotation” must be counter-clockwise or clockwise, not {rotation!r}.")
    sign = 1 if rotation == "counter-clockwise" else -1
    kind = data.get("parametrization", "normals")
    name = str(data.get("serial", ""))
    try:
        if kind == "normals":
            n = data.get("normals")
            if not isinstance(n, list) or len(n) != 2:
                _fail(path, "“normals” must hold two 3-vectors.")
            n1, n2 = (_vector(v, 3, path, f"normals[{i}]") for i, v in enumerate(n))
            d = _vector(data.get("offsets_mm", [0.0, 0.0]), 2, path, "offsets_mm")
            tx = Transmitter.from_normals(
                np.array(n1) / np.linalg.norm(n1),
                np.array(n2) / np.linalg.norm(n2),
                d[0],
                d[1],
                rotation_sign=sign,
                name=name,
            )
        elif kind == "inclinations":
            inc = data.get("inclinations_deg") or {}
            phi1, phi2, off = (
                math.radians(_number(inc.get(k), path, f"inclinations_deg.{k}"))
                for k in ("phi1", "phi2", "theta_off")
            )
            dz = _number(data.get("delta_z_mm", 0.0), path, "delta_z_mm")
            tx = Transmitter.from_inclinations(phi1, phi2, off, dz, rotation_sign=sign, name=name)
        elif kind == "alphas":
            al = data.get("alphas_deg") or {}
            a0, a1, a2 = (
                math.radians(_number(al.get(k), path, f"alphas_deg.{k}"))
                for k in ("alpha0", "alpha1", "alpha2")
            )
            tx = Transmitter.from_alphas(a0, a1, a2, rotation_sign=sign, name=name)
        else:
            _fail(path, f"unknown parametrization {kind!r}; use normals, inclinations or alphas.")
    except FieldCalError as error:
        if str(pathlib.Path(path).name) in error.message:
            raise
        _fail(path, error.message, error.hint)
    uncertainty = data.get("uncertainty", {})
    if not isinstance(uncertainty, dict):
        _fail(path, "“uncertainty” must be an object of named values.")
    return TransmitterFile(
        transmitter=tx,
        model=str(data.get("model", "")),
        serial=name,
        parametrization=kind,
        uncertainty={k: _number(v, path, f"uncertainty.{k}") for k, v in uncertainty.items()},
        calibrated=str(data.get("calibrated", "")),
        notes=str(data.get("notes", "")),
    )


def transmitter_to_dict(info: TransmitterFile) -> dict:
    """A file dict holding all three parametrizations where they exist (normals always)."""
    tx = info.transmitter
    data = {
        "format": TRANSMITTER_FORMAT,
        "version": 1,
        "model": info.model,
        "serial": info.serial or tx.name,
        "parametrization": "normals",
        "rotation": "counter-clockwise" if tx.rotation_sign > 0 else "clockwise",
        "normals": tx.normals.tolist(),
        "offsets_mm": tx.offsets.tolist(),
        "uncertainty": dict(info.uncertainty),
        "calibrated": info.calibrated,
        "notes": info.notes,
    }
    try:
        inc = tx.to_inclinations()
        data["inclinations_deg"] = {
            "phi1": math.degrees(inc.phi1),
            "phi2": math.degrees(inc.phi2),
            "theta_off": math.degrees(inc.theta_off),
        }
        data["delta_z_mm"] = inc.delta_z
    except InputError:
        pass
    try:
        al = tx.to_alphas()
        data["alphas_deg"] = {k: math.degrees(v) for k, v in al._asdict().items()}
    except InputError:
        pass
    return data


def write_transmitter_file(path, info: TransmitterFile) -> None:
    pathlib.Path(path).write_text(
        json.dumps(transmitter_to_dict(info), indent=2) + "\n", encoding="utf-8"
    )


def read_array_file(path) -> ReceiverArray:
    path = pathlib.Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        _fail(path, "the file does not exist.")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        _fail(path, "this is not a text file.", "Choose a CSV or JSON array file.")
    if text.lstrip().startswith("{"):
        return array_from_dict(_json(text, path), path)
    return array_from_csv(text, path)


def _json(text, path):
    try:
        return json.loads(text)
    except json.JSONDecodeError as error:
        _fail(path, f"not valid JSON (line {error.lineno}, column {error.colno}: {error.msg}).")


def array_from_dict(data, path="array") -> ReceiverArray:
    if not isinstance(data, dict) or data.get("format") != ARRAY_FORMAT:
        _fail(path, f'this is not a FieldCal array file (missing "format": "{ARRAY_FORMAT}").')
    receivers = data.get("receivers")
    if not isinstance(receivers, list) or not receivers:
        _fail(path, "“receivers” must be a non-empty list.")
    names, xyz = [], []
    for i, r in enumerate(receivers):
        if not isinstance(r, dict):
            _fail(path, f"receivers[{i}] must be an object with name and xyz_mm.")
        names.append(str(r.get("name", f"P{i}")))
        xyz.append(_vector(r.get("xyz_mm"), 3, path, f"receivers[{i}].xyz_mm"))
    sigma = _number(data.get("position_sigma_mm", 0.0), path, "position_sigma_mm")
    return _array(np.array(xyz), names, sigma, path)


def _delimiter(text: str) -> str | None:
    """``;`` or tab when present (a decimal comma may then appear), else ``,``, else blanks."""
    data = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    for candidate in (";", "\t", ","):
        if data and all(candidate in ln for ln in data):
            return candidate
    return None


def array_from_csv(text: str, path="array.csv") -> ReceiverArray:
    delimiter = _delimiter(text)
    names, xyz, problems = [], [], []
    header_allowed = True  # only the first non-comment line may be a header
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        may_be_header, header_allowed = header_allowed, False
        if delimiter is None:
            cells = line.split()
        else:
            cells = [c.strip() for c in next(csv.reader([line], delimiter=delimiter))]
        cells = [c for c in cells if c != ""]
        if len(cells) != 4:
            problems.append(f"line {lineno}: expected name, x, y, z; found {len(cells)} values")
            continue
        try:
            values = [float(c.replace(",", ".")) for c in cells[1:]]
        except ValueError:
            if may_be_header:
                continue
            problems.append(f"line {lineno}: x, y, z must be numbers ({', '.join(cells[1:])})")
            continue
        if not all(math.isfinite(v) for v in values):
            problems.append(f"line {lineno}: x, y, z must be finite")
            continue
        names.append(cells[0])
        xyz.append(values)
    if problems:
        _fail(path, "; ".join(problems) + ".", "Fix these lines and import again.")
    if not xyz:
        _fail(path, "no receivers found.", "Each line should read: name, x, y, z (mm).")
    return _array(np.array(xyz), names, 0.0, path)


def _array(xyz, names, sigma, path) -> ReceiverArray:
    try:
        return ReceiverArray(xyz, tuple(names), sigma)
    except FieldCalError as error:
        _fail(path, error.message, error.hint)


def array_to_csv(array: ReceiverArray) -> str:
    lines = ["# FieldCal receiver array, mm, probe tip at the origin", "name,x,y,z"]
    lines += [
        f"{n},{p[0]:.4f},{p[1]:.4f},{p[2]:.4f}"
        for n, p in zip(array.names, array.positions, strict=True)
    ]
    return "\n".join(lines) + "\n"
