"""Packed arrays: the small arrays of one HDF5 object, and of the records described inside
it, stored together as one compound attribute (``fieldcal.arrays``)."""

from __future__ import annotations

import h5py
import numpy as np

from core.project.codecs.values import H5_READ_ERRORS, PACK_ATTR, DecodeError, _join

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

    def __init__(self, reader, oid, location: str) -> None:
        # ``reader``: the Reader reading the object (its problems, its error wording).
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
