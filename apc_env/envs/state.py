"""An env's episode state as a JSON tree plus numpy arrays: saved and restored without pickle.

An exact training resume needs the envs as they were mid-episode: the core's farm state (a
dataclass of arrays and nested dataclasses), the episode bookkeeping and every generator.
:func:`to_tree` turns such a value into a JSON-able tree and puts each array into a dict
(which the caller saves as an ``.npz`` and reads back with ``allow_pickle=False``);
:func:`from_tree` rebuilds the value. Classes come from a *template*, the same object's
current value (an env of the same config after a reset), never from the file: a file can
only fill the dataclasses the env already holds, with numbers and arrays.

The walk is generic, so the core's ``FarmState`` may change its fields without this module
changing. Supported: ndarrays (not object arrays), numpy scalars, bool / int / float / str /
None, dataclass instances, list / tuple / dict (str keys) / deque, numpy Generators. Anything
else is a ``TypeError`` naming its path: a new kind of state has to be taught here first.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from apc_env.core.state import DERIVED
from apc_env.loader import FieldError, check_keys

__all__ = ["array_keys", "copy_generator", "core_dataclasses", "from_tree", "to_tree"]

_BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")
"""numpy bit generators a saved Generator may name (looked up in ``np.random`` by this list only)."""
_SCALAR_KINDS = "biuf"
"""numpy scalar kinds a tree may hold: bool, int, unsigned, float."""


def copy_generator(gen: np.random.Generator | None) -> np.random.Generator | None:
    """An independent numpy Generator that draws what ``gen`` would draw next (None stays None).

    The bit generator's state is copied into a new one of its kind: 4-5 times faster than
    ``copy.deepcopy`` (which goes through pickle), for snapshots that copy hundreds of them.
    """
    if gen is None:
        return None
    bits = type(gen.bit_generator)(_COPY_SEED)
    bits.state = gen.bit_generator.state
    return np.random.Generator(bits)


_COPY_SEED = np.random.SeedSequence(0)
"""Seeds the bit generator that :func:`copy_generator` overwrites at once (cheaper than drawing entropy)."""


def to_tree(value: Any, arrays: dict[str, np.ndarray], path: str = "state") -> Any:
    """A JSON-able tree of ``value``; its arrays go into ``arrays`` under their path."""
    if _is_leaf(value):
        return value
    for accepts, save in _SAVERS:
        if accepts(value):
            return save(value, arrays, path)
    raise TypeError(f"{path}: cannot save a {type(value).__name__} (apc_env.envs.state supports arrays, numbers, "
                    "dataclasses, containers and numpy Generators)")


def _save_array(value: np.ndarray, arrays: dict[str, np.ndarray], path: str) -> dict[str, Any]:
    if value.dtype.kind not in _SCALAR_KINDS:
        raise TypeError(f"{path}: cannot save an array of dtype {value.dtype} (numbers and bools only)")
    arrays[path] = np.ascontiguousarray(value)
    return {"~array": path}


def _save_scalar(value: np.generic, arrays: dict[str, np.ndarray], path: str) -> dict[str, Any]:
    if value.dtype.kind not in _SCALAR_KINDS:
        raise TypeError(f"{path}: cannot save a numpy scalar of dtype {value.dtype}")
    return {"~scalar": value.dtype.name, "~value": value.item()}


def _save_generator(value: np.random.Generator, arrays: dict[str, np.ndarray], path: str) -> dict[str, Any]:
    return {"~generator": to_tree(value.bit_generator.state, arrays, f"{path}.bit_generator")}


def _saved_fields(cls: Any) -> list[dataclasses.Field]:
    """The fields a saved dataclass holds: all but those rebuilt on demand (``apc_env.core.state.DERIVED``)."""
    return [f for f in dataclasses.fields(cls) if not f.metadata.get(DERIVED)]


def _save_dataclass(value: Any, arrays: dict[str, np.ndarray], path: str) -> dict[str, Any]:
    fields = {f.name: to_tree(getattr(value, f.name), arrays, f"{path}.{f.name}") for f in _saved_fields(value)}
    return {"~dataclass": type(value).__name__, "~fields": fields}


def _save_deque(value: deque, arrays: dict[str, np.ndarray], path: str) -> dict[str, Any]:
    return {"~deque": _save_items(value, arrays, path), "~maxlen": value.maxlen}


def _save_sequence(value: list | tuple, arrays: dict[str, np.ndarray], path: str) -> dict[str, Any]:
    return {"~list" if isinstance(value, list) else "~tuple": _save_items(value, arrays, path)}


def _save_items(value: Any, arrays: dict[str, np.ndarray], path: str) -> list[Any]:
    return [to_tree(v, arrays, f"{path}[{i}]") for i, v in enumerate(value)]


def _save_dict(value: dict, arrays: dict[str, np.ndarray], path: str) -> dict[str, Any]:
    bad = [k for k in value if not isinstance(k, str)]
    if bad:
        raise TypeError(f"{path}: cannot save a dict with the non-string key {bad[0]!r}")
    return {"~dict": {k: to_tree(v, arrays, f"{path}.{k}") for k, v in value.items()}}


def _of(*kinds: type) -> Callable[[Any], bool]:
    return lambda value: isinstance(value, kinds)


def _is_instance(value: Any) -> bool:
    """A dataclass instance (not a dataclass itself)."""
    return dataclasses.is_dataclass(value) and not isinstance(value, type)


_SAVERS: tuple[tuple[Callable[[Any], bool], Callable[[Any, dict[str, np.ndarray], str], Any]], ...] = (
    (_of(np.ndarray), _save_array),
    (_of(np.generic), _save_scalar),
    (_of(np.random.Generator), _save_generator),
    (_is_instance, _save_dataclass),
    (_of(deque), _save_deque),
    (_of(list, tuple), _save_sequence),
    (_of(dict), _save_dict),
)
"""What :func:`to_tree` saves, tried in order (a leaf, a plain JSON value, is itself)."""


_MARKERS = {
    "~array": {"~array"},
    "~scalar": {"~scalar", "~value"},
    "~generator": {"~generator"},
    "~dataclass": {"~dataclass", "~fields"},
    "~deque": {"~deque", "~maxlen"},
    "~list": {"~list"},
    "~tuple": {"~tuple"},
    "~dict": {"~dict"},
}


def _is_leaf(tree: Any) -> bool:
    """A plain JSON value that a tree stores as itself."""
    return tree is None or isinstance(tree, (bool, int, float, str))


def _entry(tree: Any, path: str) -> tuple[str, Any]:
    """``(kind, body)`` of a saved state entry (one marker key, e.g. ``"~array"``); ValueError otherwise."""
    if not isinstance(tree, dict) or not tree:
        raise ValueError(f"{path}: not a saved state entry")
    kind = next(iter(tree))
    if kind not in _MARKERS or set(tree) != _MARKERS[kind]:
        raise ValueError(f"{path}: not a saved state entry (keys {sorted(tree)})")
    return kind, tree[kind]


def core_dataclasses() -> dict[str, type]:
    """The dataclasses of ``apc_env.core`` by name: what a saved tree may fill where the template
    holds None (state built on demand, such as a lazily computed wake geometry)."""
    import sys

    found: dict[str, type] = {}
    for name, module in list(sys.modules.items()):
        if module is None or not (name == "apc_env.core" or name.startswith("apc_env.core.")):
            continue
        for value in vars(module).values():
            if isinstance(value, type) and dataclasses.is_dataclass(value) and value.__module__.startswith("apc_env.core"):
                found[value.__name__] = value
    return found


def from_tree(tree: Any, arrays: Any, template: Any = None, path: str = "state",
              classes: dict[str, type] | None = None) -> Any:
    """The value that :func:`to_tree` described; ``template`` supplies the classes (ValueError if it does not fit).
    Where the template holds an array, the saved one must have its dtype and number of axes (its
    sizes may differ: a wake history's length depends on the drawn scenario).

    ``arrays`` maps array keys to arrays (a dict or an open ``NpzFile``). Dataclasses are
    rebuilt with :func:`dataclasses.replace` on the template's instance (so its
    ``__post_init__`` checks run) and their non-init fields set back; where the template
    holds None, only a class of ``classes`` (by name, e.g. :func:`core_dataclasses`) is
    built. A Generator of the template is set in place (its identity is kept).
    """
    if _is_leaf(tree):
        return tree
    kind, body = _entry(tree, path)
    return _LOADERS[kind](_Saved(tree, body, arrays, template, path, classes))


@dataclasses.dataclass(frozen=True)
class _Saved:
    """One saved entry being restored: its tree and body, the arrays, the template's value there, the path."""

    tree: dict[str, Any]
    body: Any
    arrays: Any
    template: Any
    path: str
    classes: dict[str, type] | None


