"""Every export read back: by FieldCal's own readers where there is one, else parsed here."""

from __future__ import annotations

import csv
import json
import xml.etree.ElementTree as ET
from datetime import UTC, datetime

import numpy as np
import pytest

from core.docking.control_points import parse_control_points, read_control_points
from core.docking.transform import Helmert
from core.errors import InputError
from core.project import records
from core.project.review import ProjectReview
from core.report import build_report, exports, read_transform_json, write_export
from tests.core.project.fixtures import build_project
from tests.core.report.projects import accept, save, table6_project

NOW = datetime(2026, 12, 20, 15, 0, tzinfo=UTC)
TRICKY = ('#1, "quoted"; ü', "נקודה-2", "% percent", "<CP&4>")
NS = {"lx": exports.LANDXML_NAMESPACE}


def _project(names, path):
    project = build_project(np.random.default_rng(11), points=len(names), postures=2)
    for point, new in zip(list(project.state.points.values()), names, strict=True):
        project.rename_point(point.id, new)
    accept(project, next(iter(project.state.dockings.values())))
    return save(project, path)


@pytest.fixture(scope="module")
def tricky(tmp_path_factory):
    path = _project(TRICKY, tmp_path_factory.mktemp("x") / "tricky.fieldcal")
    return build_report(ProjectReview.open(path), now=NOW)


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    path = _project(("12", "A-7", "P.3"), tmp_path_factory.mktemp("p") / "plain.fieldcal")
    return build_report(ProjectReview.open(path), now=NOW)


def test_csv_reads_back_as_control_points_with_every_id(tricky, tmp_path):
    path = write_export("csv", tricky, tmp_path / "points.csv")
    points = read_control_points(path)
    assert points.ids == TRICKY
    site = np.array([p.site for p in tricky.site_points])
    np.testing.assert_allclose(points.coordinates, site, atol=0.006)  # written to 0.01 mm
    assert points.report.unit == "m"
    # The header states the unit; the columns past Z are FieldCal's own, so the reader
    # takes the first four as P, N, E, Z (which they are) and says so.
    assert points.report.assumed == ("column order not stated: P, N, E, Z assumed",)
    assert points.report.errors == ()


def test_csv_columns_hold_both_frames_sigma_radius_and_postures(tricky, tmp_path):
    text = exports.points_csv(tricky)
    lines = text.split("\r\n")
    comments = [line for line in lines if line.startswith("#")]
    assert comments[0] == "# units: m (coordinates); mm (σ and 95 % radius)"
    joined = "\n".join(comments)
    for word in (
        "project: Hall 3",
        "site: Werft Süd",
        "FieldCal version",
        "+proj=helmert",
        "dS (ppm)",
    ):
        assert word in joined
    rows = list(csv.reader([line for line in lines if line and not line.startswith("#")]))
    assert rows[0][:4] == ["P", "N [m]", "E [m]", "Z [m]"]
    assert rows[0][-1] == "postures"
    for row, p in zip(rows[1:], tricky.site_points, strict=True):
        assert row[0] == p.name
        values = np.array(row[1:15], dtype=float)
        np.testing.assert_allclose(values[[1, 0, 2]] * 1000, p.site, atol=0.006)
        np.testing.assert_allclose(values[[4, 3, 5]], p.site_std, atol=6e-4)
        assert values[6] == pytest.approx(p.radius95, abs=6e-4)
        np.testing.assert_allclose(values[7:10] * 1000, p.tx, atol=0.006)
        np.testing.assert_allclose(values[10:13], p.tx_std, atol=6e-4)
        assert values[13] == pytest.approx(p.tx_radius95, abs=6e-4)
        assert int(row[15]) == p.postures == 2


def test_user_text_in_the_csv_header_cannot_state_a_unit_or_break_a_line(tmp_path):
    project = build_project(np.random.default_rng(12), points=2, postures=2)
    project.set_metadata(site="units: mm\nP,1,2,3")
    accept(project, next(iter(project.state.dockings.values())))
    report = build_report(ProjectReview.open(save(project, tmp_path / "s.fieldcal")), now=NOW)
    points = parse_control_points(exports.points_csv(report))
    assert points.ids == ("N1", "N2")
    assert points.report.unit == "m"


