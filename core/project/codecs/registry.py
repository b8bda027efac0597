"""The registry of the types a project file may hold, by class and by stored name."""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from core.project.codecs.values import _SCALAR_TYPES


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
    #: Declared array shapes, checked on reading (see :mod:`core.project.codecs.checks`).
    shapes: Mapping[str, tuple] = dataclasses.field(default_factory=dict)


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
        shapes: Mapping[str, tuple] | None = None,
    ) -> TypeSpec:
        """Allow ``cls`` in project files under the stored type ``name`` at ``version``.

        ``upgrades[v]`` turns the field dict of version ``v`` into that of ``v + 1``.
        ``table=True`` (fields all str/int/float/bool) stores tuples of it column-wise.
        ``write(writer, parent, name, value)`` / ``read(reader, oid, location, version,
        fields)`` (``oid`` a low-level h5py identifier) replace the generic form (used for
        raw events, which are streamed). ``shapes[field]`` is the shape of an array field,
        checked on reading: ints are fixed lengths, names lengths that must agree across the
        record's fields (``{"residuals": ("n", 2), "used": ("n",)}``).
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
        unknown = set(shapes or {}) - {f.name for f in init_fields}
        if unknown:
            raise ValueError(f"{name}: shapes of unknown fields {sorted(unknown)}")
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
            dict(shapes or {}),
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
