"""Exports of a report's results for the office and for stake-out.

* :func:`points_csv` — every measured point in the site and transmitter frames with σ per
  axis, the 95 % radius and the number of postures; a commented header (project, site,
  date, version, units, the transform). Its first four columns are P, N, E, Z in metres, so
  FieldCal's own control-point reader (:func:`core.docking.control_points.read_control_points`)
  and any total-station software read it back as control points.
* :func:`transform_json` — the transform ``site_from_tx`` (parameters in both conventions,
  covariance, units), schema in ``docs/report-formats.md``; :func:`read_transform_json`
  reads it back.
* :func:`proj_string` — the transform as a PROJ pipeline (m, ″, ppm).
* :func:`gsi16` — Leica GSI-16 blocks (WI 11, 81, 82, 83) at 0.1 mm for stake-out.
* :func:`landxml` — LandXML 1.2 ``CgPoints`` (northing easting elevation, metres).

Exports need an accepted docking: they carry site coordinates, which are only as good as the
docking they came from. Point IDs are written so that they read back as they are (quoted in
CSV, escaped in XML); an ID a format cannot hold (a line break, or a blank in GSI) is refused
with a message rather than changed.
"""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from core.docking.control_points import ControlPointSet, write_gsi
from core.docking.transform import CONVENTIONS, PARAMETER_NAMES, PARAMETER_UNITS, Helmert
from core.errors import InputError
from core.report.content import Report
from core.report.html import render_html
from core.report.pdf import render_pdf
from core.report.text import clean

TRANSFORM_FORMAT = "fieldcal.transform"
TRANSFORM_SCHEMA_VERSION = 1
LANDXML_NAMESPACE = "http://www.landxml.org/schema/LandXML-1.2"
EXPORT_KINDS = ("pdf", "html", "csv", "json", "proj", "gsi", "landxml")
_UNWRITABLE = re.compile(r"[\x00-\x1f\x7f\u2028\u2029]")


def _require_site(report: Report):
    if report.docking is None or not report.accepted:
        raise InputError(
            "The project has no accepted docking, so it has no certified site coordinates "
            "to export.",
            "Accept a docking on the Docking page, save the project, and export again.",
        )
    if not report.site_points:
        raise InputError(
            "The project has no measured point with an estimate to export.",
            "Measure points and combine their postures first.",
        )
    return report.site_points


def _check_ids(ids, what: str) -> None:
    bad = [i for i in ids if _UNWRITABLE.search(i)]
    if bad:
        raise InputError(
            f"{len(bad)} point name(s) hold line breaks or control characters, which a "
            f"{what} file cannot carry: {', '.join(repr(clean(i, 30)) for i in bad[:3])}.",
            "Rename those points, then export again.",
        )


def site_control_points(report: Report) -> ControlPointSet:
    """The measured points in the site frame as control points (mm, with covariances)."""
    points = _require_site(report)
    return ControlPointSet(
        tuple(p.name for p in points),
        np.array([p.site for p in points]),
        frame="site",
        covariance=np.array([p.site_covariance for p in points]),
    )


def _comment(text: str) -> str:
    return "# " + clean(text, 300)