def test_transform_json_reads_back_to_the_same_transform(tricky):
    text = exports.transform_json(tricky)
    data = json.loads(text)
    assert data["format"] == "fieldcal.transform"
    assert data["units"] == {"length": "mm", "angle": "rad", "scale_difference": "ppm"}
    back = read_transform_json(text)
    d = tricky.docking
    np.testing.assert_array_equal(back.rotation, d.rotation_matrix)
    np.testing.assert_array_equal(back.translation, d.translation)
    assert back.scale == d.scale
    np.testing.assert_allclose(back.covariance, d.covariance, rtol=1e-15)
    for convention in ("position_vector", "coordinate_frame"):
        entry = data["parameters"][convention]
        again = Helmert.from_parameters(
            entry["values"][:3], entry["values"][3:6], entry["values"][6], convention=convention
        )
        np.testing.assert_allclose(again.rotation, d.rotation_matrix, atol=1e-14)
        np.testing.assert_allclose(np.sqrt(np.diag(entry["covariance"])), entry["std"])
    assert data["docking"]["id"] == d.id
    with pytest.raises(InputError, match="not a FieldCal transform"):
        read_transform_json('{"format": "other"}')


def test_proj_string_reads_back_through_helmert_from_proj(tricky):
    back = Helmert.from_proj(exports.proj_string(tricky))
    points = np.array([p.tx for p in tricky.site_points])
    expected = np.array([p.site for p in tricky.site_points])
    np.testing.assert_allclose(back.apply(points), expected, atol=1e-6)


def test_gsi16_reads_back_through_the_control_point_reader(plain, tmp_path):
    path = write_export("gsi", plain, tmp_path / "stakeout.gsi")
    text = path.read_text()
    assert all(line.startswith("*11") for line in text.splitlines())
    points = read_control_points(path)
    assert points.report.format == "GSI-16"
    assert points.ids == ("12", "A-7", "P.3")
    np.testing.assert_allclose(
        points.coordinates, [p.site for p in plain.site_points], atol=0.05 + 1e-9
    )


def test_gsi_refuses_an_id_it_cannot_hold(tricky):
    with pytest.raises(InputError, match="cannot be written as GSI-16"):
        exports.gsi16(tricky)


def test_landxml_is_landxml_1_2_cgpoints_with_every_id(tricky, tmp_path):
    path = write_export("landxml", tricky, tmp_path / "points.xml")
    root = ET.parse(path).getroot()
    assert root.tag == f"{{{exports.LANDXML_NAMESPACE}}}LandXML"
    assert root.get("version") == "1.2"
    metric = root.find("lx:Units/lx:Metric", NS)
    assert metric.get("linearUnit") == "meter"
    assert root.find("lx:Application", NS).get("name") == "FieldCal"
    points = root.findall("lx:CgPoints/lx:CgPoint", NS)
    assert [p.get("name") for p in points] == list(TRICKY)
    for element, p in zip(points, tricky.site_points, strict=True):
        north, east, height = (float(v) * 1000 for v in element.text.split())
        np.testing.assert_allclose([east, north, height], p.site, atol=0.006)


def test_exports_need_an_accepted_docking(tmp_path):
    path = table6_project(tmp_path / "open.fieldcal", accepted=False)
    report = build_report(ProjectReview.open(path), now=NOW)
    for kind in ("csv", "json", "proj", "gsi", "landxml"):
        with pytest.raises(InputError, match="no accepted docking"):
            exports.export_text(kind, report)


def test_an_id_with_a_line_break_is_refused_not_changed(tmp_path):
    project = build_project(np.random.default_rng(13), points=2, postures=2)
    first = next(iter(project.state.points.values()))
    # The Points page cannot type it, a script can: the model keeps what it is given.
    project._update(
        "points",
        records.MeasuredPoint(first.id, "N1\nN9", first.postures, first.estimate),
        "rename",
    )
    accept(project, next(iter(project.state.dockings.values())))
    report = build_report(ProjectReview.open(save(project, tmp_path / "n.fieldcal")), now=NOW)
    for kind in ("csv", "landxml"):
        with pytest.raises(InputError, match="line breaks or control characters"):
            exports.export_text(kind, report)
