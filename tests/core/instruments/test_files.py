"""Instrument definition files: the shipped examples, round trips, and readable errors."""

import json
import math
import pathlib

import numpy as np
import pytest

from core.errors import InputError
from core.instruments.files import (
    TransmitterFile,
    array_from_csv,
    array_to_csv,
    read_array_file,
    read_transmitter_file,
    transmitter_from_dict,
    write_transmitter_file,
)
from core.instruments.transmitter import Transmitter
from core.scenes.seed000 import seed000_array, seed000_transmitter

RESOURCES = pathlib.Path(__file__).resolve().parents[3] / "resources" / "instruments"


def test_shipped_seed000_files_match_the_paper_tables():
    info = read_transmitter_file(RESOURCES / "seed000_transmitter.fctx.json")
    np.testing.assert_allclose(info.transmitter.normals, seed000_transmitter().normals, atol=1e-12)
    np.testing.assert_allclose(info.transmitter.offsets, seed000_transmitter().offsets)
    array = read_array_file(RESOURCES / "seed000_array.csv")
    np.testing.assert_allclose(array.positions, seed000_array().positions)
    assert array.names == seed000_array().names


def test_shipped_001_and_003_files_use_their_parametrizations():
    t001 = read_transmitter_file(RESOURCES / "seed001_transmitter.fctx.json").transmitter
    ref = Transmitter.from_inclinations(math.pi / 4, -math.pi / 4, -math.pi / 2, 0.1)
    np.testing.assert_allclose(t001.normals, ref.normals, atol=1e-15)
    t003 = read_transmitter_file(RESOURCES / "seed003_transmitter.fctx.json").transmitter
    assert t003.rotation_sign == -1
    np.testing.assert_allclose(np.degrees(t003.elevation_limits()), [30, 30], atol=1e-9)


def test_round_trip_writes_every_parametrization(tmp_path):
    tx = Transmitter.from_inclinations(0.8, -0.7, -1.6, 0.05, name="SN 1234")
    path = tmp_path / "t.fctx.json"
    write_transmitter_file(path, TransmitterFile(tx, model="X", uncertainty={"angle_arcsec": 0.2}))
    data = json.loads(path.read_text())
    assert "normals" in data
    assert "inclinations_deg" in data
    assert "alphas_deg" not in data  # Δz ≠ 0: 003's planes through the origin cannot hold it
    back = read_transmitter_file(path)
    np.testing.assert_allclose(back.transmitter.normals, tx.normals, atol=1e-15)
    np.testing.assert_allclose(back.transmitter.offsets, tx.offsets, atol=1e-15)
    assert back.serial == "SN 1234"
    assert back.uncertainty == {"angle_arcsec": 0.2}
    # The inclinations written beside the normals describe the same instrument.
    inc = data["inclinations_deg"]
    again = transmitter_from_dict({**data, "parametrization": "inclinations"}, path)
    np.testing.assert_allclose(again.transmitter.normals, tx.normals, atol=1e-12)
    assert inc["phi1"] == pytest.approx(math.degrees(0.8))


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "not valid JSON"),
        ('{"format": "something-else"}', "not a FieldCal transmitter file"),
        (
            '{"format": "fieldcal-transmitter", "parametrization": "polar"}',
            "unknown parametrization",
        ),
        (
            '{"format": "fieldcal-transmitter", "normals": [[0, -0.4, 0.9]]}',
            "two 3-vectors",
        ),
        (
            '{"format": "fieldcal-transmitter", "parametrization": "inclinations",'
            ' "inclinations_deg": {"phi1": 45, "phi2": "x", "theta_off": -90}}',
            "phi2",
        ),
        (
            '{"format": "fieldcal-transmitter", "normals": [[0, -0.6, 0.8], [0, -0.6, 0.8]]}',
            "parallel",
        ),
    ],
)
def test_bad_transmitter_files_say_what_is_wrong(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(InputError, match=message) as info:
        read_transmitter_file(path)
    assert "bad.json" in str(info.value)


def test_array_csv_variants_and_errors():
    array = array_from_csv("a;1;2;3\nb;4,5;6;7\n# comment\n\nc;0;10;-5\n")
    assert array.names == ("a", "b", "c")
    assert array.positions[1, 0] == pytest.approx(4.5)
    with pytest.raises(InputError, match="line 2: x, y, z must be numbers"):
        array_from_csv("name,x,y,z\nP0,1,2,zz\nP1,3,4,5\nP2,0,9,1\n")
    with pytest.raises(InputError, match="line 1: expected name, x, y, z"):
        array_from_csv("P0,1,2\n")
    with pytest.raises(InputError, match="one line"):
        array_from_csv("a,0,0,1\nb,0,0,2\nc,0,0,3\n")


def test_array_csv_round_trip():
    array = seed000_array()
    back = array_from_csv(array_to_csv(array))
    np.testing.assert_allclose(back.positions, array.positions)
    assert back.names == array.names
