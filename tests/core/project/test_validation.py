"""Files changed by other HDF5 tools (issue 21, finding 5): every record's tags, types, shapes
and finiteness are checked at open; missing children are problems, not defaults; salvage
mode opens what it can and lists what it could not."""

from __future__ import annotations

import json
import shutil

import h5py
import numpy as np
import pytest

from core.project import store
from core.project.codecs import PACK_ATTR, TAG_ATTR
from core.project.errors import CorruptProjectError
from tests.core.project.fixtures import build_project, edit_pack, edit_tag


@pytest.fixture(scope="module")
def original(tmp_path_factory):
    """A small saved project: one point of one posture, a probe calibration of four, a
    docking and a network calibration."""
    path = tmp_path_factory.mktemp("validation") / "original.fieldcal"
    project = build_project(np.random.default_rng(21), points=1, postures=1)
    store.write_project_file(project.snapshot(), path)
    return path


@pytest.fixture
def damaged(original, tmp_path):
    """A copy of the original, to be edited with h5py like another program would."""
    path = tmp_path / "edited.fieldcal"
    shutil.copy(original, path)
    return path


def problems_of(path) -> list[str]:
    return [str(p) for p in store.read_project_file(path).errors]


def first(path, kind: str) -> str:
    """The HDF5 path of the first object whose tag names ``kind`` (type or container)."""
    found = []
    with h5py.File(path, "r") as f:

        def visit(name, obj):
            text = obj.attrs.get(TAG_ATTR)
            if text is not None and not found:
                tag = json.loads(text.decode("utf-8"))
                if kind in (tag.get("type"), tag.get("container")):
                    found.append(name)

        f.visititems(visit)
    assert found, kind
    return found[0]


def test_the_original_is_clean(original):
    assert problems_of(original) == []


def test_a_deleted_tag_of_an_events_dataset_is_a_problem_not_an_attribute_error(damaged):
    events = first(damaged, "fieldcal.RawEvents")
    with h5py.File(damaged, "r+") as f:
        del f[events].attrs[TAG_ATTR]
    found = problems_of(damaged)
    assert any("where a RawEvents" in p for p in found), found
    with pytest.raises(CorruptProjectError, match="damaged"):
        store.open_project(damaged)
    # Salvage: opens what it can, lists what it could not.
    with store.open_project(damaged, read_only=True, allow_problems=True) as document:
        assert document.problems
        assert any("RawEvents" in str(p) for p in document.problems)
        state = document.project.state
        assert state.raw_event_blocks() is not None  # no AttributeError
        assert state.transmitters  # the rest was read
        assert state.control_points


@pytest.mark.parametrize(
    ("kind", "child"),
    [
        ("fieldcal.NetworkRecord", "calibration"),  # was: calibration silently None
        ("fieldcal.NetworkProblem", "distances"),  # was: the scale bars vanished
    ],
)
def test_a_deleted_optional_child_is_a_problem_not_a_default(damaged, kind, child):
    owner = first(damaged, kind)
    with h5py.File(damaged, "r+") as f:
        del f[f"{owner}/{child}"]
    found = problems_of(damaged)
    assert f"/{owner}/{child}: is missing" in found


@pytest.mark.parametrize("where", ["instruments", "log/detail", "instruments/serial"])
def test_a_deleted_table_or_column_is_a_problem_not_a_blank(damaged, where):
    with h5py.File(damaged, "r+") as f:
        del f[where]
    assert any(p.startswith(f"/{where}") and "missing" in p for p in problems_of(damaged))


def _tag_fields(path):
    """(object path, key path into its tag, value) of every scalar field of every record,
    inline descriptions included."""
    cases = []

    def walk(name, tag, keys):
        if "type" in tag and isinstance(tag.get("fields"), dict):
            cases.extend((name, (*keys, "fields", k), v) for k, v in tag["fields"].items())
        for k, sub in (tag.get("inline") or {}).items():
            if isinstance(sub, dict):
                walk(name, sub, (*keys, "inline", k))

    with h5py.File(path, "r") as f:
        f.visititems(
            lambda name, obj: (
                walk(name, json.loads(obj.attrs[TAG_ATTR].decode("utf-8")), ())
                if TAG_ATTR in obj.attrs
                else None
            )
        )
    return cases


