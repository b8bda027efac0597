"""Known distances read from text: layouts, units, names, and every bad line reported."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.errors import InputError
from core.network import network_problem
from core.network.frames import (
    distances_from_geometry,
    parse_known_distances,
    read_known_distances,
)
from core.network.model import DEFAULT_DISTANCE_SIGMA
from core.scenes import seed001 as sc

NAMES = ("R1", "R2", "R3", "R4", "R5", "R6")


def test_table_i_distances_round_trip_into_a_problem():
    lines = ["from,to,distance [mm],sigma [mm]"]
    lines += [f"R{i},R{j},{d:.2f},0.02" for (i, j), d in sc.TABLE_I_DISTANCES.items()]
    result = parse_known_distances("\n".join(lines), NAMES, source="frame.csv")
    assert len(result.distances) == 15
    assert result.report.clean
    assert result.report.unit == "mm"
    first = result.distances[0]
    assert (first.first, first.second, first.distance, first.sigma) == (0, 1, 400.0, 0.02)
    assert result.pairs[4] == ("R1", "R6")
    stations = sc.table_i_stations()
    problem = network_problem(
        [s.transmitter for s in stations],
        sc.observe(stations, sc.table_i_frame()),
        distances=result.distances,
        internal="none",
        receiver_names=NAMES,
    )
    assert len(problem.distances) == 15


def test_distances_from_geometry_reproduce_table_i_and_their_sigma():
    frame = sc.table_i_frame()
    exact = distances_from_geometry(frame)
    printed = sc.TABLE_I_DISTANCES
    assert len(exact) == len(printed) == 15
    for c in exact:
        # Table I prints the distances to 0.01 mm.
        assert c.distance == pytest.approx(printed[(c.first + 1, c.second + 1)], abs=0.005)
        assert c.sigma == DEFAULT_DISTANCE_SIGMA
    # σ_d = √2 σ: by Monte Carlo over the measured coordinates.
    rng = np.random.default_rng(4)
    sigma = 0.05
    noisy = frame + sigma * rng.standard_normal((20000, *frame.shape))
    d = np.linalg.norm(noisy[:, 0] - noisy[:, 5], axis=1)
    (first,) = [c for c in distances_from_geometry(frame, sigma) if (c.first, c.second) == (0, 5)]
    assert first.sigma == pytest.approx(np.std(d), rel=0.03)
    with pytest.raises(InputError):
        distances_from_geometry(frame[:1])
    with pytest.raises(InputError, match="share one position"):
        distances_from_geometry(np.vstack([frame, frame[:1]]))


def test_semicolons_decimal_commas_metres_and_default_sigma():
    text = "# units: m\nR1;R2;0,4\nR3;R4;0,40025\n"
    result = parse_known_distances(text, NAMES)
    assert result.report.delimiter == ";"
    assert result.report.decimal == ","
    np.testing.assert_allclose([d.distance for d in result.distances], [400.0, 400.25])
    assert all(d.sigma == DEFAULT_DISTANCE_SIGMA for d in result.distances)
    assert result.report.assumed == ()


def test_unit_not_stated_is_mm_and_said_so():
    result = parse_known_distances("R1 R2 400\nR2 R3 500.5\n", NAMES)
    assert result.report.delimiter == " "
    assert result.distances[1].distance == 500.5
    assert "millimetres assumed" in result.summary()


def test_explicit_unit_overrides_the_header():
    result = parse_known_distances("a,b,d [mm]\nR1,R2,0.4\n", NAMES, unit="m")
    assert result.distances[0].distance == pytest.approx(400.0)


def test_names_match_without_case_and_leading_zeros():
    result = parse_known_distances("r01,R002,400\n", NAMES)
    assert result.pairs == (("R1", "R2"),)


def test_every_bad_line_is_reported_and_the_good_ones_imported():
    text = "\n".join(
        [
            "R1,R2,400",  # 1 good
            "R1,R9,300",  # 2 unknown receiver
            "R3,R3,100",  # 3 itself
            "R2,R1,401",  # 4 the same pair again
            "R4,R5,-5",  # 5 not positive
            "R4,R5,abc",  # 6 not a number
            "R5,R6",  # 7 too few fields
            "R5,R6,400,0",  # 8 sigma not positive
            "R5,R6,400,0.01,extra",  # 9 too many fields
            "R5,R6,400.5,0.05",  # 10 good
        ]
    )
    result = parse_known_distances(text, NAMES, source="bars.csv")
    assert result.pairs == (("R1", "R2"), ("R5", "R6"))
    reasons = {i.line: i.reason for i in result.report.errors}
    assert sorted(reasons) == [2, 3, 4, 5, 6, 7, 8, 9]
    assert "no receiver is called R9" in reasons[2]
    assert "to itself" in reasons[3]
    assert "already given on line 1" in reasons[4]
    assert "not positive" in reasons[5]
    assert "not a number" in reasons[6]
    assert "3 (from, to, distance)" in reasons[7]
    assert "sigma" in reasons[8]
    assert "optional σ" in reasons[9]
    assert result.summary() == (
        "2 distance(s) imported from bars.csv (text, comma-separated), 8 line(s) not imported, "
        "unit not stated: millimetres assumed."
    )


@pytest.mark.parametrize(
    "content",
    [b"", b"\x00\x01\x02\xff" * 50, "only,a,header\n", "R1,R9,400\nR7,R8,300\n"],
)
def test_files_without_one_good_distance_are_refused_with_the_reasons(content):
    with pytest.raises(InputError) as caught:
        parse_known_distances(content, NAMES, source="x.csv")
    message, hint = caught.value.message, caught.value.hint
    assert "No known distance could be read" in message or "not a text file" in message
    assert "x.csv" in message
    assert "R1, R2, 400.00" in hint or "distances (CSV or TXT" in hint


def test_missing_file_and_unknown_unit(tmp_path):
    with pytest.raises(InputError, match="Cannot read"):
        read_known_distances(tmp_path / "nothing.csv", NAMES)
    with pytest.raises(InputError, match="Unknown unit"):
        parse_known_distances("R1,R2,4", NAMES, unit="furlong")
    path = tmp_path / "bars.txt"
    path.write_text("R1\tR2\t400.125\n", encoding="utf-8")
    assert read_known_distances(path, NAMES).report.source == "bars.txt"


@settings(max_examples=60, deadline=None)
@given(
    rows=st.lists(
        st.tuples(
            st.integers(0, 5),
            st.integers(0, 5),
            st.floats(1.0, 1e5, allow_nan=False),
            st.floats(1e-4, 10.0),
        ),
        min_size=1,
        max_size=12,
    ),
    delimiter=st.sampled_from([",", ";", "\t", " "]),
)
def test_written_distances_read_back(rows, delimiter):
    kept, seen = [], set()
    for i, j, d, s in rows:
        if i != j and frozenset((i, j)) not in seen:
            seen.add(frozenset((i, j)))
            kept.append((i, j, d, s))
    text = "\n".join(delimiter.join([NAMES[i], NAMES[j], repr(d), repr(s)]) for i, j, d, s in rows)
    if not kept:
        with pytest.raises(InputError):
            parse_known_distances(text, NAMES)
        return
    result = parse_known_distances(text, NAMES)
    got = [(c.first, c.second, c.distance, c.sigma) for c in result.distances]
    assert got == kept
