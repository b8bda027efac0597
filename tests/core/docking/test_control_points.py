"""Control-point import/export: field-file quirks, every bad line reported, round trips."""

import os
import pathlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.docking.control_points import (
    ControlPointSet,
    match,
    parse_control_points,
    read_control_points,
    write_csv,
    write_gsi,
)
from core.docking.estimate import Helmert
from core.errors import InputError

DATA = pathlib.Path(__file__).resolve().parents[2] / "data" / "control_points"
EXAMPLES = pathlib.Path(__file__).resolve().parents[3] / "resources" / "examples"

# The points in the example files: A, B, C and 000 Table 6's RTS points; (E, N, H) in mm.
EXPECTED = {
    "A": (104000.0, 101000.0, 10050.0),
    "B": (124000.0, 95000.0, 10030.0),
    "C": (112000.0, 109500.0, 10110.0),
    "1": (106367.8, 103597.0, 10061.9),
    "2": (106166.7, 105443.3, 10060.8),
    "3": (106156.3, 106285.1, 10071.0),
    "4": (108045.9, 108595.1, 10092.2),
    "5": (109667.7, 107222.4, 10097.9),
    "6": (108026.8, 105480.6, 10086.4),
    "7": (112321.8, 104221.2, 10079.4),
    "8": (122829.8, 93402.2, 10026.6),
    "9": (126278.7, 96203.8, 10097.0),
    "10": (110704.1, 102478.5, 10061.2),
    "11": (110464.1, 105179.0, 10084.5),
}


def assert_expected(points, tolerance=1e-6):
    assert points.ids == tuple(EXPECTED)
    assert np.abs(points.coordinates - np.array(list(EXPECTED.values()))).max() < tolerance


def issues(points):
    return [(i.line, i.severity) for i in points.report.issues]


# ---------------------------------------------------------------- good files
def test_pnez_csv_with_bom_crlf_and_header():
    points = read_control_points(DATA / "pnez_header_bom_crlf.csv")
    assert_expected(points)
    report = points.report
    assert (report.delimiter, report.decimal, report.order, report.unit) == (",", ".", "PNEZ", "m")
    assert report.header_lines == 1
    assert issues(points) == [(1, "note")]
    assert report.assumed == ("unit not stated: metres assumed",)
    assert points.lines[0] == 2


def test_semicolons_decimal_commas_comments_and_a_stated_unit():
    path = DATA / "penz_semicolon_decimal_comma.txt"
    points = read_control_points(path, order="PENZ")
    assert_expected(points)
    assert points.report.decimal == ","
    assert points.report.delimiter == ";"
    assert points.report.unit == "m"  # from "# units: m"
    assert points.report.comment_lines == 2
    assert points.report.blank_lines == 1
    assert points.report.clean
    # Without the order, P, N, E, Z is assumed, and the report says so.
    guessed = read_control_points(path)
    assert "column order not stated: P, N, E, Z assumed" in guessed.report.assumed
    assert np.allclose(guessed.coordinates[:, [1, 0, 2]], points.coordinates)


def test_tab_separated_xyz_in_millimetres_with_codes_from_the_header():
    points = read_control_points(DATA / "pxyz_tab_mm.txt")
    assert_expected(points)
    assert points.report.unit == "mm"
    assert points.report.order == "PXYZD"
    assert set(points.codes) == {"prism"}


def test_gsi8_with_code_and_measurement_blocks():
    points = read_control_points(DATA / "gsi8.gsi")
    assert points.ids == ("A", "B", "C", "1", "2")
    assert np.allclose(points.coordinates[:3], [EXPECTED[k] for k in "ABC"])
    assert np.allclose(points.coordinates[3], [106368.0, 103597.0, 10062.0])
    assert points.report.format == "GSI-8"
    assert points.report.unit == "m (1 mm)"
    assert issues(points) == [(1, "note"), (5, "note")]
    assert "measurement block" in points.report.issues[1].reason


def test_gsi16_units_codes_and_signs():
    points = read_control_points(DATA / "gsi16.gsi")
    assert points.ids == ("A", "B", "P1", "P-2")
    assert np.allclose(points.coordinates[0], EXPECTED["A"])  # unit 6: 0.1 mm
    assert np.allclose(points.coordinates[1], EXPECTED["B"])  # unit 8: 0.01 mm
    assert np.allclose(points.coordinates[2], np.array([348976, 339885, 33012]) * 0.3048)
    assert points.codes[2] == "NAIL"
    assert np.allclose(points.coordinates[3], [-1234.5, 0.0, -1.0])
    assert points.report.clean