def _load_array(e: _Saved) -> np.ndarray:
    if not isinstance(e.body, str) or e.body not in e.arrays:
        raise ValueError(f"{e.path}: the array {e.body!r} is missing")
    value = np.array(e.arrays[e.body])
    t = e.template
    if isinstance(t, np.ndarray) and (value.ndim != t.ndim or value.dtype != t.dtype):
        raise ValueError(f"{e.path}: the saved array is {value.dtype} with {value.ndim} axes, the env's "
                         f"{t.dtype} with {t.ndim}")
    return value


def _load_scalar(e: _Saved) -> np.generic:
    try:
        dtype = np.dtype(e.body) if isinstance(e.body, str) else None
    except TypeError:
        dtype = None
    if dtype is None or dtype.kind not in _SCALAR_KINDS or not isinstance(e.tree["~value"], (bool, int, float)):
        raise ValueError(f"{e.path}: not a saved number (type {e.body!r})")
    return dtype.type(e.tree["~value"])


def _load_generator(e: _Saved) -> np.random.Generator:
    return _generator(from_tree(e.body, e.arrays, None, f"{e.path}.bit_generator"), e.template, e.path)


def _load_dataclass(e: _Saved) -> Any:
    return _dataclass(e.body, e.tree["~fields"], e.arrays, e.template, e.path, e.classes)


