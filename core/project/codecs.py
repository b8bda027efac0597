"""Frozen dataclasses ↔ HDF5, generically, through a registry of allowed types.

A result type becomes storable by one call, ``register(Cls, "fieldcal.Name", version)``.
Its init fields are stored by kind:

* **scalars** — None, bool, int, float (NaN and ±inf included), str, and tuples and dicts
  (str keys) of scalars — go into the object's *tag*: one attribute ``fieldcal`` holding
  JSON, e.g. ``{"type": "fieldcal.ResectionResult", "version": 1, "fields": {"method":
  "so3", "redundancy": 6, "notes": []}}``;
* **records and containers held by a record** (a posture's resection, a list of gaps) are
  described *inline* in that record's tag (``"inline": {field: description}``, nested as deep
  as they go), when everything in them can be;
* **numpy arrays** up to 16 KiB (numbers and booleans) of a record and of everything
  described in its tag are *packed* into one attribute of its group, ``fieldcal.arrays``: a
  compound value with one array member per array, named by its path (``resection/rotation``)
  and listed in the descriptions as ``"packed"``; past the pack's budget a record's own arrays
  are attributes of their own (``"arrays"``, schema 1's form). Larger arrays — and arrays
  elsewhere — are datasets (compound dtypes map directly): compact (inside the object
  header) up to 16 KiB, else chunked, gzip-compressed with the shuffle filter and
  Fletcher-32 checksummed;
* **everything else** becomes a child named after the field: a registered dataclass is a
  group with its own tag; a list, a long or mixed tuple, or a dict holding non-scalars is a
  container group (tag ``{"container": "tuple" | "list" | "dict", ...}``) whose scalar items
  are in its tag and the others are children named by position or (escaped) key; a tuple of
  a *table* type (the log) is a group of column datasets.

Why one JSON tag and not one attribute per field: reading an attribute through h5py costs
about 50–100 µs whatever its size, and a posture has some forty scalar fields; one tag per
object makes reading a project several times faster. The tag is a *fixed-length* UTF-8
string, stored inside the object header, which HDF5 checksums (variable-length strings live
in the global heap, which it does not): with Fletcher-32 on chunked data, every value in the
file is covered by a checksum.

Reading never trusts the file: every failure becomes a :class:`~core.project.errors.Problem`
with the HDF5 path, the reader goes on with the next field, and a record is built (through
its own ``__init__``, so its own validation runs) only when all its fields were read. Older
type versions are upgraded field by field with the functions given at registration.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from core.errors import FieldCalError
from core.project.errors import Problem

TAG_ATTR = "fieldcal"
#: The attribute holding an object's packed arrays (one compound value; see ``_Pack``).
PACK_ATTR = "fieldcal.arrays"
_SCALAR_TYPES = (bool, int, float, str)
# h5py raises these for damaged or unexpected HDF5 content (a failed checksum opens as KeyError).
H5_READ_ERRORS = (OSError, KeyError, RuntimeError, ValueError, TypeError, IndexError)
# Tuples longer than this are stored as a dataset rather than in a tag, to keep tags small.
_INLINE_MAX_ITEMS = 256


class DecodeError(Exception):
    """Internal: a node could not be decoded; its problems are already recorded."""


# An object's packed arrays and the inline descriptions of its nested values stay small
# enough for its object header (an attribute message holds up to 64 KiB), which HDF5
# checksums: larger attributes would move to HDF5's dense attribute store, which it does not.
_PACK_BUDGET = 32 * 1024  # bytes of array data in one pack
_INLINE_TEXT_BUDGET = 16 * 1024  # characters of inline descriptions in one tag
_PACKED = object()  # marks a value placed in the pack


class _Pack:
    """The small arrays of one HDF5 object and of the records described inside it, stored
    together as one attribute: writing or reading an attribute costs about the same whatever
    its size, and a posture holds twenty arrays in three records."""

    __slots__ = ("arrays", "keys", "nbytes", "text")

    def __init__(self) -> None:
        self.keys: list[str] = []
        self.arrays: list[np.ndarray] = []
        self.nbytes = 0
        self.text = 0

    def add(self, key: str, array: np.ndarray) -> bool:
        if self.nbytes + array.nbytes > _PACK_BUDGET:
            return False
        self.keys.append(key)
        self.arrays.append(array)
        self.nbytes += array.nbytes
        return True

    def mark(self) -> tuple[int, int, int]:
        return len(self.keys), self.nbytes, self.text

    def rollback(self, mark: tuple[int, int, int]) -> None:
        count, self.nbytes, self.text = mark
        del self.keys[count:]
        del self.arrays[count:]


# ---------------------------------------------------------------------------- registry
@dataclass(frozen=True)
class TypeSpec:
    """How one registered type is stored."""

    cls: type
    name: str
    version: int
    fields: tuple[str, ...]
    optional: frozenset[str]  # fields with defaults: missing in a file is not a problem
    upgrades: Mapping[int, Callable[[dict], dict]]
    table: bool
    write: Callable | None = None
    read: Callable | None = None


class Registry:
    """The types a project file may contain, by class and by stored name."""

    def __init__(self) -> None:
        self._by_class: dict[type, TypeSpec] = {}
        self._by_name: dict[str, TypeSpec] = {}

    def register(
        self,
        cls: type,
        name: str,
        version: int = 1,
        *,
        upgrades: Mapping[int, Callable[[dict], dict]] | None = None,
        table: bool = False,
        write: Callable | None = None,
        read: Callable | None = None,
    ) -> TypeSpec:
        """Allow ``cls`` in project files under the stored type ``name`` at ``version``.

        ``upgrades[v]`` turns the field dict of version ``v`` into that of ``v + 1``.
        ``table=True`` (fields all str/int/float/bool) stores tuples of it column-wise.
        ``write(writer, parent, name, value)`` / ``read(reader, oid, location, version,
        fields)`` (``oid`` a low-level h5py identifier) replace the generic form (used for
        raw events, which are streamed).
        """
        if not dataclasses.is_dataclass(cls):
            raise TypeError(f"{cls.__name__} is not a dataclass")
        if not cls.__dataclass_params__.frozen:
            raise TypeError(f"{cls.__name__} must be frozen: project records are immutable")
        if version < 1:
            raise ValueError("type versions start at 1")
        existing = self._by_name.get(name)
        if existing is not None and existing.cls is not cls:
            raise ValueError(f"type name {name!r} is already used by {existing.cls.__name__}")
        init_fields = [f for f in dataclasses.fields(cls) if f.init]
        optional = frozenset(
            f.name
            for f in init_fields
            if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
        )
        if table:
            hints = typing.get_type_hints(cls)
            for f in init_fields:
                if _column_kind(hints[f.name]) is None:
                    raise TypeError(
                        f"table type {cls.__name__}: field {f.name!r} must be str/int/float/bool"
                    )
        missing = [v for v in range(1, version) if v not in (upgrades or {})]
        if missing and upgrades is not None:
            raise ValueError(f"{name}: no upgrade from version(s) {missing}")
        spec = TypeSpec(
            cls,
            name,
            version,
            tuple(f.name for f in init_fields),
            optional,
            dict(upgrades or {}),
            table,
            write,
            read,
        )
        self._by_class[cls] = spec
        self._by_name[name] = spec
        return spec

    def by_class(self, cls: type) -> TypeSpec | None:
        return self._by_class.get(cls)

    def by_name(self, name: str) -> TypeSpec | None:
        return self._by_name.get(name)

    def names(self) -> list[str]:
        return sorted(self._by_name)


def _column_kind(hint) -> type | None:
    """The column type of a table field: str, int, float or bool (a Literal of str is str)."""
    if hint in _SCALAR_TYPES:
        return hint
    if typing.get_origin(hint) is typing.Literal and all(
        isinstance(a, str) for a in typing.get_args(hint)
    ):
        return str
    return None


REGISTRY = Registry()
register = REGISTRY.register


# ---------------------------------------------------------------------------- scalars
def is_scalar(value) -> bool:
    """Storable in a tag: None, bool, int, float, str, or tuples/dicts of those."""
    if value is None or isinstance(
        value, (bool, int, float, str, np.bool_, np.integer, np.floating)
    ):
        return True
    if isinstance(value, tuple):
        return len(value) <= _INLINE_MAX_ITEMS and all(is_scalar(v) for v in value)
    if isinstance(value, Mapping):
        return all(isinstance(k, str) for k in value) and all(is_scalar(v) for v in value.values())
    return False


def _jsonable(value):
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    if isinstance(value, tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, Mapping):
        return {k: _jsonable(v) for k, v in value.items()}
    return value


def _from_json(value):
    """JSON back to Python: arrays are tuples (lists are never stored in tags)."""
    if isinstance(value, list):
        return tuple(_from_json(v) for v in value)
    if isinstance(value, dict):
        return {k: _from_json(v) for k, v in value.items()}
    return value


def fixed_utf8(text: str) -> np.ndarray:
    """A string as a fixed-length UTF-8 HDF5 string (stored in the checksummed object header)."""
    data = text.encode("utf-8")
    return np.array(data, dtype=h5py.string_dtype("utf-8", max(len(data), 1)))


def write_text_attribute(obj, name: str, text: str) -> None:
    """A fixed-length UTF-8 string attribute of ``obj`` (replacing one of that name): what
    ``obj.attrs.create`` writes, through the low-level calls (a save writes hundreds of
    these; h5py's general path costs half as much again)."""
    value = fixed_utf8(text)
    oid = obj.id
    key = name.encode()
    if h5py.h5a.exists(oid, key):
        h5py.h5a.delete(oid, key)
    tid = h5py.h5t.py_create(value.dtype, logical=True)
    attr = h5py.h5a.create(oid, key, tid, h5py.h5s.create_simple(()))
    try:
        attr.write(value)
    except BaseException:
        attr.close()
        h5py.h5a.delete(oid, key)
        raise


# Fixed-length HDF5 strings are padded with NUL characters, so text that contains one (a
# garbled imported name) is stored behind a private-use marker with NUL and the marker
# escaped; nothing is lost.
_MARK = "\ue000"
_ESCAPES = {"\ue001": _MARK, "\ue002": "\x00"}
_UNESCAPE = re.compile("\ue000([\ue001\ue002])")


def encode_text(text: str) -> str:
    if "\x00" not in text and not text.startswith(_MARK):
        return text
    return _MARK + text.replace(_MARK, _MARK + "\ue001").replace("\x00", _MARK + "\ue002")


def decode_text(text: str) -> str:
    if not text.startswith(_MARK):
        return text
    return _UNESCAPE.sub(lambda m: _ESCAPES[m.group(1)], text[1:])


def escape_key(key: str) -> str:
    """A dict key as an HDF5 link name: no '/', not '.', not empty, no NUL; reversible."""
    out = key.replace("%", "%25").replace("/", "%2F").replace("\x00", "%00")
    if out in ("", "."):
        out = "%2E" if out == "." else "%"
    return out


# ---------------------------------------------------------------------------- writing
@dataclass(frozen=True)
class WriteOptions:
    """Storage choices. ``compression`` is "gzip" (level ``compression_level``) or "lzf";
    gzip is the default because every HDF5 reader has it (lzf is h5py's own)."""

    compression: str | None = "gzip"
    compression_level: int = 1
    shuffle: bool = True
    compact_below: int = 16 * 1024  # bytes: stored inside the (checksummed) object header
    event_chunk: int = 32768  # rows per chunk of an events dataset


#: HDF5 datatypes of numeric and packed-array dtypes, made once (``py_create`` costs as much
#: as writing a small attribute, ten times that for a compound type); transient types, shared
#: by every file. A project has a handful of record layouts; the bound only guards against a
#: pathological one.
_MEMORY_TYPES: dict[np.dtype, h5py.h5t.TypeID] = {}
_MEMORY_TYPES_MAX = 512
_GROUP_PLIST: list = []
_SCALAR_SPACE: list = []


def _memory_type(dtype: np.dtype) -> h5py.h5t.TypeID:
    tid = _MEMORY_TYPES.get(dtype)
    if tid is None:
        if len(_MEMORY_TYPES) >= _MEMORY_TYPES_MAX:
            _MEMORY_TYPES.clear()
        tid = _MEMORY_TYPES[dtype] = h5py.h5t.py_create(dtype, logical=True)
    return tid


def _scalar_space():
    if not _SCALAR_SPACE:
        _SCALAR_SPACE.append(h5py.h5s.create(h5py.h5s.SCALAR))
    return _SCALAR_SPACE[0]


def _group_plist():
    """The group-creation property list of every group: no creation-order tracking, and up
    to 64 attributes in the object header (made once: a property list is a template)."""
    if not _GROUP_PLIST:
        gcpl = h5py.h5p.create(h5py.h5p.GROUP_CREATE)
        gcpl.set_attr_phase_change(64, 48)
        _GROUP_PLIST.append(gcpl)
    return _GROUP_PLIST[0]


@dataclass
class Writer:
    """Writes values into an open, writable h5py file."""

    file: h5py.File
    registry: Registry = REGISTRY
    options: WriteOptions = field(default_factory=WriteOptions)
    #: Where raw-event blocks go: a :class:`core.project.rawevents.BlockWriter`, set by the
    #: save (the codec itself knows nothing of raw events).
    raw_events: object = None

    def group(self, parent: h5py.Group, name: str) -> h5py.Group:
        # No creation-order tracking: order lives in the tags (dict keys, tuple positions),
        # and untracked groups are three times cheaper to make. Up to 64 attributes stay in
        # the object header (HDF5's default moves more than 8 to a slower dense store).
        return h5py.Group(h5py.h5g.create(parent.id, name.encode(), gcpl=_group_plist()))

    def tag(self, obj, tag: dict) -> None:
        text = json.dumps(tag, ensure_ascii=False, separators=(",", ":"), allow_nan=True)
        write_text_attribute(obj, TAG_ATTR, text)

    def write(self, parent: h5py.Group, name: str, value) -> None:
        """Store ``value`` as the child ``name`` of ``parent`` (a dataset or a group)."""
        if isinstance(value, np.ndarray):
            self.write_array(parent, name, value)
        elif isinstance(value, (tuple, list)):
            self._write_sequence(parent, name, value)
        elif isinstance(value, Mapping):
            self._write_mapping(parent, name, value)
        elif is_scalar(value):
            self.tag(self.group(parent, name), {"container": "value", "value": _jsonable(value)})
        else:
            spec = self.registry.by_class(type(value))
            if spec is None:
                raise TypeError(
                    f"{type(value).__name__} is not a registered project type "
                    f"(register it in core.project.types); cannot store {name!r}"
                )
            if spec.write is not None:
                spec.write(self, parent, name, value)
            else:
                self.write_fields(self.group(parent, name), value, spec)

    def write_fields(self, group: h5py.Group, value, spec: TypeSpec | None = None) -> None:
        """Write a dataclass into ``group``: its scalars and the descriptions of the records
        and containers it holds in its tag, their small arrays in its one packed-array
        attribute, and only what cannot be described there (large arrays, raw events,
        tables) as children."""
        spec = spec or self.registry.by_class(type(value))
        if spec is None:
            raise TypeError(f"{type(value).__name__} is not a registered project type")
        pack = _Pack()
        tag = self._record(value, spec, pack, "", group)
        if pack.keys:
            self._write_pack(group, pack)
        self.tag(group, tag)

    def _record(self, value, spec: TypeSpec, pack: _Pack, prefix: str, group) -> dict | None:
        """The description of a record. With ``group`` (the record's own HDF5 group), what
        does not fit the description is written into it; without (a record described inside
        another's), None if anything would need an object of its own."""
        scalars, packed, inline, separate = {}, [], {}, []
        for name in spec.fields:
            item = getattr(value, name)
            if is_scalar(item):
                scalars[name] = _jsonable(item)
                continue
            placed = self._nested(item, pack, prefix + name, measure=group is not None)
            if placed is _PACKED:
                packed.append(name)
            elif placed is not None:
                inline[name] = placed
            elif group is None:
                return None
            elif self._fits_attribute(item):  # the pack is full: an attribute of its own
                self._array_attribute(group, name, item)
                separate.append(name)
            else:
                self.write(group, name, item)
        tag = {"type": spec.name, "version": spec.version, "fields": scalars}
        if packed:
            tag["packed"] = packed
        if inline:
            tag["inline"] = inline
        if separate:
            tag["arrays"] = separate
        return tag

    def _nested(self, item, pack: _Pack, key: str, *, measure: bool = False):
        """Place a non-scalar value in the description being built: ``_PACKED`` (a small
        array, now in the pack under ``key``), a description (a record or container
        described inline), or None (it needs an HDF5 object of its own; the pack is left as
        it was). ``measure``: count the description's text against the tag's budget."""
        if self._fits_attribute(item):
            return _PACKED if pack.add(key, item) else None
        mark = pack.mark()
        described = self._describe(item, pack, key + "/")
        if described is not None and measure:
            pack.text += len(json.dumps(described, ensure_ascii=False, allow_nan=True))
            if pack.text > _INLINE_TEXT_BUDGET:
                described = None
        if described is None:
            pack.rollback(mark)
        return described

    def _describe(self, item, pack: _Pack, prefix: str) -> dict | None:
        """A record or a container as an inline description, or None if it (or anything in
        it) needs an HDF5 object of its own."""
        if isinstance(item, (tuple, list)):
            if self._table_spec(item) is not None:
                return None
            if isinstance(item, tuple) and len(item) > _INLINE_MAX_ITEMS:
                return None
            keys = [str(i) for i in range(len(item))]
            values = list(item)
            kind = "tuple" if isinstance(item, tuple) else "list"
            head = {"container": kind, "length": len(item)}
        elif isinstance(item, Mapping):
            keys = list(item)
            if not all(isinstance(k, str) for k in keys):
                return None  # the child's own writer gives the error
            values = [item[k] for k in keys]
            head = {"container": "dict", "keys": keys}
        else:
            spec = self.registry.by_class(type(item))
            if spec is None or spec.write is not None:
                return None
            return self._record(item, spec, pack, prefix, None)
        items, packed, inline = {}, [], {}
        for key, value in zip(keys, values, strict=True):
            if is_scalar(value):
                items[key] = _jsonable(value)
                continue
            placed = self._nested(value, pack, prefix + escape_key(key))
            if placed is None:
                return None
            if placed is _PACKED:
                packed.append(key)
            else:
                inline[key] = placed
        tag = {**head, "items": items}
        if packed:
            tag["packed"] = packed
        if inline:
            tag["inline"] = inline
        return tag

    def _write_pack(self, group: h5py.Group, pack: _Pack) -> None:
        """The pack as one attribute of a compound type with one array member per value,
        named by its path below the object (``resection/covariance``)."""
        dtype = np.dtype({"names": pack.keys, "formats": [(a.dtype, a.shape) for a in pack.arrays]})
        value = np.empty((), dtype)
        for key, arr in zip(pack.keys, pack.arrays, strict=True):
            value[key] = arr
        tid = _memory_type(dtype)
        attr = h5py.h5a.create(group.id, PACK_ATTR.encode(), tid, _scalar_space())
        attr.write(value, mtype=tid)

    def _fits_attribute(self, item) -> bool:
        """Small arrays of a record are attributes of its group: checksummed in its object
        header like compact datasets, but half the cost to write and to read."""
        return (
            isinstance(item, np.ndarray)
            and item.ndim > 0
            and item.size > 0
            and item.nbytes <= self.options.compact_below
            and item.dtype.kind in "biuf"
        )

    def _array_attribute(self, group: h5py.Group, name: str, item: np.ndarray) -> None:
        arr = np.ascontiguousarray(item)
        space = h5py.h5s.create_simple(arr.shape)
        h5py.h5a.create(group.id, name.encode(), _memory_type(arr.dtype), space).write(arr)

    def write_array(self, parent: h5py.Group, name: str, value: np.ndarray, *, rows=None):
        arr = np.asarray(value)
        if arr.dtype.kind in "OUSM" and not h5py.check_string_dtype(arr.dtype):
            raise TypeError(f"{name!r}: arrays of {arr.dtype} cannot be stored; use a tuple")
        if arr.size == 0 or arr.ndim == 0:
            return parent.create_dataset(name, data=arr)
        if arr.nbytes <= self.options.compact_below:
            return self._compact(parent, name, arr)
        chunks = True if rows is None else (min(rows, arr.shape[0]), *arr.shape[1:])
        return parent.create_dataset(name, data=arr, **self.compressed(chunks))

    def _compact(self, parent: h5py.Group, name: str, arr: np.ndarray) -> h5py.Dataset:
        """A small array inside the object header, made with the low-level API (half the
        cost of ``create_dataset``, and a project has thousands of these)."""
        arr = np.ascontiguousarray(arr)
        dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
        dcpl.set_layout(h5py.h5d.COMPACT)
        tid = h5py.h5t.py_create(arr.dtype, logical=True)
        space = h5py.h5s.create_simple(arr.shape)
        dsid = h5py.h5d.create(parent.id, name.encode(), tid, space, dcpl=dcpl)
        dsid.write(h5py.h5s.ALL, h5py.h5s.ALL, arr)
        return h5py.Dataset(dsid)

    def chunked_dataset(self, parent: h5py.Group, name: str, dtype, count: int, rows: int):
        """A 1-D dataset of ``count`` rows to be filled with :meth:`write_rows`: chunked,
        shuffled, compressed and Fletcher-32 checksummed like :meth:`compressed` (made with
        the low-level API: a project has one per posture)."""
        dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
        if count:
            dcpl.set_chunk((min(rows, count),))
            opts = self.options
            if opts.shuffle:
                dcpl.set_shuffle()
            if opts.compression == "gzip":
                dcpl.set_deflate(opts.compression_level)
            elif opts.compression == "lzf":
                dcpl.set_filter(h5py.h5z.FILTER_LZF, h5py.h5z.FLAG_OPTIONAL)
            elif opts.compression:
                raise ValueError(f"unknown compression {opts.compression!r}")
            dcpl.set_fletcher32()
        tid = h5py.h5t.py_create(np.dtype(dtype), logical=True)
        space = h5py.h5s.create_simple((count,))
        return h5py.h5d.create(parent.id, name.encode(), tid, space, dcpl=dcpl)

    @staticmethod
    def write_rows(dsid, start: int, rows: np.ndarray) -> None:
        if not len(rows):
            return
        file_space = dsid.get_space()
        file_space.select_hyperslab((start,), (len(rows),))
        memory_space = h5py.h5s.create_simple((len(rows),))
        dsid.write(memory_space, file_space, np.ascontiguousarray(rows))

    def compressed(self, chunks) -> dict:
        """Dataset-creation keywords for chunked, compressed, checksummed storage."""
        opts = self.options
        kw = {"chunks": chunks, "fletcher32": True, "shuffle": opts.shuffle}
        if opts.compression == "gzip":
            kw.update(compression="gzip", compression_opts=opts.compression_level)
        elif opts.compression:
            kw.update(compression=opts.compression)
        return kw

    def _write_sequence(self, parent, name, value) -> None:
        table = self._table_spec(value)
        if table is not None:
            self._write_table(self.group(parent, name), value, table)
            return
        kind = _homogeneous_kind(value) if isinstance(value, tuple) else None
        if kind is not None and len(value) > _INLINE_MAX_ITEMS:
            dataset = self._write_column(parent, name, list(value), kind)
            self.tag(dataset, {"container": "tuple_of", "kind": kind.__name__})
            return
        group = self.group(parent, name)
        items = {}
        for i, item in enumerate(value):
            if is_scalar(item):
                items[str(i)] = _jsonable(item)
            else:
                self.write(group, str(i), item)
        container = "tuple" if isinstance(value, tuple) else "list"
        self.tag(group, {"container": container, "length": len(value), "items": items})

    def _write_mapping(self, parent, name, value: Mapping) -> None:
        keys = list(value)
        for key in keys:
            if not isinstance(key, str):
                raise TypeError(f"{name!r}: dict keys must be str, not {type(key).__name__}")
        group = self.group(parent, name)
        items = {}
        for key in keys:
            if is_scalar(value[key]):
                items[key] = _jsonable(value[key])
            else:
                self.write(group, escape_key(key), value[key])
        self.tag(group, {"container": "dict", "keys": keys, "items": items})

    def _table_spec(self, value) -> TypeSpec | None:
        if not value or not isinstance(value, tuple):
            return None
        spec = self.registry.by_class(type(value[0]))
        if spec is None or not spec.table:
            return None
        return spec if all(type(v) is spec.cls for v in value) else None

    def _write_table(self, group, rows, spec: TypeSpec) -> None:
        hints = typing.get_type_hints(spec.cls)
        for name in spec.fields:
            kind = _column_kind(hints[name])
            self._write_column(group, name, [getattr(r, name) for r in rows], kind)
        self.tag(
            group,
            {"container": "table", "type": spec.name, "version": spec.version, "length": len(rows)},
        )

    def _write_column(self, parent, name: str, column: list, kind: type):
        if kind is str:
            data = [encode_text(v).encode("utf-8") for v in column]
            width = max((len(d) for d in data), default=1) or 1
            return self.write_array(
                parent, name, np.array(data, dtype=h5py.string_dtype("utf-8", width))
            )
        dtype = {bool: np.bool_, int: np.int64, float: np.float64}[kind]
        return self.write_array(parent, name, np.array(column, dtype=dtype))


def _homogeneous_kind(value: tuple):
    """str/bool/int/float when every element is of that one kind, else None."""
    if not value:
        return None
    for kind, accepted in (
        (bool, (bool, np.bool_)),
        (str, (str,)),
        (float, (float, np.floating)),
    ):
        if all(isinstance(v, accepted) for v in value):
            return kind
    if all(isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) for v in value):
        return int
    return None