def test_examples_in_resources_import_cleanly():
    files = sorted(EXAMPLES.glob("control_points*"))
    assert {f.suffix for f in files} >= {".csv", ".txt", ".gsi"}
    for f in files:
        points = read_control_points(f)
        assert not points.report.errors, f
        assert len(points) == 14, f
        assert np.abs(points.coordinates - np.array(list(EXPECTED.values()))).max() <= 0.5


# ---------------------------------------------------------------- bad files
def test_a_mostly_fine_file_imports_its_good_lines_and_reports_each_bad_one():
    points = read_control_points(DATA / "malformed.csv")
    assert points.ids == ("A", "B", "C", "4", "5", "8")
    assert np.allclose(points.point("5"), [109667.7, 107222.4, 10097.9])  # the first is kept
    found = {i.line: (i.severity, i.reason) for i in points.report.issues}
    expected = {
        1: ("note", "header"),
        7: ("error", "East is missing"),
        8: ("error", "East 'abc' is not a number"),
        9: ("error", "2 field(s) where 4"),
        11: ("warning", "repeats line 10"),
        13: ("error", "duplicate point ID 5 (first on line 12), 100.0 mm"),
        14: ("error", "unreadable characters"),
        15: ("error", "not a number"),
        16: ("error", "no point ID"),
        18: ("error", "height is missing"),
    }
    assert set(found) == set(expected)
    for line, (severity, text) in expected.items():
        assert found[line][0] == severity
        assert text in found[line][1], (line, found[line])
    # Every line of the file is accounted for: points, issues, blank and comment lines.
    report = points.report
    accounted = len(points) + len(report.issues) + report.blank_lines + report.comment_lines
    assert accounted == report.lines  # each line is a point, an issue, blank or a comment


def test_malformed_gsi_lines_are_reported_with_reasons():
    points = read_control_points(DATA / "gsi_malformed.gsi")
    assert points.ids == ("A", "F")
    reasons = {i.line: i.reason for i in points.report.errors}
    assert "has 22 characters" in reasons[2]
    assert "unit code '2'" in reasons[3]
    assert "no height" in reasons[4]
    assert "without a point ID" in reasons[5]
    assert "is not a number" in reasons[6]
    assert "duplicate point ID A" in reasons[7]
    assert "not a GSI block" in reasons[9]


@pytest.mark.parametrize(
    ("name", "message"),
    [("garbage.bin", "not a text file"), ("empty.csv", "empty"), ("only_header.csv", "header")],
)
def test_files_without_any_point_raise_a_clear_error(name, message):
    with pytest.raises(InputError, match=message) as info:
        read_control_points(DATA / name)
    assert info.value.hint


def test_missing_file_and_bad_options():
    with pytest.raises(InputError, match="Cannot read"):
        read_control_points(DATA / "no_such_file.csv")
    text = "1,2,3,4\n"
    with pytest.raises(InputError, match="column order"):
        parse_control_points(text, order="PQRS")
    with pytest.raises(InputError, match="Unknown unit"):
        parse_control_points(text, unit="furlong")
    with pytest.raises(InputError, match="delimiter"):
        parse_control_points(text, delimiter=":")
    with pytest.raises(InputError, match="format"):
        parse_control_points(text, format="dxf")


# ---------------------------------------------------------------- field quirks
def test_utf16_cp1252_thousands_separators_and_unit_suffixes():
    text = "P;E;N;H\r\n1;106,367.8;103'597.0;10,061.9\r\n"
    points = parse_control_points(text.encode("utf-16"), unit="mm")
    assert np.allclose(points.coordinates, [[106367.8, 103597.0, 10061.9]])
    german = "Punkt;Rechtswert;Hochwert;Höhe\n7;1.234,567;2.345,678;12,5\n".encode("cp1252")
    points = parse_control_points(german)
    assert points.report.decimal == ","
    assert np.allclose(points.coordinates, [[1234567.0, 2345678.0, 12500.0]])
    mixed = "P,E,N,Z\n1,12.5m,3000mm,1.0\n2,13.5,4.0,1.0\n"
    points = parse_control_points(mixed)
    assert np.allclose(points.coordinates, [[12500.0, 3000.0, 1000.0], [13500, 4000, 1000]])
    assert [i.severity for i in points.report.issues] == ["note", "warning"]
    assert "mixed units" in points.report.issues[1].reason


