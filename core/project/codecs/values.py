"""Values of the project format: what goes into a tag (scalars as JSON), text attributes,
text with NUL characters, dict keys as link names, HDF5 paths and error texts."""

from __future__ import annotations

import re
from collections.abc import Mapping

import h5py
import numpy as np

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


def _h5_message(error: Exception) -> str:
    """The informative part of an h5py error ("Unable to ... (the reason)")."""
    text = str(error).strip().strip("'\"")
    return text[:200] if text else type(error).__name__
