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

from core.project.codecs.packing import _PACK_BUDGET, _Pack, _PackedArrays
from core.project.codecs.reader import Reader
from core.project.codecs.registry import REGISTRY, Registry, TypeSpec, register
from core.project.codecs.values import (
    H5_READ_ERRORS,
    PACK_ATTR,
    TAG_ATTR,
    DecodeError,
    decode_text,
    encode_text,
    escape_key,
    fixed_utf8,
    is_scalar,
    read_text_attribute,
    write_text_attribute,
)
from core.project.codecs.writer import WriteOptions, Writer

__all__ = [
    "H5_READ_ERRORS",
    "PACK_ATTR",
    "REGISTRY",
    "TAG_ATTR",
    "_PACK_BUDGET",
    "DecodeError",
    "Reader",
    "Registry",
    "TypeSpec",
    "WriteOptions",
    "Writer",
    "_Pack",
    "_PackedArrays",
    "decode_text",
    "encode_text",
    "escape_key",
    "fixed_utf8",
    "is_scalar",
    "read_text_attribute",
    "register",
    "write_text_attribute",
]