def test_unit_from_a_comment_and_implausible_magnitudes():
    points = parse_control_points("# units: mm\n1 100.0 200.0 3.0\n2 110 210 3\n")
    assert points.report.unit == "mm"
    assert points.report.delimiter == " "
    assert np.allclose(points.coordinates[0], [200.0, 100.0, 3.0])
    huge = parse_control_points("1,106367800,103597000,10061900\n", order="PENZ")
    assert huge.report.warnings
    assert "millimetres read as metres" in huge.report.warnings[0].reason


def test_a_decimal_comma_in_a_decimal_point_file_is_reported():
    points = parse_control_points("1,2.5,3.5,4.5\n2;2,5;3,5;4,5\n3,1.5,1.5,1.5\n")
    assert points.ids == ("1", "3")
    assert points.report.errors[0].line == 2


# ---------------------------------------------------------------- export and round trips
ids_strategy = st.text(
    alphabet="ABCDEFGHJKLMNPQRSTUVWXYZ123456789-_.", min_size=1, max_size=8
).filter(lambda s: not s.startswith("0"))


@settings(max_examples=60, deadline=None)
@given(
    st.lists(ids_strategy, min_size=1, max_size=12, unique=True),
    st.integers(0, 2**32 - 1),
    st.sampled_from(["PNEZ", "PENZ", "PXYZ"]),
    st.sampled_from([("m", 1e-4), ("mm", 0.1)]),
)
def test_csv_round_trip(ids, seed, order, unit_and_step):
    unit, step = unit_and_step
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-5e8, 5e8, (len(ids), 3))
    points = ControlPointSet(tuple(ids), xyz, codes=tuple(f"c{k}" for k in range(len(ids))))
    text = write_csv(points, order=order, unit=unit)
    back = parse_control_points(text)
    assert back.ids == points.ids
    assert back.codes == points.codes
    assert np.abs(back.coordinates - xyz).max() <= step * 1000 / 2 * (1 if unit == "m" else 1e-3)
    assert back.report.clean
    assert back.report.order.removesuffix("D") == order


@settings(max_examples=60, deadline=None)
@given(
    st.lists(ids_strategy, min_size=1, max_size=12, unique=True),
    st.integers(0, 2**32 - 1),
    st.sampled_from([(16, 1.0), (16, 0.1), (16, 0.01), (8, 1.0)]),
)
def test_gsi_round_trip(ids, seed, format_and_resolution):
    word_length, resolution = format_and_resolution
    rng = np.random.default_rng(seed)
    limit = 9e7 * resolution if word_length == 8 else 1e9
    xyz = rng.uniform(-limit, limit, (len(ids), 3))
    points = ControlPointSet(tuple(ids), xyz)
    text = write_gsi(points, word_length=word_length, resolution_mm=resolution)
    assert text.endswith(" \r\n")
    back = parse_control_points(text)
    assert back.report.format == f"GSI-{word_length}"
    assert back.ids == points.ids
    assert np.abs(back.coordinates - xyz).max() <= resolution / 2 + 1e-9 * limit / 1e8


def test_written_files_in_the_known_layouts(tmp_path):
    points = ControlPointSet(
        ("A1", "7"), [[104000.0, 101000.0, 10050.0], [-1.2, 2.0, -3.46]], codes=("pin", "")
    )
    csv_text = write_csv(points, tmp_path / "out.csv")
    # IDs and codes are quoted, so that any ID reads back as it was (issue 21).
    assert csv_text.splitlines() == [
        "P,N [m],E [m],Z [m],Code",
        '"A1",101.0000,104.0000,10.0500,"pin"',
        '"7",0.0020,-0.0012,-0.0035,""',
    ]
    assert (tmp_path / "out.csv").read_bytes().count(b"\r\n") == 3
    gsi_text = write_gsi(points, tmp_path / "out.gsi")
    assert gsi_text.splitlines()[0] == (
        "*110001+00000000000000A1 81..00+0000000000104000 82..00+0000000000101000 "
        "83..00+0000000000010050 71....+0000000000000pin "
    )
    assert gsi_text.splitlines()[1].startswith("*110002+0000000000000007 81..00-0000000000000001")
    gsi8 = write_gsi(points, word_length=8, resolution_mm=0.1)
    assert gsi8.splitlines()[0].startswith("110001+000000A1 81..06+01040000 ")