def _load_dict(e: _Saved) -> dict[str, Any]:
    if not isinstance(e.body, dict):
        raise ValueError(f"{e.path}: not a saved mapping")
    inner = e.template if isinstance(e.template, dict) else {}
    return {k: from_tree(v, e.arrays, inner.get(k), f"{e.path}.{k}", e.classes) for k, v in e.body.items()}


def _load_items(e: _Saved) -> list[Any]:
    if not isinstance(e.body, list):
        raise ValueError(f"{e.path}: not a saved sequence")
    t = e.template
    inner = list(t) if isinstance(t, (list, tuple, deque)) and len(t) == len(e.body) else [None] * len(e.body)
    return [from_tree(v, e.arrays, u, f"{e.path}[{i}]", e.classes) for i, (v, u) in enumerate(zip(e.body, inner))]


def _load_deque(e: _Saved) -> deque:
    items = _load_items(e)
    maxlen = e.tree["~maxlen"]
    if maxlen is not None and not isinstance(maxlen, int):
        raise ValueError(f"{e.path}: not a saved deque")
    return deque(items, maxlen=maxlen)


_LOADERS: dict[str, Callable[[_Saved], Any]] = {
    "~array": _load_array,
    "~scalar": _load_scalar,
    "~generator": _load_generator,
    "~dataclass": _load_dataclass,
    "~dict": _load_dict,
    "~list": _load_items,
    "~tuple": lambda e: tuple(_load_items(e)),
    "~deque": _load_deque,
}
"""How :func:`from_tree` restores each kind of entry (the markers of :data:`_MARKERS`)."""


