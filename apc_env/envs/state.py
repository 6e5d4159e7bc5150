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
from typing import Any

import numpy as np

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
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in _SCALAR_KINDS:
            raise TypeError(f"{path}: cannot save an array of dtype {value.dtype} (numbers and bools only)")
        arrays[path] = np.ascontiguousarray(value)
        return {"~array": path}
    if isinstance(value, np.generic):
        if value.dtype.kind not in _SCALAR_KINDS:
            raise TypeError(f"{path}: cannot save a numpy scalar of dtype {value.dtype}")
        return {"~scalar": value.dtype.name, "~value": value.item()}
    if isinstance(value, np.random.Generator):
        return {"~generator": to_tree(value.bit_generator.state, arrays, f"{path}.bit_generator")}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        fields = {f.name: to_tree(getattr(value, f.name), arrays, f"{path}.{f.name}") for f in dataclasses.fields(value)}
        return {"~dataclass": type(value).__name__, "~fields": fields}
    if isinstance(value, deque):
        return {"~deque": [to_tree(v, arrays, f"{path}[{i}]") for i, v in enumerate(value)], "~maxlen": value.maxlen}
    if isinstance(value, (list, tuple)):
        kind = "~list" if isinstance(value, list) else "~tuple"
        return {kind: [to_tree(v, arrays, f"{path}[{i}]") for i, v in enumerate(value)]}
    if isinstance(value, dict):
        bad = [k for k in value if not isinstance(k, str)]
        if bad:
            raise TypeError(f"{path}: cannot save a dict with the non-string key {bad[0]!r}")
        return {"~dict": {k: to_tree(v, arrays, f"{path}.{k}") for k, v in value.items()}}
    raise TypeError(f"{path}: cannot save a {type(value).__name__} (apc_env.envs.state supports arrays, numbers, "
                    "dataclasses, containers and numpy Generators)")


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
    if kind == "~array":
        if not isinstance(body, str) or body not in arrays:
            raise ValueError(f"{path}: the array {body!r} is missing")
        value = np.array(arrays[body])
        if isinstance(template, np.ndarray) and (value.ndim != template.ndim or value.dtype != template.dtype):
            raise ValueError(f"{path}: the saved array is {value.dtype} with {value.ndim} axes, the env's "
                             f"{template.dtype} with {template.ndim}")
        return value
    if kind == "~scalar":
        try:
            dtype = np.dtype(body) if isinstance(body, str) else None
        except TypeError:
            dtype = None
        if dtype is None or dtype.kind not in _SCALAR_KINDS or not isinstance(tree["~value"], (bool, int, float)):
            raise ValueError(f"{path}: not a saved number (type {body!r})")
        return dtype.type(tree["~value"])
    if kind == "~generator":
        return _generator(from_tree(body, arrays, None, f"{path}.bit_generator"), template, path)
    if kind == "~dataclass":
        return _dataclass(body, tree["~fields"], arrays, template, path, classes)
    if kind == "~dict":
        if not isinstance(body, dict):
            raise ValueError(f"{path}: not a saved mapping")
        inner = template if isinstance(template, dict) else {}
        return {k: from_tree(v, arrays, inner.get(k), f"{path}.{k}", classes) for k, v in body.items()}
    if not isinstance(body, list):
        raise ValueError(f"{path}: not a saved sequence")
    inner = list(template) if isinstance(template, (list, tuple, deque)) and len(template) == len(body) else [None] * len(body)
    items = [from_tree(v, arrays, t, f"{path}[{i}]", classes) for i, (v, t) in enumerate(zip(body, inner))]
    if kind == "~deque":
        maxlen = tree["~maxlen"]
        if maxlen is not None and not isinstance(maxlen, int):
            raise ValueError(f"{path}: not a saved deque")
        return deque(items, maxlen=maxlen)
    return items if kind == "~list" else tuple(items)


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
    if template is None and classes and name in classes:
        cls = classes[name]
    elif not dataclasses.is_dataclass(template) or isinstance(template, type):
        raise ValueError(f"{path}: the saved {name} has nothing to restore into (the env holds {type(template).__name__})")
    elif type(template).__name__ != name:
        raise ValueError(f"{path}: the saved {name} does not fit the env's {type(template).__name__}")
    else:
        cls = type(template)
    fields = dataclasses.fields(cls)
    names = [f.name for f in fields]
    if not isinstance(values, dict) or set(values) != set(names):
        given = set(values) if isinstance(values, dict) else set()
        odd = sorted(given - set(names)) or sorted(set(names) - given)
        raise ValueError(f"{path}: the saved {name} has other fields than this version's ({odd[0] if odd else '?'!r}): "
                         "it was written by another version of apc_env")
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


def array_keys(tree: Any, path: str = "state") -> set[str]:
    """The array keys a tree refers to, checking its structure (ValueError for anything :func:`to_tree` does not write)."""
    if _is_leaf(tree):
        return set()
    kind, body = _entry(tree, path)
    if kind == "~array":
        if not isinstance(body, str):
            raise ValueError(f"{path}: not a saved array reference")
        return {body}
    if kind == "~scalar":
        return set()
    if kind == "~generator":
        return array_keys(body, f"{path}.bit_generator")
    if kind in ("~dataclass", "~dict"):
        values = tree["~fields"] if kind == "~dataclass" else body
        if not isinstance(values, dict):
            raise ValueError(f"{path}: not a saved mapping")
        return set().union(*(array_keys(v, f"{path}.{k}") for k, v in values.items()))
    if not isinstance(body, list):
        raise ValueError(f"{path}: not a saved sequence")
    return set().union(*(array_keys(v, f"{path}[{i}]") for i, v in enumerate(body)))
