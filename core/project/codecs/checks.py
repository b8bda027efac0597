"""What every record read from a file is checked for before it is built: the type of each
field, finite covariances, and the shapes its registration declares.

A file changed by another HDF5 tool (a tag edited by hand, an attribute reshaped, a NaN
pasted in) must give a clear problem at open, not an ``AttributeError`` three screens later
or a wrong number. The checks run for every registered type, from what the type already
says about itself:

* **types**, from the dataclass's annotations: ``float`` takes ints and floats (never
  bools), ``int`` ints, ``str`` text, ``tuple[X, ...]`` tuples of X, ``dict[str, X]``
  mappings, ``np.ndarray`` arrays, a registered dataclass an instance of it, ``X | None``
  either; annotations it cannot judge (``Any``, type variables) let any value through;
* **finite covariances**: an array field named ``covariance…`` or ``…_covariance(s)`` must be
  finite (a NaN there makes every uncertainty derived from it NaN) and square in its last
  two axes;
* **shapes**, where the registration gives them (``shapes={"sigma": ("n", 2)}``): an int is
  a fixed length, a name a length that must agree across the record's fields.

The record's own ``__init__`` then runs its own validation on top.
"""

from __future__ import annotations

import dataclasses
import functools
import types
import typing
from collections.abc import Mapping, Sequence

import numpy as np

Shape = tuple  # of int (a fixed length) and str (a length shared by name within a record)


@functools.cache
def field_hints(cls: type) -> dict[str, object]:
    """The resolved annotations of ``cls``'s fields; empty where they cannot be resolved
    (then only the covariance and shape checks run)."""
    try:
        hints = typing.get_type_hints(cls)
    except (NameError, TypeError, AttributeError):
        return {}
    return {f.name: hints[f.name] for f in dataclasses.fields(cls) if f.name in hints}


def check_fields(cls: type, values: Mapping, shapes: Mapping[str, Shape]) -> list[tuple]:
    """Problems of the field values of a record of ``cls`` about to be built, as
    (field name, message) pairs; empty when all is well."""
    problems = []
    hints = field_hints(cls)
    for name, value in values.items():
        hint = hints.get(name)
        if hint is not None:
            expected = _mismatch(value, hint)
            if expected is not None:
                problems.append((name, f"holds {_describe(value)} where {expected} belongs"))
                continue
        if _is_covariance(name) and isinstance(value, np.ndarray):
            message = _covariance_problem(value)
            if message:
                problems.append((name, message))
    problems += _shape_problems(values, shapes)
    return problems


# ---------------------------------------------------------------------------- types
def _mismatch(value, hint) -> str | None:
    """None when ``value`` fits the annotation ``hint``, else what was expected."""
    if hint is typing.Any or hint is object or isinstance(hint, typing.TypeVar):
        return None
    if hint is None or hint is type(None):
        return None if value is None else "nothing (None)"
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin is typing.Union or origin is types.UnionType:
        misses = [_mismatch(value, a) for a in args]
        return None if None in misses else " or ".join(m for m in misses if m)
    if origin is typing.Literal:
        return None if value in args else "one of " + ", ".join(map(repr, args))
    if hint is bool:
        return None if isinstance(value, (bool, np.bool_)) else "true or false"
    if hint is int:
        return None if _is_int(value) else "a whole number"
    if hint is float:
        is_number = _is_int(value) or isinstance(value, (float, np.floating))
        return None if is_number else "a number"
    if hint is str:
        return None if isinstance(value, str) else "text"
    if origin is tuple:
        return _tuple_mismatch(value, args)
    if origin in (dict, Mapping, typing.Mapping) or hint in (dict, Mapping):
        return _mapping_mismatch(value, args)
    if origin in (list, Sequence) or hint is list:
        return None if isinstance(value, (list, tuple)) else "a list"
    if hint is tuple:
        return None if isinstance(value, tuple) else "a tuple"
    if isinstance(hint, type):
        if hint is np.ndarray or issubclass(hint, np.ndarray):
            return None if isinstance(value, np.ndarray) else "an array"
        return None if isinstance(value, hint) else f"a {hint.__name__}"
    if origin is np.ndarray:
        return None if isinstance(value, np.ndarray) else "an array"
    return None  # an annotation this check cannot judge (Callable, a forward reference …)


def _is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _tuple_mismatch(value, args) -> str | None:
    if not isinstance(value, tuple):
        return "a tuple"
    if len(args) == 2 and args[1] is Ellipsis:
        for item in value:
            miss = _mismatch(item, args[0])
            if miss is not None:
                return f"a tuple of {miss.removeprefix('a ').removeprefix('an ')} items"
        return None
    if args and args != ((),):
        if len(value) != len(args):
            return f"a tuple of {len(args)} items"
        for item, arg in zip(value, args, strict=True):
            miss = _mismatch(item, arg)
            if miss is not None:
                return f"a tuple whose items are {miss}"
    return None


def _mapping_mismatch(value, args) -> str | None:
    if not isinstance(value, Mapping):
        return "a mapping"
    if len(args) == 2:
        for key, item in value.items():
            if _mismatch(key, args[0]) is not None or _mismatch(item, args[1]) is not None:
                return f"a mapping whose entry {key!r} is of another kind"
    return None


def _describe(value) -> str:
    if isinstance(value, np.ndarray):
        return f"an array of shape {value.shape}"
    if value is None:
        return "nothing (None)"
    if isinstance(value, (bool, np.bool_)):
        return f"the truth value {bool(value)}"
    if isinstance(value, str):
        return f"the text {value[:40]!r}"
    if isinstance(value, (int, float, np.number)):
        return f"the number {value!r}"
    return f"a {type(value).__name__}"


# ---------------------------------------------------------------------------- arrays
def _is_covariance(name: str) -> bool:
    """``covariance``, ``covariance_apriori``, ``station_covariance(s)``: one matrix or a
    stack of them."""
    return name.startswith("covariance") or name.endswith(("_covariance", "_covariances"))


def _covariance_problem(value: np.ndarray) -> str:
    if value.size == 0:
        return ""
    if value.dtype.kind not in "fiu":
        return f"is a covariance of {value.dtype} values, not numbers"
    if value.ndim < 2 or value.shape[-1] != value.shape[-2]:
        return f"is a covariance of shape {value.shape}, which is not square"
    if not np.all(np.isfinite(value)):
        bad = int(np.count_nonzero(~np.isfinite(value)))
        return f"is a covariance holding {bad} NaN or infinite value(s)"
    return ""


def _shape_problems(values: Mapping, shapes: Mapping[str, Shape]) -> list[tuple]:
    problems, sizes = [], {}
    for name, shape in shapes.items():
        value = values.get(name)
        if not isinstance(value, np.ndarray):
            continue
        wanted = "(" + ", ".join(map(str, shape)) + ("," if len(shape) == 1 else "") + ")"
        if value.ndim != len(shape):
            problems.append((name, f"has shape {value.shape}, not {wanted}"))
            continue
        for axis, (length, size) in enumerate(zip(value.shape, shape, strict=True)):
            if isinstance(size, int) and length != size:
                problems.append((name, f"has shape {value.shape}, not {wanted}"))
                break
            if isinstance(size, str):
                first = sizes.setdefault(size, (length, name, axis))
                if first[0] != length:
                    problems.append(
                        (
                            name,
                            f"has shape {value.shape}, not {wanted} with {size} = {first[0]} "
                            f"(from {first[1]})",
                        )
                    )
                    break
    return problems
