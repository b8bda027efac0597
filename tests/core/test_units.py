"""Units for people: formatting and parsing round trips."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from core.errors import InputError
from core.units import (
    DisplayUnits,
    format_angle,
    format_length,
    format_length_with_sigma,
    parse_angle,
    parse_length,
)


def test_formats_say_their_unit():
    assert format_length(9558.64) == "9558.6 mm"
    assert format_length(9558.64, "m") == "9.5586 m"
    assert format_length(-0.04) == "0.0 mm"  # no "−0.0" in deviation columns
    assert format_length(-2.5) == "−2.5 mm"
    assert format_angle(math.pi / 4) == "45.00000°"
    assert format_angle(math.pi / 4, "gon") == "50.00000 gon"
    assert format_angle(math.radians(1 / 3600), "arcsec") == "1.0″"
    assert format_length_with_sigma(9558.64, 0.93) == "9558.6 ± 0.9 mm"
    assert format_length_with_sigma(9558.64, 0.0234, "m", 4) == "9.5586 m ± 0.02 mm"
    assert format_length(float("nan")) == "— mm"


@pytest.mark.parametrize(
    ("text", "mm"),
    [
        ("12.5", 12.5),
        ("12,5 mm", 12.5),
        ("0.0125 m", 12.5),
        (" -3 mm ", -3.0),
        ("−3", -3.0),
        ("1e3 mm", 1000.0),
        ("2 metre", 2000.0),
    ],
)
def test_parse_length(text, mm):
    assert parse_length(text) == pytest.approx(mm)


@pytest.mark.parametrize(
    ("text", "rad"),
    [
        ("45", math.pi / 4),
        ("45°", math.pi / 4),
        ("50 gon", math.pi / 4),
        ("3600″", math.radians(1)),
        ('3600"', math.radians(1)),
        ("0.5 rad", 0.5),
        ("-45 deg", -math.pi / 4),
    ],
)
def test_parse_angle(text, rad):
    assert parse_angle(text) == pytest.approx(rad)


def test_parse_with_default_units():
    assert parse_length("9.5", default_unit="m") == pytest.approx(9500.0)
    assert parse_angle("100", default_unit="gon") == pytest.approx(math.pi / 2)


@pytest.mark.parametrize(
    ("parse", "text"),
    [
        (parse_length, ""),
        (parse_length, "abc"),
        (parse_length, "12 km"),
        (parse_length, "12..5"),
        (parse_length, "nan"),
        (parse_angle, "45 furlongs"),
        (parse_angle, "1/2"),
    ],
)
def test_bad_input_is_explained(parse, text):
    with pytest.raises(InputError) as info:
        parse(text)
    assert info.value.message
    assert info.value.hint


@given(st.floats(-1e6, 1e6), st.sampled_from(["mm", "m"]))
def test_length_round_trip(value, unit):
    text = format_length(value, unit, decimals=9)
    assert parse_length(text.replace("−", "-")) == pytest.approx(value, abs=1e-5)


@given(st.floats(-10, 10), st.sampled_from(["deg", "gon", "arcsec"]))
def test_angle_round_trip(value, unit):
    text = format_angle(value, unit, decimals=9)
    assert parse_angle(text) == pytest.approx(value, abs=1e-9)


def test_display_units_validate():
    DisplayUnits("m", "gon")
    with pytest.raises(InputError):
        DisplayUnits("ft", "deg")
    with pytest.raises(InputError):
        DisplayUnits("mm", "rad")
