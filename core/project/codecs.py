"""Frozen dataclasses ↔ HDF5, generically, through a registry of allowed types.

A result type becomes storable by one call, ``register(Cls, "fieldcal.Name", version)``;
its init fields are written by kind, and read back by the same rules:

=============================  ===============================================================
Python value                   HDF5
=============================  ===============================================================
``None``                       attribute holding an empty (null) dataspace
bool, int, float, str          scalar attribute (bool as HDF5 enum, int64, float64, UTF-8)
tuple of str / bool / int /    1-D attribute array of that kind (an empty tuple: empty float64
float (one kind)               array)
numpy array                    dataset: compact layout (data inside the checksummed object
                               header) when small, chunked + compressed + Fletcher-32 when
                               large, contiguous in between; compound dtypes map directly
other tuple or list            group, ``_container`` = "tuple" / "list", ``_length``; element
                               ``i`` under the name ``"i"`` (attribute or child)
dict / Mapping (str keys)      group, ``_container`` = "dict", ``_keys`` in order; each value
                               under its (escaped) key
tuple of a *table* type        group, ``_container`` = "table", one dataset per field (the log)
registered dataclass           group (or, with a custom writer, a dataset) tagged ``_type``
                               and ``_version``; fields under their names
=============================  ===============================================================

Names starting with ``_`` are reserved for these tags. Reading never trusts the file: every
failure becomes a :class:`~core.project.errors.Problem` with the HDF5 path, the reader goes on
with the next field, and a record is built (through its own ``__init__``, so its validation
runs) only when all its fields were read. Older type versions are upgraded field by field
with the functions given at registration.
"""

from __future__ import annotations

import dataclasses
import re
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import h5py
import numpy as np

from core.errors import FieldCalError
from core.project.errors import Problem

TYPE_ATTR = "_type"
VERSION_ATTR = "_version"
CONTAINER_ATTR = "_container"
LENGTH_ATTR = "_length"
KEYS_ATTR = "_keys"

_SCALAR_TYPES = (bool, int, float, str)
# h5py raises these for damaged or unexpected HDF5 content (a failed checksum opens as KeyError).
H5_READ_ERRORS = (OSError, KeyError, RuntimeError, ValueError, TypeError, IndexError)


class DecodeError(Exception):
    """Internal: a node could not be decoded; its problems are already recorded."""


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
        ``write(writer, parent, name, value)`` / ``read(reader, node, version)`` replace the
        generic field-by-field form (used for raw events, which are streamed).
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
        for f in init_fields:
            if f.name.startswith("_"):
                raise ValueError(f"field {f.name!r} of {cls.__name__}: '_' names are reserved")
        optional = frozenset(
            f.name
            for f in init_fields
            if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
        )
        if table:
            hints = typing.get_type_hints(cls)
            for f in init_fields:
                if hints[f.name] not in _SCALAR_TYPES:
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


REGISTRY = Registry()
register = REGISTRY.register


# ---------------------------------------------------------------------------- text
# HDF5 strings end at a NUL character. Text that contains one (a garbled imported file name)
# is stored behind a private-use marker with NUL and the marker escaped, so nothing is lost.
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


# ---------------------------------------------------------------------------- names
def escape_key(key: str) -> str:
    """A dict key as an HDF5 link/attribute name: no '/', no reserved '_' start, not '.'."""
    out = key.replace("%", "%25").replace("/", "%2F").replace("\x00", "%00")
    if out.startswith("_"):
        out = "%5F" + out[1:]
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
    compress_above: int = 256 * 1024  # bytes: chunked, compressed, Fletcher-32
    event_chunk: int = 32768  # rows per chunk of an events dataset


