"""Parameter NamedTuples handed to compiled kernels as one-element record arrays.

The laws' constants live in NamedTuples (:class:`~.controller.TorqueCurve`, :class:`~.controller.PitchLaw`,
:class:`~.estimator.EstimatorLaw`, the wake models' constants, ...), which numba compiles as well
as numpy reads them. A kernel called from Python takes them as a record array instead: numba types
an array argument in its C dispatcher in well under a microsecond, a NamedTuple of 40 floats in
Python in about 5 (as much as a whole control step of one farm). :func:`as_record` packs a
NamedTuple (nested ones too) into a record whose dtype follows its type hints, and :func:`unpack`,
called in compiled code, turns the record back into the NamedTuple, field by field by name: the
kernels read ``k.curve.rated_power`` and never a position, and a value's bits are unchanged.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any, NamedTuple, get_type_hints

import numpy as np
from numba import types
from numba.extending import overload
from numba.np.numpy_support import as_dtype

__all__ = ["as_record", "record_dtype", "unpack"]

_CLASSES: dict[np.dtype, type] = {}
"""The NamedTuple class of every record dtype made here (what :func:`unpack` rebuilds)."""


def _is_named_tuple(t: Any) -> bool:
    return isinstance(t, type) and issubclass(t, tuple) and hasattr(t, "_fields")


@lru_cache(maxsize=None)
def record_dtype(cls: type[NamedTuple]) -> np.dtype:
    """The record dtype of a NamedTuple class: an ``int`` field as int64, a NamedTuple as a nested
    record, anything else as float64."""
    fields: list[tuple[str, Any]] = []
    for name, hint in get_type_hints(cls).items():
        if _is_named_tuple(hint):
            fields.append((name, record_dtype(hint)))
        else:
            fields.append((name, np.int64 if hint is int else np.float64))
    dtype = np.dtype(fields)
    _CLASSES[dtype] = cls
    return dtype


def _plain(value: tuple) -> tuple:
    return tuple(_plain(v) if isinstance(v, tuple) else v for v in value)


def as_record(value: NamedTuple) -> np.ndarray:
    """A one-element record array holding ``value`` (a NamedTuple, nested ones included)."""
    return np.array([_plain(value)], dtype=record_dtype(type(value)))


def unpack(record: Any) -> NamedTuple:
    """The NamedTuple a record of :func:`as_record` holds (``record`` is its element ``[0]``);
    compiled code gets its numba twin, which builds the tuple from the record's fields."""
    cls = _CLASSES[record.dtype]
    hints = get_type_hints(cls)
    return cls(*(unpack(record[f]) if _is_named_tuple(hints[f]) else record[f].item() for f in cls._fields))


def _constructor(cls: type, path: str, names: dict[str, Any]) -> str:
    """Source of an expression that builds ``cls`` from the record at ``path``."""
    hints = get_type_hints(cls)
    names[f"_{cls.__name__}"] = cls
    parts = [_constructor(hints[f], f"{path}.{f}", names) if _is_named_tuple(hints[f]) else f"{path}.{f}"
             for f in cls._fields]
    return f"_{cls.__name__}({', '.join(parts)})"


@overload(unpack, inline="always")
def _unpack_record(record):  # pragma: no cover - run by numba's compiler
    if not isinstance(record, types.Record):
        return None
    names: dict[str, Any] = {}
    source = f"def impl(record):\n    return {_constructor(_CLASSES[as_dtype(record)], 'record', names)}\n"
    exec(source, names)  # noqa: S102 - the source is built from a NamedTuple's field names only
    return names["impl"]