def points_csv(report: Report) -> str:
    """The CSV of points (see the module docstring); lines end in CRLF."""
    points = _require_site(report)
    _check_ids([p.name for p in points], "CSV")
    h = report.header
    d = report.docking
    pv = d.parameters["position_vector"]
    header = [
        # The unit statement first: FieldCal's reader takes the first one it finds, and user
        # text below must not be able to state another.
        "# units: m (coordinates); mm (σ and 95 % radius)",
        "# FieldCal measured points in the site and transmitter frames",
        _comment(f"project: {h.project_name}"),
        _comment(f"site: {h.site}"),
        _comment(f"operator: {h.operator}"),
        f"# date (UTC): {h.generated_utc}",
        f"# FieldCal version: {h.fieldcal_version}",
        _comment(f"project file: {h.file_name} (SHA-256 {h.file_sha256})"),
        f"# docking: {d.id}, accepted: {'yes' if d.accepted else 'no'}; check points: "
        f"{report.verdict.check_verdict}",
        "# transform site_from_tx: X_site = t + (1 + dS) R X_tx, position vector (EPSG 9606), "
        "R = Rx(rX) Ry(rY) Rz(rZ)",
        "# tX, tY, tZ (m) = " + ", ".join(f"{v / 1000:.6f}" for v in pv.values[:3]),
        "# rX, rY, rZ (rad) = " + ", ".join(f"{v:.12g}" for v in pv.values[3:6]),
        f"# dS (ppm) = {pv.values[6]:.6f}",
        "# " + d.proj,
        "# site axes: N (north), E (east), Z (height); transmitter axes X, Y, Z",
        "# 95 %: radius of the sphere holding the true point with 95 % probability",
    ]
    columns = (
        "P,N [m],E [m],Z [m],sN [mm],sE [mm],sZ [mm],r95 [mm],X_tx [m],Y_tx [m],Z_tx [m],"
        "sX_tx [mm],sY_tx [mm],sZ_tx [mm],r95_tx [mm],postures"
    )
    lines = [*header, columns]
    for p in points:
        s, t = p.site_std, p.tx_std
        values = [
            *(f"{v / 1000:.5f}" for v in (p.site[1], p.site[0], p.site[2])),
            *(f"{v:.3f}" for v in (s[1], s[0], s[2], p.radius95)),
            *(f"{v / 1000:.5f}" for v in p.tx),
            *(f"{v:.3f}" for v in (*t, p.tx_radius95)),
            str(p.postures),
        ]
        # Every ID quoted, so that one starting with a comment sign (#, //, !, %) or holding
        # a delimiter or a quote reads back as that ID, not as a comment or two fields.
        lines.append(_quoted(p.name) + "," + ",".join(values))
    return "".join(line + "\r\n" for line in lines)


def _quoted(value: str) -> str:
    return '"' + value.replace('"', '""') + '"'


def transform_dict(report: Report) -> dict:
    """The transform as the JSON object of ``docs/report-formats.md``."""
    _require_site(report)
    d = report.docking
    h = report.header
    conventions = {}
    for name in CONVENTIONS:
        p = d.parameters[name]
        conventions[name] = {
            "names": list(PARAMETER_NAMES),
            "units": list(PARAMETER_UNITS),
            "values": [float(v) for v in p.values],
            "std": [float(v) for v in p.std],
            "covariance": None if p.covariance is None else p.covariance.tolist(),
        }
    return {
        "format": TRANSFORM_FORMAT,
        "schema_version": TRANSFORM_SCHEMA_VERSION,
        "transform": "site_from_tx",
        "model": "X_site = translation + scale * rotation @ X_tx",
        "units": {"length": "mm", "angle": "rad", "scale_difference": "ppm"},
        "rotation": d.rotation_matrix.tolist(),
        "translation": d.translation.tolist(),
        "scale": float(d.scale),
        "parameters": conventions,
        "covariance": {
            "order": ["eps_x", "eps_y", "eps_z", "t_x", "t_y", "t_z", "scale"],
            "units": ["rad", "rad", "rad", "mm", "mm", "mm", "1"],
            "meaning": "left rotation perturbation R <- exp([eps]x) R in the site frame, "
            "translation, scale factor; scaled by the variance factor",
            "matrix": None if d.covariance is None else d.covariance.tolist(),
        },
        "proj": d.proj,
        "docking": {
            "id": d.id,
            "accepted": d.accepted,
            "solved_utc": d.solved_utc,
            "variance_factor": _finite(d.variance_factor),
            "redundancy": d.redundancy,
            "global_test_p": _finite(d.global_test_p),
            "check_verdict": report.verdict.check_verdict,
            "check_rule": report.verdict.check_rule,
        },
        "project": {
            "name": h.project_name,
            "site": h.site,
            "file": h.file_name,
            "file_sha256": h.file_sha256,
            "fieldcal_version": h.fieldcal_version,
            "made_utc": h.generated_utc,
        },
    }


def _finite(value: float):
    return float(value) if np.isfinite(value) else None


def transform_json(report: Report) -> str:
    return json.dumps(transform_dict(report), indent=2, ensure_ascii=False) + "\n"