@dataclass
class Writer:
    """Writes values into an open, writable h5py file."""

    file: h5py.File
    registry: Registry = REGISTRY
    options: WriteOptions = field(default_factory=WriteOptions)
    #: Raw-event blocks written, {block_id: dataset path}; filled by the raw-events writer.
    blocks: dict = field(default_factory=dict)
    #: "embed": raw events become datasets of this file (a project); "reference": events
    #: already on disk elsewhere are referred to (an autosave, next to its spool).
    events_mode: str = "embed"
    #: CRC-32 of each event block streamed (not copied) into this file, for verification.
    checksums: dict = field(default_factory=dict)
    #: Files that raw events are copied from, opened once per save.
    sources: dict = field(default_factory=dict)

    def open_source(self, path: str) -> h5py.File:
        source = self.sources.get(path)
        if source is None:
            # locking=False: we never write these files in place (see core.project.store).
            source = h5py.File(path, "r", locking=False)
            self.sources[path] = source
        return source

    def close_sources(self) -> None:
        for source in self.sources.values():
            source.close()
        self.sources.clear()

    def group(self, parent: h5py.Group, name: str) -> h5py.Group:
        return parent.create_group(name, track_order=True)

    def write(self, parent: h5py.Group, name: str, value) -> None:
        """Store ``value`` under ``name`` in ``parent`` (as attribute, dataset or group)."""
        if value is None:
            parent.attrs[name] = h5py.Empty("f8")
        elif isinstance(value, (bool, np.bool_)):
            parent.attrs[name] = np.bool_(value)
        elif isinstance(value, (int, np.integer)):
            parent.attrs[name] = np.int64(value)
        elif isinstance(value, (float, np.floating)):
            parent.attrs[name] = np.float64(value)
        elif isinstance(value, str):
            parent.attrs[name] = encode_text(value)
        elif isinstance(value, np.ndarray):
            self.write_array(parent, name, value)
        elif isinstance(value, (tuple, list)):
            self._write_sequence(parent, name, value)
        elif isinstance(value, Mapping):
            self._write_mapping(parent, name, value)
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
        """Write a dataclass's fields into ``group`` and tag it with its type."""
        spec = spec or self.registry.by_class(type(value))
        if spec is None:
            raise TypeError(f"{type(value).__name__} is not a registered project type")
        group.attrs[TYPE_ATTR] = spec.name
        group.attrs[VERSION_ATTR] = np.int64(spec.version)
        for name in spec.fields:
            self.write(group, name, getattr(value, name))

    def write_array(self, parent: h5py.Group, name: str, value: np.ndarray, *, rows=None):
        arr = np.asarray(value)
        if arr.dtype.kind in "OUSM":
            raise TypeError(f"{name!r}: arrays of {arr.dtype} cannot be stored; use a tuple")
        opts = self.options
        if arr.size and arr.nbytes >= opts.compress_above:
            chunks = True if rows is None else (min(rows, arr.shape[0]), *arr.shape[1:])
            return parent.create_dataset(name, data=arr, **self.compressed(chunks))
        if arr.size and arr.nbytes <= opts.compact_below:
            dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
            dcpl.set_layout(h5py.h5d.COMPACT)
            return parent.create_dataset(name, data=arr, dcpl=dcpl)
        return parent.create_dataset(name, data=arr)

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
        kind = _homogeneous_scalar_kind(value) if isinstance(value, tuple) else None
        if kind is not None:
            if kind is str:
                texts = [encode_text(v) for v in value]
                parent.attrs.create(name, texts, dtype=h5py.string_dtype())
            else:
                dtype = {bool: np.bool_, int: np.int64, float: np.float64}[kind]
                parent.attrs[name] = np.array(value, dtype=dtype)
            return
        table = self._table_spec(value)
        if table is not None:
            self._write_table(self.group(parent, name), value, table)
            return
        group = self.group(parent, name)
        group.attrs[CONTAINER_ATTR] = "tuple" if isinstance(value, tuple) else "list"
        group.attrs[LENGTH_ATTR] = np.int64(len(value))
        for i, item in enumerate(value):
            self.write(group, str(i), item)

    def _table_spec(self, value) -> TypeSpec | None:
        if not value:
            return None
        spec = self.registry.by_class(type(value[0]))
        if spec is None or not spec.table or not isinstance(value, tuple):
            return None
        return spec if all(type(v) is spec.cls for v in value) else None

    def _write_table(self, group, rows, spec: TypeSpec) -> None:
        group.attrs[CONTAINER_ATTR] = "table"
        group.attrs[TYPE_ATTR] = spec.name
        group.attrs[VERSION_ATTR] = np.int64(spec.version)
        group.attrs[LENGTH_ATTR] = np.int64(len(rows))
        hints = typing.get_type_hints(spec.cls)
        for name in spec.fields:
            column = [getattr(r, name) for r in rows]
            kind = hints[name]
            if kind is str:
                texts = [encode_text(v) for v in column]
                group.create_dataset(name, data=texts, dtype=h5py.string_dtype())
            else:
                dtype = {bool: np.bool_, int: np.int64, float: np.float64}[kind]
                group.create_dataset(name, data=np.array(column, dtype=dtype))

    def _write_mapping(self, parent, name, value: Mapping) -> None:
        group = self.group(parent, name)
        group.attrs[CONTAINER_ATTR] = "dict"
        keys = list(value)
        for key in keys:
            if not isinstance(key, str):
                raise TypeError(f"{name!r}: dict keys must be str, not {type(key).__name__}")
        group.attrs.create(KEYS_ATTR, [encode_text(k) for k in keys], dtype=h5py.string_dtype())
        for key in keys:
            self.write(group, escape_key(key), value[key])