def _another_kind(value):
    if isinstance(value, bool):
        return "yes"
    if isinstance(value, (int, float)):
        return "12"
    if isinstance(value, (str, list, dict)):
        return 12
    return None  # None: its field may be optional of any kind


def test_a_wrong_type_in_any_field_of_any_tag_is_a_problem_at_open(original, tmp_path):
    cases = [c for c in _tag_fields(original) if _another_kind(c[2]) is not None]
    assert len(cases) > 100  # every record type of the project, nested ones included
    accepted = []
    for name, keys, value in cases:
        path = tmp_path / "edited.fieldcal"
        shutil.copy(original, path)

        bad = _another_kind(value)

        def change(tag, keys=keys, bad=bad):
            for k in keys[:-1]:
                tag = tag[k]
            tag[keys[-1]] = bad

        with h5py.File(path, "r+") as f:
            edit_tag(f[name], change)
        if not store.read_project_file(path).errors:
            accepted.append((name, keys[-1], value))
    assert accepted == []


def _covariances(path):
    """(object path, pack key or None, shape) of every stored covariance array."""
    found = []
    with h5py.File(path, "r") as f:

        def visit(name, obj):
            if PACK_ATTR in obj.attrs:
                pack = obj.attrs[PACK_ATTR]
                for key in pack.dtype.names:
                    leaf = key.rsplit("/", 1)[-1]
                    if leaf.startswith("covariance") or leaf.endswith("_covariances"):
                        found.append((name, key, pack[key].shape))
            leaf = name.rsplit("/", 1)[-1]
            if isinstance(obj, h5py.Dataset) and leaf.startswith("covariance") and obj.size:
                found.append((name, None, obj.shape))

        f.visititems(visit)
    return found


def test_nan_in_any_stored_covariance_is_a_problem_at_open(original, tmp_path):
    cases = _covariances(original)
    assert len(cases) >= 8
    accepted = []
    for name, key, _shape in cases:
        path = tmp_path / "edited.fieldcal"
        shutil.copy(original, path)
        with h5py.File(path, "r+") as f:
            if key is None:
                data = f[name][()]
                data.flat[0] = np.nan
                f[name][...] = data
            else:
                value = f[name].attrs[PACK_ATTR][key].copy()
                value.flat[0] = np.nan
                edit_pack(f[name], key, value)
        found = problems_of(path)
        if not any("NaN" in p for p in found):
            accepted.append((name, key, found))
    assert accepted == []


def test_a_reshaped_resection_sigma_is_a_problem_at_open_not_a_crash_later(damaged):
    posture = first(damaged, "fieldcal.Posture")
    with h5py.File(damaged, "r+") as f:
        sigma = f[posture].attrs[PACK_ATTR]["resection/sigma"]
        pack = f[posture].attrs[PACK_ATTR]
        names = list(pack.dtype.names)
        formats = [
            (pack.dtype.fields[n][0].base, sigma.T.shape if n == "resection/sigma" else None)
            for n in names
        ]
        reshaped = np.empty(
            (),
            np.dtype(
                {
                    "names": names,
                    "formats": [
                        (base, shape or pack.dtype.fields[n][0].shape)
                        for n, (base, shape) in zip(names, formats, strict=True)
                    ],
                }
            ),
        )
        for n in names:
            reshaped[n] = sigma.T if n == "resection/sigma" else pack[n]
        del f[posture].attrs[PACK_ATTR]
        f[posture].attrs.create(PACK_ATTR, reshaped)
    found = problems_of(damaged)
    assert any("resection/sigma: has shape" in p for p in found), found
    # Salvage opens the rest; the damaged record is left out and listed, so nothing later
    # computes with the reshaped array.
    with store.open_project(damaged, read_only=True, allow_problems=True) as document:
        assert any("resection/sigma" in str(p) for p in document.problems)