def test_gsi_export_refuses_what_gsi_cannot_hold():
    with pytest.raises(InputError, match="without blanks"):
        write_gsi(ControlPointSet(("A 1",), [[0.0, 0, 0]]))
    with pytest.raises(InputError, match="1 to 8"):
        write_gsi(ControlPointSet(("ABCDEFGHI",), [[0.0, 0, 0]]), word_length=8)
    with pytest.raises(InputError, match="does not fit"):
        write_gsi(ControlPointSet(("A",), [[1e9, 0, 0]]), word_length=8)
    with pytest.raises(InputError, match="resolution"):
        write_gsi(ControlPointSet(("A",), [[1.0, 0, 0]]), resolution_mm=0.5)


# ---------------------------------------------------------------- sets and matching
def test_matching_by_id_with_gsi_zero_padding():
    tx = ControlPointSet(("0012", "A", "B", "x9"), np.arange(12.0).reshape(4, 3), frame="tx")
    site = ControlPointSet(("B", "12", "a", "C"), np.arange(12.0).reshape(4, 3) + 100)
    m = match(tx, site)
    assert m.ids == ("0012", "A", "B")
    assert m.renamed == (("0012", "12"), ("A", "a"))
    assert m.only_in_first == ("x9",)
    assert m.only_in_second == ("C",)
    assert np.allclose(m.second, site.coordinates[[1, 2, 0]])
    assert np.allclose(m.first, tx.coordinates[:3])


def test_point_sets_validate_and_transform_with_covariance():
    with pytest.raises(InputError, match="Duplicate"):
        ControlPointSet(("A", "A"), np.zeros((2, 3)))
    with pytest.raises(InputError, match="NaN"):
        ControlPointSet(("A",), [[np.nan, 0, 0]])
    with pytest.raises(InputError, match="No control point"):
        ControlPointSet(("A",), [[0.0, 0, 0]]).point("B")
    cov = np.broadcast_to(np.diag([1.0, 4.0, 9.0]), (2, 3, 3))
    pts = ControlPointSet(("A", "B"), [[1000.0, 0, 0], [0, 1000.0, 0]], frame="tx", covariance=cov)
    h = Helmert.from_parameters(
        [10.0, 20.0, 30.0], [0, 0, np.pi / 2], 0, convention="position_vector"
    )
    moved = pts.transformed(h)
    assert moved.frame == "site"
    assert np.allclose(moved.coordinates, h.apply(pts.coordinates))
    assert np.allclose(moved.covariance[0], np.diag([4.0, 1.0, 9.0]))  # axes turned by 90°
    assert moved.subset(["B"]).ids == ("B",)


# ---------------------------------------------------------------- faults at the edges (issue 21)
# Printable IDs of any kind: comment marks, quotes, every delimiter, blanks, other scripts.
# Line and paragraph separators and control characters are not printable; the import
# refuses U+FFFD (the mark of undecodable bytes) as unreadable.
any_printable_id = st.text(
    alphabet=st.characters(
        blacklist_categories=("Cc", "Cs", "Co", "Cn", "Zl", "Zp"), blacklist_characters="\ufffd"
    ),
    min_size=1,
    max_size=10,
).filter(lambda s: s.strip() != "")
edge_ids = st.sampled_from(
    ["#1", "//2", "!3", "%4", '"q"', "a,b", "a;b", "a b", " x ", "'", '"', "P", "N [m]", "1,5"]
)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.one_of(any_printable_id, edge_ids), min_size=1, max_size=8),
    st.sampled_from([",", ";", "\t", " ", "|"]),
    st.sampled_from(["PNEZ", "PENZ", "PXYZ"]),
    st.booleans(),
)
def test_every_printable_id_round_trips_exactly(ids, delimiter, order, with_codes):
    ids = list(dict.fromkeys(i.strip() for i in ids))  # a set holds stripped, unique IDs
    xyz = np.arange(len(ids) * 3, dtype=float).reshape(-1, 3) * 1234.5 + 0.5
    codes = tuple(f"#c {k};" for k in range(len(ids))) if with_codes else ()
    points = ControlPointSet(tuple(ids), xyz, codes=codes)
    text = write_csv(points, order=order, delimiter=delimiter)
    back = parse_control_points(text, format="csv", delimiter=delimiter)
    assert back.ids == points.ids
    assert back.codes == points.codes
    assert np.allclose(back.coordinates, xyz, atol=0.05)
    assert not back.report.errors
    assert back.report.comment_lines == 0