def _homogeneous_scalar_kind(value: tuple):
    """str/bool/int/float when every element is of that one kind (an empty tuple: float)."""
    if not value:
        return float
    first = value[0]
    for kind in (bool, str):
        if all(isinstance(v, (kind, np.bool_) if kind is bool else kind) for v in value):
            return kind
    if isinstance(first, (bool, np.bool_)):
        return None
    if all(isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) for v in value):
        return int
    if all(isinstance(v, (float, np.floating)) for v in value):
        return float
    return None


# ---------------------------------------------------------------------------- reading
@dataclass
class Reader:
    """Reads values back, recording every problem instead of stopping at the first."""

    file: h5py.File
    registry: Registry = REGISTRY
    problems: list = field(default_factory=list)
    #: The path of the file on disk (raw-event references point there).
    path: str = ""

    def problem(self, location: str, message: str, severity: str = "error") -> None:
        self.problems.append(Problem(location, message, severity))

    # -- entry points
    def read_member(self, parent: h5py.Group, name: str):
        """The value stored under ``name`` in ``parent``; raises DecodeError if unreadable."""
        location = f"{parent.name.rstrip('/')}/{name}"
        try:
            if name in parent.attrs:
                return self.read_attribute(parent.attrs[name], location)
            node = parent[name]
        except DecodeError:
            raise
        except H5_READ_ERRORS as error:
            self.problem(location, f"cannot be read ({_h5_message(error)})")
            raise DecodeError from None
        return self.read_node(node)

    def has_member(self, parent: h5py.Group, name: str) -> bool:
        try:
            return name in parent.attrs or name in parent
        except H5_READ_ERRORS:
            return False

    def read_node(self, node):
        """Decode a dataset or group (tagged type, container, or plain array)."""
        location = node.name
        try:
            attrs = node.attrs
            type_name = _as_str(attrs[TYPE_ATTR]) if TYPE_ATTR in attrs else None
            container = _as_str(attrs[CONTAINER_ATTR]) if CONTAINER_ATTR in attrs else None
        except H5_READ_ERRORS as error:
            self.problem(location, f"cannot be read ({_h5_message(error)})")
            raise DecodeError from None
        if container == "table":
            return self._read_table(node, type_name)
        if container is not None:
            return self._read_container(node, container)
        if type_name is not None:
            return self.read_typed(node, type_name)
        if isinstance(node, h5py.Dataset):
            return self.read_array(node)
        self.problem(location, "is a group without a type or container tag")
        raise DecodeError

    def read_typed(self, node, type_name: str, expected: type | None = None):
        spec = self.registry.by_name(type_name)
        if spec is None:
            self.problem(node.name, f"holds an object of unknown type {type_name!r}")
            raise DecodeError
        if expected is not None and not issubclass(spec.cls, expected):
            self.problem(node.name, f"holds a {type_name}, expected {expected.__name__}")
            raise DecodeError
        version = self._stored_version(node, spec)
        if spec.read is not None:
            try:
                return spec.read(self, node, version)
            except DecodeError:
                raise
            except H5_READ_ERRORS as error:
                self.problem(node.name, f"cannot be read ({_h5_message(error)})")
                raise DecodeError from None
        return self.read_fields(node, spec, version)

    def read_fields(self, group: h5py.Group, spec: TypeSpec, version: int | None = None):
        """Build ``spec.cls`` from the fields stored in ``group``."""
        version = spec.version if version is None else version
        values = {}
        failed = False
        for name in spec.fields:
            if not self.has_member(group, name):
                if name not in spec.optional and version == spec.version:
                    self.problem(f"{group.name.rstrip('/')}/{name}", "is missing")
                    failed = True
                continue
            try:
                values[name] = self.read_member(group, name)
            except DecodeError:
                failed = True
        if failed:
            raise DecodeError
        return self._construct(group.name, spec, values, version)

    def _construct(self, location: str, spec: TypeSpec, values: dict, version: int):
        try:
            for v in range(version, spec.version):
                values = spec.upgrades[v](dict(values))
            return spec.cls(**values)
        except FieldCalError as error:
            self.problem(location, f"holds an invalid {spec.name}: {error.message}")
        except (TypeError, ValueError, KeyError) as error:
            self.problem(location, f"holds an incomplete or invalid {spec.name} ({error})")
        raise DecodeError

    def _stored_version(self, node, spec: TypeSpec) -> int:
        try:
            version = int(node.attrs[VERSION_ATTR]) if VERSION_ATTR in node.attrs else 1
        except H5_READ_ERRORS:
            version = -1
        if version > spec.version:
            self.problem(
                node.name,
                f"holds {spec.name} version {version}, newer than this program's {spec.version}",
            )
            raise DecodeError
        if version < 1:
            self.problem(node.name, f"has an invalid {VERSION_ATTR} for {spec.name}")
            raise DecodeError
        return version

    # -- kinds
    def read_attribute(self, value, location: str):
        if isinstance(value, h5py.Empty):
            return None
        if isinstance(value, (np.bool_, bool)):
            return bool(value)
        if isinstance(value, np.integer):
            return int(value)
        if isinstance(value, np.floating):
            return float(value)
        if isinstance(value, (str, bytes)):
            return _as_str(value)
        if isinstance(value, np.ndarray) and value.ndim == 1:
            if value.dtype.kind == "O":
                return tuple(_as_str(v) for v in value)
            if value.dtype.kind == "b":
                return tuple(bool(v) for v in value)
            if value.dtype.kind in "iu":
                return tuple(int(v) for v in value)
            if value.dtype.kind == "f":
                return tuple(float(v) for v in value)
        self.problem(location, f"is an attribute of an unexpected kind ({type(value).__name__})")
        raise DecodeError

    def read_array(self, dataset: h5py.Dataset) -> np.ndarray:
        try:
            arr = np.asarray(dataset[()])
        except H5_READ_ERRORS as error:
            self.problem(dataset.name, f"cannot be read ({_h5_message(error)})")
            raise DecodeError from None
        arr.flags.writeable = False
        return arr

    def _read_container(self, group, container: str):
        location = group.name
        if container in ("tuple", "list"):
            try:
                length = int(group.attrs[LENGTH_ATTR])
            except H5_READ_ERRORS:
                self.problem(location, f"is a {container} without a valid {LENGTH_ATTR}")
                raise DecodeError from None
            items, failed = [], False
            for i in range(length):
                if not self.has_member(group, str(i)):
                    self.problem(f"{location}/{i}", "is missing")
                    failed = True
                    continue
                try:
                    items.append(self.read_member(group, str(i)))
                except DecodeError:
                    failed = True
            if failed:
                raise DecodeError
            return tuple(items) if container == "tuple" else items
        if container == "dict":
            return self.read_mapping(group)
        self.problem(location, f"has an unknown container kind {container!r}")
        raise DecodeError

    def read_mapping(self, group, *, salvage: bool = False) -> dict:
        """A dict container. With ``salvage``, entries that fail are left out (and reported)
        instead of failing the whole dict — for the top-level record collections."""
        try:
            keys = [_as_str(k) for k in group.attrs[KEYS_ATTR]]
        except H5_READ_ERRORS:
            self.problem(group.name, f"is a dict without readable {KEYS_ATTR}")
            raise DecodeError from None
        out, failed = {}, False
        for key in keys:
            name = escape_key(key)
            if not self.has_member(group, name):
                self.problem(f"{group.name}/{name}", "is missing")
                failed = True
                continue
            try:
                out[key] = self.read_member(group, name)
            except DecodeError:
                failed = True
        if failed and not salvage:
            raise DecodeError
        return out

    def _read_table(self, group, type_name: str | None):
        spec = self.registry.by_name(type_name) if type_name else None
        if spec is None or not spec.table:
            self.problem(group.name, f"is a table of unknown type {type_name!r}")
            raise DecodeError
        version = self._stored_version(group, spec)
        try:
            length = int(group.attrs[LENGTH_ATTR])
            columns = {}
            for name in spec.fields:
                if name not in group:
                    if name in spec.optional:
                        continue
                    self.problem(f"{group.name}/{name}", "is missing")
                    raise DecodeError
                data = group[name][()]
                if len(data) != length:
                    self.problem(f"{group.name}/{name}", f"has {len(data)} rows, not {length}")
                    raise DecodeError
                columns[name] = data
        except H5_READ_ERRORS as error:
            self.problem(group.name, f"cannot be read ({_h5_message(error)})")
            raise DecodeError from None
        hints = typing.get_type_hints(spec.cls)
        convert = {str: _as_str, bool: bool, int: int, float: float}
        rows = []
        for i in range(length):
            values = {n: convert[hints[n]](c[i]) for n, c in columns.items()}
            rows.append(self._construct(f"{group.name}[{i}]", spec, values, version))
        return tuple(rows)


def _as_str(value) -> str:
    if isinstance(value, bytes):
        value = value.decode("utf-8", errors="replace")
    return decode_text(str(value))


def _h5_message(error: Exception) -> str:
    """The informative part of an h5py error ("Unable to ... (the reason)")."""
    text = str(error).strip().strip("'\"")
    return text[:200] if text else type(error).__name__