def _generator(state: Any, template: Any, path: str) -> np.random.Generator:
    name = state.get("bit_generator") if isinstance(state, dict) else None
    if name not in _BIT_GENERATORS:
        raise ValueError(f"{path}: not a saved numpy Generator (bit generator {name!r})")
    if isinstance(template, np.random.Generator) and type(template.bit_generator).__name__ == name:
        gen = template
    else:
        gen = np.random.Generator(getattr(np.random, name)())
    try:
        gen.bit_generator.state = state
    except (TypeError, ValueError, KeyError) as err:
        raise ValueError(f"{path}: not a valid {name} state ({err})") from None
    return gen


def _dataclass(name: Any, values: Any, arrays: Any, template: Any, path: str, classes: dict[str, type] | None) -> Any:
    cls = _restore_class(name, template, path, classes)
    fields = _saved_fields(cls)
    names = [f.name for f in fields]
    try:
        check_keys(values, names)  # the package's key rule: an unknown or a missing field is named
    except FieldError as err:
        raise ValueError(f"{path}: the saved {name} has other fields than this version's ({err}): "
                         "it was written by another version of apc_env") from None
    restored = {n: from_tree(values[n], arrays, getattr(template, n, None), f"{path}.{n}", classes) for n in names}
    init = {f.name: restored[f.name] for f in fields if f.init}
    try:
        obj = dataclasses.replace(template, **init) if template is not None else cls(**init)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{path}: the saved {name} is not valid ({err})") from None
    for f in fields:
        if not f.init:
            object.__setattr__(obj, f.name, restored[f.name])
    return obj


def _restore_class(name: Any, template: Any, path: str, classes: dict[str, type] | None) -> type:
    """The class a saved dataclass is rebuilt as: the template's (its name must match), or by name from
    ``classes`` where the template holds None."""
    if template is None and classes and name in classes:
        return classes[name]
    if not dataclasses.is_dataclass(template) or isinstance(template, type):
        raise ValueError(f"{path}: the saved {name} has nothing to restore into (the env holds {type(template).__name__})")
    if type(template).__name__ != name:
        raise ValueError(f"{path}: the saved {name} does not fit the env's {type(template).__name__}")
    return type(template)


def array_keys(tree: Any, path: str = "state") -> set[str]:
    """The array keys a tree refers to, checking its structure (ValueError for anything :func:`to_tree` does not write)."""
    if _is_leaf(tree):
        return set()
    kind, body = _entry(tree, path)
    return _REFERRED[kind](tree, body, path)


def _array_ref(tree: dict[str, Any], body: Any, path: str) -> set[str]:
    if not isinstance(body, str):
        raise ValueError(f"{path}: not a saved array reference")
    return {body}


def _mapping_refs(tree: dict[str, Any], body: Any, path: str) -> set[str]:
    values = tree["~fields"] if "~fields" in tree else body
    if not isinstance(values, dict):
        raise ValueError(f"{path}: not a saved mapping")
    return set().union(*(array_keys(v, f"{path}.{k}") for k, v in values.items()))


def _sequence_refs(tree: dict[str, Any], body: Any, path: str) -> set[str]:
    if not isinstance(body, list):
        raise ValueError(f"{path}: not a saved sequence")
    return set().union(*(array_keys(v, f"{path}[{i}]") for i, v in enumerate(body)))


_REFERRED: dict[str, Callable[[dict[str, Any], Any, str], set[str]]] = {
    "~array": _array_ref,
    "~scalar": lambda tree, body, path: set(),
    "~generator": lambda tree, body, path: array_keys(body, f"{path}.bit_generator"),
    "~dataclass": _mapping_refs,
    "~dict": _mapping_refs,
    "~list": _sequence_refs,
    "~tuple": _sequence_refs,
    "~deque": _sequence_refs,
}
"""The array keys each kind of entry refers to (the markers of :data:`_MARKERS`)."""