# ---------------------------------------------------------------------------- reading
# The reader works on h5py's low-level identifiers and carries HDF5 paths itself: the
# high-level objects cost two to three times as much per attribute and dataset.
def _join(path: str, name: str) -> str:
    return f"{path.rstrip('/')}/{name}"


def _numeric_dtype(tid) -> np.dtype | None:
    """The numpy dtype of a plain HDF5 float or integer type, without h5py's full (slow)
    type translation; None for every other type."""
    cls = tid.get_class()
    if cls == h5py.h5t.FLOAT:
        size = tid.get_size()
        order = "<" if tid.get_order() == h5py.h5t.ORDER_LE else ">"
        return np.dtype(f"{order}f{size}") if size in (2, 4, 8) else None
    if cls == h5py.h5t.INTEGER:
        signed = tid.get_sign() == h5py.h5t.SGN_2
        order = "<" if tid.get_order() == h5py.h5t.ORDER_LE else ">"
        return np.dtype(f"{order}{'i' if signed else 'u'}{tid.get_size()}")
    return None


def read_text_attribute(oid, name: str) -> str | None:
    """A string attribute (fixed- or variable-length) of a low-level object, or None."""
    if not h5py.h5a.exists(oid, name.encode()):
        return None
    attr = h5py.h5a.open(oid, name.encode())
    out = np.empty(attr.get_space().shape, attr.get_type().dtype)
    attr.read(out)
    value = out[()]
    return value.decode("utf-8") if isinstance(value, bytes) else str(value)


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
            try:
                return spec.read(self, oid, location, version, _from_json(scalars))
            except DecodeError:
                raise
            except H5_READ_ERRORS as error:
                raise self._fail(location, error) from None
        arrays, packed, inline = _nested_parts(tag)
        if arrays is None:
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
                if name not in spec.optional and version == spec.version:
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
            return spec.cls(**values)
        except FieldCalError as error:
            self.problem(location, f"holds an invalid {spec.name}: {error.message}")
        except (TypeError, ValueError, KeyError, AttributeError) as error:
            self.problem(location, f"holds an incomplete or invalid {spec.name} ({error})")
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
        if not isinstance(length, int):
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
                if name in spec.optional:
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
#: Translating a compound HDF5 type to numpy costs as much as reading ten attributes; the
#: same few layouts repeat in every posture, and comparing types (H5Tequal) is cheap.
_PACK_LAYOUTS: dict[tuple[int, int], list] = {}


