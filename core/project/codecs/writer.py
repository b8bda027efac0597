"""Writing: frozen dataclasses, containers, tables and arrays into an open HDF5 file."""

from __future__ import annotations

import json
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field

import h5py
import numpy as np

from core.project.codecs.packing import _INLINE_TEXT_BUDGET, _PACKED, _Pack
from core.project.codecs.registry import REGISTRY, Registry, TypeSpec, _column_kind
from core.project.codecs.values import (
    _INLINE_MAX_ITEMS,
    PACK_ATTR,
    TAG_ATTR,
    _homogeneous_kind,
    _jsonable,
    encode_text,
    escape_key,
    is_scalar,
    write_text_attribute,
)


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
        scalars, packed, inline, separate, children = {}, [], {}, [], []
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
                children.append(name)
        tag = {"type": spec.name, "version": spec.version, "fields": scalars}
        if packed:
            tag["packed"] = packed
        if inline:
            tag["inline"] = inline
        if separate:
            tag["arrays"] = separate
        if children:  # listed, so that a child deleted by another tool is noticed
            tag["children"] = children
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
        tag = {"container": "table", "type": spec.name, "version": spec.version}
        # The columns are listed, so that one deleted by another tool is noticed.
        self.tag(group, {**tag, "length": len(rows), "columns": list(spec.fields)})

    def _write_column(self, parent, name: str, column: list, kind: type):
        if kind is str:
            data = [encode_text(v).encode("utf-8") for v in column]
            width = max((len(d) for d in data), default=1) or 1
            return self.write_array(
                parent, name, np.array(data, dtype=h5py.string_dtype("utf-8", width))
            )
        dtype = {bool: np.bool_, int: np.int64, float: np.float64}[kind]
        return self.write_array(parent, name, np.array(column, dtype=dtype))