def read_transform_json(text: str) -> Helmert:
    """The transform (with its covariance) from :func:`transform_json`'s text."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise InputError(f"This is not a FieldCal transform file: {error}.") from None
    if not isinstance(data, dict) or data.get("format") != TRANSFORM_FORMAT:
        raise InputError("This JSON is not a FieldCal transform file (no 'format' of it).")
    if data.get("schema_version") != TRANSFORM_SCHEMA_VERSION:
        raise InputError(
            f"Transform schema version {data.get('schema_version')} is not supported here.",
            "Use the FieldCal version that wrote it, or a newer one.",
        )
    matrix = data["covariance"]["matrix"]
    return Helmert(
        np.array(data["rotation"]),
        np.array(data["translation"]),
        float(data["scale"]),
        True,
        None if matrix is None else np.array(matrix),
    )


def proj_string(report: Report) -> str:
    _require_site(report)
    return report.docking.proj + "\n"


def gsi16(report: Report) -> str:
    """GSI-16 blocks of the site coordinates at 0.1 mm. GSI IDs are 1–16 printable
    characters without blanks (leading zeros are not kept by GSI readers)."""
    points = site_control_points(report)
    _check_ids(points.ids, "GSI")
    return write_gsi(points, word_length=16, resolution_mm=0.1)


def landxml(report: Report) -> str:
    """LandXML 1.2 with the site coordinates as ``CgPoints`` (metres)."""
    points = _require_site(report)
    _check_ids([p.name for p in points], "LandXML")
    h = report.header
    date, time = h.generated_utc.split()[:2]
    ET.register_namespace("", LANDXML_NAMESPACE)
    ns = f"{{{LANDXML_NAMESPACE}}}"
    root = ET.Element(
        f"{ns}LandXML",
        {"version": "1.2", "date": date, "time": time, "readOnly": "false", "language": "English"},
    )
    units = ET.SubElement(root, f"{ns}Units")
    ET.SubElement(
        units,
        f"{ns}Metric",
        {
            "linearUnit": "meter",
            "areaUnit": "squareMeter",
            "volumeUnit": "cubicMeter",
            "angularUnit": "decimal degrees",
            "temperatureUnit": "celsius",
            "pressureUnit": "milliBars",
        },
    )
    ET.SubElement(
        root,
        f"{ns}Project",
        {"name": clean(h.project_name, 200) or h.file_name, "desc": clean(h.site, 200)},
    )
    ET.SubElement(
        root,
        f"{ns}Application",
        {"name": "FieldCal", "manufacturer": "FieldCal", "version": h.fieldcal_version},
    )
    group = ET.SubElement(
        root,
        f"{ns}CgPoints",
        {"name": f"{clean(h.project_name, 100) or 'FieldCal'} {report.docking.id}"},
    )
    for p in points:
        element = ET.SubElement(
            group,
            f"{ns}CgPoint",
            {
                "name": p.name,
                "oID": p.name,
                "pntSurv": "control",
                "desc": f"r95 {p.radius95:.2f} mm",
            },
        )
        element.text = f"{p.site[1] / 1000:.5f} {p.site[0] / 1000:.5f} {p.site[2] / 1000:.5f}"
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, "unicode") + "\n"


def export_text(kind: str, report: Report) -> str:
    """The text of one export kind of :data:`EXPORT_KINDS` (not "pdf")."""
    makers = {
        "html": render_html,
        "csv": points_csv,
        "json": transform_json,
        "proj": proj_string,
        "gsi": gsi16,
        "landxml": landxml,
    }
    if kind not in makers:
        raise InputError(f"Unknown export {kind!r}.", f"Use one of {', '.join(EXPORT_KINDS)}.")
    return makers[kind](report)


def write_export(kind: str, report: Report, path) -> Path:
    """Write one export (PDF included) to ``path``; returns the path."""
    path = Path(path)
    if kind == "pdf":
        render_pdf(report, path)
        return path
    text = export_text(kind, report)
    try:
        path.write_text(text, encoding="utf-8", newline="")
    except OSError as error:
        raise InputError(
            f"Cannot write {path}: {error.strerror or error}.",
            "Choose another folder or file name.",
        ) from None
    return path