def _pack_layout(tid) -> tuple[np.dtype, object] | None:
    """The numpy dtype and memory type to read a packed-array attribute of file type
    ``tid``, or None if it is not one (a compound of numeric and boolean arrays)."""
    if tid.get_class() != h5py.h5t.COMPOUND:
        return None
    key = (tid.get_size(), tid.get_nmembers())
    known = _PACK_LAYOUTS.setdefault(key, [])
    for memory_type, dtype in known:
        if tid == memory_type:
            return dtype, memory_type
    dtype = tid.dtype
    for name in dtype.names:
        member = dtype.fields[name][0]
        if member.subdtype is None or member.base.kind not in "biuf":
            return None
    if len(known) >= 64:
        known.clear()
    memory_type = h5py.h5t.py_create(dtype, logical=True)
    known.append((memory_type, dtype))
    return dtype, memory_type


class _PackedArrays:
    """An object's packed-array attribute, read on first use and then shared by every value
    described in its tag."""

    __slots__ = ("_failed", "_location", "_names", "_oid", "_reader", "_value")

    def __init__(self, reader: Reader, oid, location: str) -> None:
        self._reader, self._oid, self._location = reader, oid, location
        self._value = None
        self._names: frozenset[str] = frozenset()
        self._failed = False

    def get(self, key: str, location: str) -> np.ndarray:
        if self._value is None:
            self._load()
        if key not in self._names:
            self._reader.problem(location, "is missing")
            raise DecodeError
        out = self._value[key]
        out.flags.writeable = False
        return out

    def _load(self) -> None:
        if self._failed:
            raise DecodeError
        self._failed = True  # until it has been read
        where = _join(self._location, PACK_ATTR)
        try:
            if self._oid is None or not h5py.h5a.exists(self._oid, PACK_ATTR.encode()):
                self._reader.problem(where, "is missing")
                raise DecodeError
            attr = h5py.h5a.open(self._oid, PACK_ATTR.encode())
            layout = _pack_layout(attr.get_type())
            if layout is None or attr.get_space().shape != ():
                self._reader.problem(where, "holds data of an unexpected type")
                raise DecodeError
            dtype, memory_type = layout
            value = np.empty((), dtype)
            attr.read(value, mtype=memory_type)
        except DecodeError:
            raise
        except H5_READ_ERRORS as error:
            raise self._reader._fail(where, error) from None
        self._value, self._names, self._failed = value, frozenset(dtype.names), False


def _h5_message(error: Exception) -> str:
    """The informative part of an h5py error ("Unable to ... (the reason)")."""
    text = str(error).strip().strip("'\"")
    return text[:200] if text else type(error).__name__