def test_ids_that_look_like_comments_or_quotes_are_not_lost():
    points = ControlPointSet(("#1", "//2", "!3", "%4", '"q"'), np.ones((5, 3)) * 1000.0)
    back = parse_control_points(write_csv(points))
    assert back.ids == points.ids
    assert back.report.clean


def test_a_decimal_comma_split_by_the_commas_of_the_file_is_an_error_with_its_line():
    text = "A,1.5,5.25,104.0\nB,1,5,104.0,10.05\nC,2.5,6.5,105.0\n"
    points = parse_control_points(text)
    assert points.ids == ("A", "C")
    (error,) = points.report.errors
    assert error.line == 2
    assert "'1,5' may be one number with a decimal comma" in error.reason
    # With only such lines, nothing is imported, and the line is named.
    with pytest.raises(InputError, match="line 1: '1,5' may be one number"):
        parse_control_points("A,1,5,104.0,10.05\n")
    # A code after decimal-point coordinates is no decimal comma.
    fine = parse_control_points("A,1.0,5.0,104.0,10\n")
    assert fine.codes == ("10",)
    assert fine.report.clean


def test_a_line_with_more_fields_than_its_columns_is_reported():
    points = parse_control_points("P,N,E,Z,Code\nA,1.5,2.5,3.5,pin\nB,1.5,2.5,3.5,pin,red,7\n")
    assert points.ids == ("A", "B")
    (warning,) = points.report.warnings
    assert warning.line == 3
    assert "2 more field(s) than P, N, E, Z and a code" in warning.reason
    assert points.codes == ("pin", "pin,red,7")


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no named pipes here")
def test_a_pipe_is_refused_before_it_is_opened(tmp_path):
    fifo = tmp_path / "points.csv"
    os.mkfifo(fifo)  # opening it for reading would block until a writer comes: never
    with pytest.raises(InputError, match="pipe"):
        read_control_points(fifo)
    with pytest.raises(InputError, match="folder"):
        read_control_points(tmp_path)
    if pathlib.Path("/dev/zero").exists():
        with pytest.raises(InputError, match="device"):
            read_control_points("/dev/zero")  # a device that never ends


def test_a_file_over_50_mb_is_refused_unread(tmp_path):
    big = tmp_path / "scan.csv"
    with open(big, "wb") as f:
        f.truncate(50 * 1024 * 1024 + 1)
    with pytest.raises(InputError, match="larger than 50 MB"):
        read_control_points(big)


def test_a_field_over_128_kb_is_an_input_error_with_its_line_number(tmp_path):
    path = tmp_path / "points.csv"
    path.write_text("A,1.0,2.0,3.0\nB,1.0,2.0,3.0," + "x" * 200_000 + "\n", encoding="utf-8")
    with pytest.raises(InputError, match=r"Line 2 of points\.csv is 200,014 characters"):
        read_control_points(path)
    # One quoted field that never closes is one field of the whole rest of the file.
    with pytest.raises(InputError, match="Line 2"):
        parse_control_points('A,1.0,2.0,3.0\n"B' + "y" * 140_000 + ",1,2,3\n")


def test_duplicate_ids_of_a_large_set_are_found_and_named():
    ids = (*(f"P{k}" for k in range(50_000)), "P17", "P4242")
    with pytest.raises(InputError, match="Duplicate point IDs: P17, P4242"):
        ControlPointSet(ids, np.zeros((len(ids), 3)))
    points = ControlPointSet(ids[:50_000], np.zeros((50_000, 3)))
    assert points.index("P49999") == 49_999
    assert "P0" in points
    assert "Q" not in points
