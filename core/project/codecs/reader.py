"""Reading: every value back from the file, recording each problem instead of stopping.

The reader works on h5py's low-level identifiers and carries HDF5 paths itself: the
high-level objects cost two to three times as much per attribute and dataset.
"""

from __future__ import annotations

import json
import os
import typing
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from core.errors import FieldCalError
from core.project.codecs.checks import check_fields
from core.project.codecs.packing import _PackedArrays
from core.project.codecs.registry import REGISTRY, Registry, TypeSpec, _column_kind
from core.project.codecs.values import (
    H5_READ_ERRORS,
    TAG_ATTR,
    DecodeError,
    _from_json,
    _h5_message,
    _join,
    _numeric_dtype,
    decode_text,
    escape_key,
    read_text_attribute,
)
from core.project.errors import Problem


@dataclass
class Reader:
    """Reads values back, recording every problem instead of stopping at the first."""

    file: h5py.File
    registry: Registry = REGISTRY
    problems: list = field(default_factory=list)
    #: The path of the file on disk (raw-event references point there).
    path: str = ""
    _file_paths: dict = field(default_factory=dict, repr=False)

    def file_path(self, oid) -> str:
        """The absolute path of the file an object lives in (an external link may lead to
        another file than the one being read)."""
        name = h5py.h5f.get_name(oid)
        path = self._file_paths.get(name)
        if path is None:
            path = str(Path(os.fsdecode(name)).resolve())
            self._file_paths[name] = path
        return path

    def problem(self, location: str, message: str, severity: str = "error") -> None:
        self.problems.append(Problem(location, message, severity))

    def _fail(self, location: str, error: Exception) -> DecodeError:
        self.problem(location, f"cannot be read ({_h5_message(error)})")
        return DecodeError()

    # -- entry points (high-level objects in, values out)
    def has_member(self, parent: h5py.Group, name: str) -> bool:
        try:
            return name.encode() in parent.id
        except H5_READ_ERRORS:
            return False

    def read_member(self, parent: h5py.Group, name: str):
        """The value stored as child ``name`` of ``parent``; raises DecodeError if unreadable."""
        return self._child(parent.id, parent.name, name)

    def read_node(self, node, *, without: tuple[str, ...] = ()):
        """Decode ``node``. ``without`` names fields of the record itself that are not read
        (they keep their defaults): a review lists 200 points' estimates without decoding
        their 600 postures."""
        if not without:
            return self._node(node.id, node.name)
        tag = self._tag(node.id, node.name)
        if not isinstance(tag, dict) or "type" not in tag or tag.get("container") is not None:
            return self._node(node.id, node.name)
        pack = _PackedArrays(self, node.id, node.name)
        return self._typed(node.id, node.name, tag, pack, "", frozenset(without))

    def read_mapping(self, group: h5py.Group, *, salvage: bool = False) -> dict:
        """A dict container. With ``salvage``, entries that fail are left out (and reported)
        instead of failing the whole dict — for the top-level record collections."""
        tag = self._tag(group.id, group.name)
        if tag is None or tag.get("container") != "dict":
            self.problem(group.name, "is not a dict container")
            raise DecodeError
        pack = _PackedArrays(self, group.id, group.name)
        return self._mapping(group.id, group.name, tag, pack, "", salvage=salvage)

    def tag_of(self, node) -> dict | None:
        return self._tag(node.id, node.name)

    # -- internals (low-level identifiers and explicit paths)
    def _tag(self, oid, location: str) -> dict | None:
        try:
            text = read_text_attribute(oid, TAG_ATTR)
        except H5_READ_ERRORS as error:
            raise self._fail(location, error) from None
        if text is None:
            return None
        try:
            tag = json.loads(text)
        except ValueError:
            self.problem(location, "has a damaged description (not valid JSON)")
            raise DecodeError from None
        if not isinstance(tag, dict):
            self.problem(location, "has a damaged description")
            raise DecodeError
        return tag

    def _child(self, pid, ppath: str, name: str):
        location = _join(ppath, name)
        if pid is None:  # inside an inline description: there is no object to hold it
            self.problem(location, "is missing")
            raise DecodeError
        try:
            if name.encode() not in pid:
                self.problem(location, "is missing")
                raise DecodeError
            oid = h5py.h5o.open(pid, name.encode())
        except DecodeError:
            raise
        except H5_READ_ERRORS as error:
            raise self._fail(location, error) from None
        return self._node(oid, location)

    def _node(self, oid, location: str):
        tag = self._tag(oid, location)
        if tag is None:
            if isinstance(oid, h5py.h5d.DatasetID):
                return self._dataset(oid, location)
            self.problem(location, "is a group without a FieldCal description")
            raise DecodeError
        container = tag.get("container")
        if container == "table":
            return self._table(oid, location, tag)
        pack = _PackedArrays(self, oid, location)
        if container is not None:
            return self._container(oid, location, tag, container, pack, "")
        if "type" in tag:
            return self._typed(oid, location, tag, pack, "")
        self.problem(location, "has a description of unknown kind")
        raise DecodeError

    def _inline(self, tag, location: str, pack: _PackedArrays, prefix: str):
        """A record or container described inside its parent's tag."""
        if isinstance(tag, dict):
            container = tag.get("container")
            if container in ("tuple", "list", "dict"):
                return self._container(None, location, tag, container, pack, prefix)
            if container is None and "type" in tag:
                return self._typed(None, location, tag, pack, prefix)
        self.problem(location, "has a damaged description")
        raise DecodeError

    def _typed(
        self, oid, location: str, tag: dict, pack: _PackedArrays, prefix: str, without=frozenset()
    ):
        type_name = str(tag.get("type"))
        spec = self.registry.by_name(type_name)
        if spec is None:
            self.problem(location, f"holds an object of unknown type {type_name!r}")
            raise DecodeError
        version = self._version(location, tag, spec)
        scalars = tag.get("fields")
        if not isinstance(scalars, dict):
            self.problem(location, "has a description without fields")
            raise DecodeError
        if spec.read is not None:
            if oid is None:
                self.problem(location, f"has a damaged description ({spec.name} described inline)")
                raise DecodeError
            fields = _from_json(scalars)
            if version == spec.version:  # a type that reads itself: its tag is checked here
                self._check(location, spec, {k: v for k, v in fields.items() if k in spec.fields})
            try:
                return spec.read(self, oid, location, version, fields)
            except DecodeError:
                raise
            except H5_READ_ERRORS as error:
                raise self._fail(location, error) from None
        arrays, packed, inline = _nested_parts(tag)
        # The children the writer made (files before issue 21 do not list them: a missing
        # optional child there is a field added later, with its default).
        written = tag.get("children", [])
        if arrays is None or not isinstance(written, list):
            self.problem(location, "has a damaged description")
            raise DecodeError
        values = {}
        failed = False
        for name in spec.fields:
            if name in without:
                continue
            if name in scalars:
                values[name] = _from_json(scalars[name])
                continue
            where = _join(location, name)
            try:
                if name in packed:
                    values[name] = pack.get(prefix + name, where)
                    continue
                if name in inline:
                    values[name] = self._inline(inline[name], where, pack, f"{prefix}{name}/")
                    continue
            except DecodeError:
                failed = True
                continue
            if name in arrays and oid is not None:
                try:
                    values[name] = self._array_attribute(oid, where, name)
                except DecodeError:
                    failed = True
                continue
            try:
                present = oid is not None and name.encode() in oid
            except H5_READ_ERRORS as error:
                raise self._fail(location, error) from None
            if not present:
                if name in written or (name not in spec.optional and version == spec.version):
                    self.problem(_join(location, name), "is missing")
                    failed = True
                continue
            try:
                values[name] = self._child(oid, location, name)
            except DecodeError:
                failed = True
        if failed:
            raise DecodeError
        return self.construct(location, spec, values, version)

    def construct(self, location: str, spec: TypeSpec, values: dict, version: int):
        """Upgrade ``values`` from ``version`` and build the record (its own checks run)."""
        try:
            for v in range(version, spec.version):
                values = spec.upgrades[v](dict(values))
            self._check(location, spec, values)
            return spec.cls(**values)
        except FieldCalError as error:
            self.problem(location, f"holds an invalid {spec.name}: {error.message}")
        except (TypeError, ValueError, KeyError, AttributeError) as error:
            self.problem(location, f"holds an incomplete or invalid {spec.name} ({error})")
        raise DecodeError

    def _check(self, location: str, spec: TypeSpec, values: dict) -> None:
        """Report every field that is not what the type declares (:mod:`.checks`)."""
        problems = check_fields(spec.cls, values, spec.shapes)
        for name, message in problems:
            self.problem(_join(location, name), message)
        if problems:
            raise DecodeError

    def _version(self, location: str, tag: dict, spec: TypeSpec) -> int:
        version = tag.get("version", 1)
        if not isinstance(version, int) or isinstance(version, bool) or version < 1:
            self.problem(location, f"has an invalid version for {spec.name}")
            raise DecodeError
        if version > spec.version:
            self.problem(
                location,
                f"holds {spec.name} version {version}, newer than this program's {spec.version}",
            )
            raise DecodeError
        return version

    def _array_attribute(self, oid, location: str, name: str) -> np.ndarray:
        try:
            if not h5py.h5a.exists(oid, name.encode()):
                self.problem(location, "is missing")
                raise DecodeError
            attr = h5py.h5a.open(oid, name.encode())
            tid = attr.get_type()
            dtype = _numeric_dtype(tid) or tid.dtype
            if dtype.kind not in "biuf":
                self.problem(location, f"holds data of an unexpected type ({dtype})")
                raise DecodeError
            out = np.empty(attr.get_space().shape, dtype)
            attr.read(out)
        except DecodeError:
            raise
        except H5_READ_ERRORS as error:
            raise self._fail(location, error) from None
        out.flags.writeable = False
        return out

    def _dataset(self, dsid, location: str, *, text: bool = False) -> np.ndarray:
        try:
            tid = dsid.get_type()
            dtype = _numeric_dtype(tid) or tid.dtype
            if dtype.kind == "O" or (dtype.kind == "S" and not text):
                self.problem(location, f"holds data of an unsupported type ({dtype})")
                raise DecodeError
            out = np.empty(dsid.shape, dtype)
            if out.size:
                dsid.read(h5py.h5s.ALL, h5py.h5s.ALL, out)
        except DecodeError:
            raise
        except H5_READ_ERRORS as error:
            raise self._fail(location, error) from None
        out.flags.writeable = False
        return out

    def _container(self, oid, location, tag, container, pack: _PackedArrays, prefix: str):
        if container == "value":
            return _from_json(tag.get("value"))
        if container == "tuple_of":
            return self._column(oid, location, str(tag.get("kind")))
        if container in ("tuple", "list"):
            length, items = tag.get("length"), tag.get("items")
            if not isinstance(length, int) or not isinstance(items, dict):
                self.problem(location, f"is a {container} with a damaged description")
                raise DecodeError
            values, failed = self._items(
                oid, location, tag, items, [str(i) for i in range(length)], pack, prefix
            )
            if failed:
                raise DecodeError
            out = list(values.values())
            return tuple(out) if container == "tuple" else out
        if container == "dict":
            return self._mapping(oid, location, tag, pack, prefix)
        self.problem(location, f"has an unknown container kind {container!r}")
        raise DecodeError

    def _mapping(self, oid, location, tag, pack, prefix, *, salvage=False) -> dict:
        keys, items = tag.get("keys"), tag.get("items")
        if not isinstance(keys, list) or not isinstance(items, dict):
            self.problem(location, "is a dict with a damaged description")
            raise DecodeError
        out, failed = self._items(oid, location, tag, items, keys, pack, prefix)
        if failed and not salvage:
            raise DecodeError
        return out

    def _items(self, oid, location, tag, items, keys, pack, prefix) -> tuple[dict, bool]:
        """A container's items by key: scalars from its tag, packed arrays, inline
        descriptions and children; with whether any failed (those are left out)."""
        _, packed, inline = _nested_parts(tag)
        if packed is None:
            self.problem(location, "has a damaged description")
            raise DecodeError
        out, failed = {}, False
        for key in keys:
            key = str(key)
            try:
                if key in items:
                    out[key] = _from_json(items[key])
                elif key in packed:
                    out[key] = pack.get(prefix + escape_key(key), _join(location, key))
                elif key in inline:
                    out[key] = self._inline(
                        inline[key], _join(location, key), pack, f"{prefix}{escape_key(key)}/"
                    )
                else:
                    out[key] = self._child(oid, location, escape_key(key))
            except DecodeError:
                failed = True
        return out, failed

    def _column(self, oid, location: str, kind: str) -> tuple:
        data = self._dataset(oid, location, text=kind == "str")
        if kind == "str":
            if data.dtype.kind != "S" or data.ndim != 1:
                self.problem(location, "is not a column of text")
                raise DecodeError
            try:
                return tuple(decode_text(v.decode("utf-8")) for v in data.tolist())
            except UnicodeDecodeError:
                self.problem(location, "holds text that is not UTF-8")
                raise DecodeError from None
        convert = {"bool": bool, "int": int, "float": float}.get(kind)
        if convert is None or data.ndim != 1:
            self.problem(location, f"is a column of unknown kind {kind!r}")
            raise DecodeError
        return tuple(convert(v) for v in data.tolist())

    def _table(self, oid, location: str, tag: dict):
        type_name = tag.get("type")
        spec = self.registry.by_name(str(type_name))
        if spec is None or not spec.table:
            self.problem(location, f"is a table of unknown type {type_name!r}")
            raise DecodeError
        version = self._version(location, tag, spec)
        length = tag.get("length")
        written = tag.get("columns", [])  # listed since issue 21
        if not isinstance(length, int) or not isinstance(written, list):
            self.problem(location, "is a table with a damaged description")
            raise DecodeError
        hints = typing.get_type_hints(spec.cls)
        kinds = {str: "str", bool: "bool", int: "int", float: "float"}
        columns = {}
        for name in spec.fields:
            column_path = _join(location, name)
            try:
                present = name.encode() in oid
            except H5_READ_ERRORS as error:
                raise self._fail(location, error) from None
            if not present:
                if name in spec.optional and name not in written:
                    continue
                self.problem(column_path, "is missing")
                raise DecodeError
            try:
                dsid = h5py.h5o.open(oid, name.encode())
            except H5_READ_ERRORS as error:
                raise self._fail(column_path, error) from None
            column = self._column(dsid, column_path, kinds[_column_kind(hints[name])])
            if len(column) != length:
                self.problem(column_path, f"has {len(column)} rows, not {length}")
                raise DecodeError
            columns[name] = column
        return tuple(
            self.construct(f"{location}[{i}]", spec, {n: c[i] for n, c in columns.items()}, version)
            for i in range(length)
        )


def _nested_parts(tag: dict):
    """A description's separately stored arrays, packed values and inline descriptions, by
    name (``(None, None, None)`` if damaged)."""
    arrays, packed, inline = tag.get("arrays", []), tag.get("packed", []), tag.get("inline", {})
    if not (isinstance(arrays, list) and isinstance(packed, list) and isinstance(inline, dict)):
        return None, None, None
    return frozenset(map(str, arrays)), frozenset(map(str, packed)), inline


#: Packed-array layouts seen in files: (size, member count) → [(HDF5 type, numpy dtype)].
