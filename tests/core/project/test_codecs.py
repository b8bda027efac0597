"""The generic codec: every kind of field value round-trips; bad content is reported, all of it."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from core.capture.events import SWEEP_EVENT_DTYPE, EventBlock
from core.errors import GeometryError, InputError
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import Transmitter
from core.project import records
from core.project.codecs import (
    PACK_ATTR,
    REGISTRY,
    TAG_ATTR,
    DecodeError,
    Reader,
    Registry,
    WriteOptions,
    Writer,
    escape_key,
)
from core.project.schema import LIBVER
from core.scenes.seed000 import (
    seed000_array,
    seed000_postures,
    seed000_transmitter,
    simulate_angles,
)
from core.station.resection import resect
from tests.core.project.fixtures import assert_same, edit_pack, edit_tag, tag_of


@dataclass(frozen=True, eq=False)
class Box:
    value: object


@dataclass(frozen=True, eq=False)
class Pair:
    left: object
    right: object = None


@dataclass(frozen=True, eq=False)
class Triple:
    a: object
    b: object
    c: object


@dataclass(frozen=True)
class Row:
    name: str
    count: int
    ratio: float
    ok: bool


def registry() -> Registry:
    reg = Registry()
    reg.register(Box, "test.Box")
    reg.register(Pair, "test.Pair")
    reg.register(Row, "test.Row", table=True)
    return reg


def roundtrip(value, reg=None, tmp_path=None, options=None):
    reg = reg or registry()
    with h5py.File("mem.h5", "w", driver="core", backing_store=False, libver=LIBVER) as f:
        Writer(f, reg, options or WriteOptions()).write(f, "x", value)
        reader = Reader(f, reg)
        out = reader.read_member(f, "x")
        assert reader.problems == []
    return out


# ---------------------------------------------------------------------------- values
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(),
)
arrays = st.one_of(
    hnp.arrays(
        st.sampled_from([np.float64, np.float32, np.int64, np.uint8, np.int16, np.bool_]),
        hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=5),
    ),
    hnp.arrays(SWEEP_EVENT_DTYPE, st.integers(0, 8)),
)
rows = st.builds(Row, st.text(), st.integers(-5, 5), st.floats(), st.booleans())
values = st.recursive(
    st.one_of(scalars, arrays),
    lambda children: st.one_of(
        st.tuples(children, children),
        st.lists(children, max_size=4),
        st.lists(children, max_size=4).map(tuple),
        st.dictionaries(st.text(max_size=6), children, max_size=4),
        st.builds(Box, children),
        st.builds(Pair, children, children),
        st.lists(rows, max_size=3).map(tuple),
    ),
    max_leaves=12,
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(values)
def test_any_nesting_of_supported_values_round_trips(value):
    assert_same(Box(value), roundtrip(Box(value)))


@pytest.mark.parametrize(
    "key", ["", ".", "/", "a/b", "_reserved", "%", "%2F", "__", "ünï cödé", "..", "x" * 200]
)
def test_awkward_dict_keys_round_trip(key):
    value = {key: 1.5, "plain": (key, key)}
    assert_same(Box(value), roundtrip(Box(value)))


def test_escaped_keys_are_valid_distinct_hdf5_names():
    keys = ["", ".", "/", "%2F", "%", "_x", "%5Fx", "a", "\x00", "%00"]
    names = [escape_key(k) for k in keys]
    assert len(set(names)) == len(names)
    assert all(n and "/" not in n and n != "." and "\x00" not in n for n in names)


def test_scalar_kinds_are_kept_exactly():
    value = (True, 1, 1.0, "1", None)
    out = roundtrip(Box(value)).value
    assert [type(v) for v in out] == [bool, int, float, str, type(None)]
    assert roundtrip(Box((1, 2))).value == (1, 2)
    assert type(roundtrip(Box((1.0, 2.0))).value[0]) is float
    assert roundtrip(Box(())).value == ()
    assert roundtrip(Box([])).value == []


def test_large_arrays_are_compressed_and_checksummed_small_ones_packed_in_the_header():
    big = np.tile(np.arange(1000.0), 100)  # 800 kB, very compressible
    small = np.eye(3)
    flags = np.array([True, False])
    with h5py.File("mem.h5", "w", driver="core", backing_store=False, libver=LIBVER) as f:
        Writer(f, registry()).write(f, "x", Pair(big, small))
        Writer(f, registry()).write(f, "y", Box([small, Pair(1.5, flags)]))
        Writer(f, registry()).write(f, "z", [small])
        assert tag_of(f["x"]) == {
            "type": "test.Pair",
            "version": 1,
            "fields": {},
            "packed": ["right"],
            "children": ["left"],  # listed, so that a deleted child is noticed (issue 21)
        }
        dset_big = f["x/left"]
        assert dset_big.compression == "gzip"
        assert dset_big.fletcher32
        assert dset_big.shuffle
        assert dset_big.id.get_storage_size() < big.nbytes / 10
        # The pack is a plain HDF5 compound attribute, one member per array, named by path.
        np.testing.assert_array_equal(f["x"].attrs[PACK_ATTR]["right"], small)
        # A record's lists and records are described in its tag, their arrays in its pack:
        # one group with two attributes.
        assert list(f["y"]) == []
        assert sorted(f["y"].attrs) == sorted([TAG_ATTR, PACK_ATTR])
        assert tag_of(f["y"])["inline"] == {
            "value": {
                "container": "list",
                "length": 2,
                "items": {},
                "packed": ["0"],
                "inline": {
                    "1": {
                        "type": "test.Pair",
                        "version": 1,
                        "fields": {"left": 1.5},
                        "packed": ["right"],
                    }
                },
            }
        }
        pack = f["y"].attrs[PACK_ATTR]
        assert pack.dtype.names == ("value/0", "value/1/right")
        np.testing.assert_array_equal(pack["value/1/right"], flags)
        in_list = f["z/0"]  # outside a record: a compact dataset
        assert in_list.id.get_create_plist().get_layout() == h5py.h5d.COMPACT
        reader = Reader(f, registry())
        out = reader.read_member(f, "y")
        np.testing.assert_array_equal(out.value[0], small)
        assert out.value[1].left == 1.5
        assert out.value[1].right.dtype == np.bool_
        np.testing.assert_array_equal(out.value[1].right, flags)


def test_a_full_pack_spills_into_attributes_and_children():
    """Past the object header's budget, a record's own arrays become attributes of their
    own and the values it holds objects of their own: no attribute grows beyond what the
    checksummed header holds (HDF5 would move it to its dense store, which has no checksum),
    and everything reads back."""
    block = np.arange(2000.0)  # 16 000 bytes: two fill the pack's 32 KiB
    reg = registry()
    reg.register(Triple, "test.Triple")
    value = Box((block, block + 1, block + 2, Pair(block + 3, 1), {"k/1": Pair(2, block + 4)}))
    with h5py.File("mem.h5", "w", driver="core", backing_store=False, libver=LIBVER) as f:
        Writer(f, reg).write(f, "x", value)
        Writer(f, reg).write(f, "t", Triple(block, block + 1, block + 2))
        assert "inline" not in tag_of(f["x"])
        assert tag_of(f["x/value"])["container"] == "tuple"
        assert sorted(f["x/value"]) == ["0", "1", "2", "3", "4"]
        assert tag_of(f["x/value/4/k%2F1"])["packed"] == ["right"]
        assert tag_of(f["t"])["packed"] == ["a", "b"]
        assert tag_of(f["t"])["arrays"] == ["c"]
        assert sorted(f["t"].attrs) == sorted([TAG_ATTR, PACK_ATTR, "c"])
        for obj in (f["x"], f["t"], f["x/value/3"]):
            for name in obj.attrs:
                assert obj.attrs.get_id(name).get_storage_size() < 64 * 1024
        reader = Reader(f, reg)
        assert_same(reader.read_member(f, "x"), value)
        assert_same(reader.read_member(f, "t"), Triple(block, block + 1, block + 2))
        assert reader.problems == []


def test_arrays_come_back_read_only():
    out = roundtrip(Box(np.arange(5.0))).value
    with pytest.raises(ValueError, match="read-only"):
        out[0] = 1.0


def test_unregistered_types_and_unstorable_values_are_programming_errors():
    class Unknown:
        pass

    with pytest.raises(TypeError, match="not a registered project type"):
        roundtrip(Box(Unknown()))
    with pytest.raises(TypeError, match="cannot be stored"):
        roundtrip(Box(np.array(["a", "b"])))
    with pytest.raises(TypeError, match="keys must be str"):
        roundtrip(Box({1: 2}))


def test_registration_rules():
    reg = Registry()

    @dataclass
    class Mutable:
        x: int

    with pytest.raises(TypeError, match="frozen"):
        reg.register(Mutable, "t.Mutable")

    @dataclass(frozen=True)
    class NotFlat:
        x: tuple

    with pytest.raises(TypeError, match="str/int/float/bool"):
        reg.register(NotFlat, "t.NotFlat", table=True)
    reg.register(Box, "t.Box")
    with pytest.raises(ValueError, match="already used"):
        reg.register(Pair, "t.Box")
    with pytest.raises(ValueError, match="no upgrade"):
        reg.register(Pair, "t.Pair", 3, upgrades={1: dict})


# ---------------------------------------------------------------------------- the real types
def test_foundation_types_round_trip():
    tx = seed000_transmitter()
    array = seed000_array(position_sigma=0.05)
    pose = seed000_postures()[1]
    rng = np.random.default_rng(3)
    angles = simulate_angles(tx, array, pose, rng, sigma=1e-5)
    angles[2, 1] = np.nan
    result = resect(tx, array, angles, sigma=1e-5, reject_gross_errors=True)
    block = EventBlock(np.zeros(7, SWEEP_EVENT_DTYPE), 8e7, "COM3", {"firmware": "1.2", "n": 3})
    for value in (tx, array, result, block):
        assert_same(value, roundtrip(value, REGISTRY))
    assert roundtrip(array, REGISTRY).warnings == array.warnings


@settings(max_examples=60, deadline=None)
@given(
    phi1=st.floats(0.2, 1.3),
    phi2=st.floats(-1.3, -0.2),
    theta_off=st.floats(-3.0, 3.0),
    delta_z=st.floats(-5.0, 5.0),
    sign=st.sampled_from([1, -1]),
    max_elevation=st.one_of(st.none(), st.floats(0.1, 1.5)),
    name=st.text(max_size=20),
)
def test_any_transmitter_round_trips_and_predicts_the_same(
    phi1, phi2, theta_off, delta_z, sign, max_elevation, name
):
    tx = Transmitter.from_inclinations(
        phi1, phi2, theta_off, delta_z, rotation_sign=sign, max_elevation=max_elevation, name=name
    )
    back = roundtrip(tx, REGISTRY)
    # The file holds the normals bit for bit; Transmitter renormalizes what it is given,
    # which may move the last bit.
    assert_same(tx, back, rtol=4e-16)
    points = np.array([[9000.0, 1000.0, -200.0], [-3000.0, 4000.0, 100.0]])
    np.testing.assert_allclose(
        tx.predict_angles(points, unreachable="nan"),
        back.predict_angles(points, unreachable="nan"),
        rtol=1e-14,
    )


@settings(max_examples=40, deadline=None)
@given(
    hnp.arrays(
        np.float64, st.tuples(st.integers(3, 12), st.just(3)), elements=st.floats(-2000, 2000)
    ),
    st.floats(0, 1),
)
def test_any_valid_receiver_array_round_trips(positions, sigma):
    # Degenerate geometry is refused by the array itself, with a core error (InputError,
    # GeometryError; any other exception fails the test); such examples are not counted.
    try:
        array = ReceiverArray(positions, position_sigma=sigma)
    except (InputError, GeometryError):
        array = None
    assume(array is not None)
    assert_same(array, roundtrip(array, REGISTRY))


def test_model_records_round_trip():
    uncertainty = records.ParameterUncertainty(("a", "b"), [[1.0, 0.5], [0.5, 2.0]])
    settings_ = records.SolveSettings(
        sigma_source="fixed", sigma=2e-5, method="paper", averaging={"min_revolutions": 5}
    )
    metadata = records.Metadata(
        "P", "S", "O", (records.Instrument("total station", "TS", "1"),), "n", "mm", "gon"
    )
    for value in (uncertainty, settings_, metadata):
        assert_same(value, roundtrip(value, REGISTRY))
    assert dict(roundtrip(settings_, REGISTRY).averaging) == {"min_revolutions": 5}


# ---------------------------------------------------------------------------- reading damage
def test_all_problems_of_a_record_are_reported_at_once(tmp_path):
    reg = registry()
    path = tmp_path / "x.h5"
    with h5py.File(path, "w", libver=LIBVER) as f:
        Writer(f, reg).write(f, "x", Pair(Box(1.0), Box((1, 2))))
        assert list(f["x"]) == []  # both records are described in x's tag

        def damage(tag):
            tag["inline"]["left"]["fields"].pop("value")  # a missing field
            tag["inline"]["right"].update(type="test.Nope")  # an unknown type

        edit_tag(f["x"], damage)
    with h5py.File(path, "r") as f:
        reader = Reader(f, reg)
        with pytest.raises(DecodeError):
            reader.read_member(f, "x")
    locations = sorted(p.location for p in reader.problems)
    assert locations == ["/x/left/value", "/x/right"]
    assert "missing" in str(reader.problems[0]) or "missing" in str(reader.problems[1])


def test_invalid_values_are_reported_by_the_record_s_own_validation(tmp_path):
    path = tmp_path / "x.h5"
    tx = seed000_transmitter()
    with h5py.File(path, "w", libver=LIBVER) as f:
        Writer(f).write(f, "tx", tx)
        edit_pack(f["tx"], "normals", np.zeros((2, 3)))
    with h5py.File(path, "r") as f:
        reader = Reader(f)
        with pytest.raises(DecodeError):
            reader.read_member(f, "tx")
    assert len(reader.problems) == 1
    assert "zero vector" in reader.problems[0].message


def test_older_type_versions_are_upgraded_and_newer_ones_refused(tmp_path):
    @dataclass(frozen=True)
    class Reading:
        value_mm: float
        note: str = ""

    old = Registry()
    old.register(Reading, "test.Reading", 1)
    path = tmp_path / "x.h5"
    with h5py.File(path, "w", libver=LIBVER) as f:
        Writer(f, old).write(f, "r", Reading(2.0, "a"))

    @dataclass(frozen=True)
    class ReadingV2:
        value_mm: float
        note: str = ""
        unit_checked: bool = False

    def v1_to_v2(fields):
        return {**fields, "value_mm": fields["value_mm"] * 10.0, "unit_checked": True}

    new = Registry()
    new.register(ReadingV2, "test.Reading", 2, upgrades={1: v1_to_v2})
    with h5py.File(path, "r") as f:
        reader = Reader(f, new)
        assert reader.read_member(f, "r") == ReadingV2(20.0, "a", True)

    with h5py.File(path, "a") as f:
        edit_tag(f["r"], lambda t: t.update(version=3))
    with h5py.File(path, "r") as f:
        reader = Reader(f, new)
        with pytest.raises(DecodeError):
            reader.read_member(f, "r")
    assert "newer" in reader.problems[0].message


def test_fields_added_with_defaults_need_no_upgrade(tmp_path):
    @dataclass(frozen=True)
    class V1:
        a: int

    @dataclass(frozen=True)
    class V1Plus:
        a: int
        b: tuple = field(default=("x",))

    old, new = Registry(), Registry()
    old.register(V1, "test.V")
    new.register(V1Plus, "test.V")
    path = tmp_path / "x.h5"
    with h5py.File(path, "w", libver=LIBVER) as f:
        Writer(f, old).write(f, "v", V1(4))
    with h5py.File(path, "r") as f:
        assert Reader(f, new).read_member(f, "v") == V1Plus(4)


def test_dataclass_fields_listing_matches_registry():
    # Every registered model type stores exactly its init fields.
    for cls in (
        records.Posture,
        records.TransmitterRecord,
        records.ArrayRecord,
        records.MeasuredPoint,
    ):
        spec = REGISTRY.by_class(cls)
        assert spec.fields == tuple(f.name for f in dataclasses.fields(cls) if f.init)
