"""The one strict loader: plain data (a parsed YAML or JSON mapping) into dataclasses, by their type hints.

A dataclass declares what it accepts, once, beside the field: the type hint says the kind
(``float``, ``int``, ``bool``, ``str``, ``tuple[float, float]`` for a ``[low, high]`` interval,
``tuple[str, ...]``, ``list[int]``, ``dict``, a nested dataclass, ``X | None``) and the field's
metadata, written with :func:`rule`, says the rest: the range with its unit and the reason for
it (:class:`Range`), the allowed names, a parser for a value that is itself a spec (a signal),
and whether a field with a default must still be given in a file. Then

- :func:`load` reads a mapping into the class: an unknown key or a missing one is an error
  naming the key (an unknown key with the allowed ones, or the nearest if there are many);
  nested mappings become their dataclasses; the file's context (``base_dir``) reaches parsers;
- :func:`check_fields` checks and normalises every field of an instance (an int given for a
  float becomes a float, a list given for a tuple a tuple) by the same rules. A class decorated
  with :func:`checked` runs it in ``__post_init__``, before its own cross-field ``_check``: every
  instance, whether read from a file, overridden by a keyword or built in Python, holds checked
  values, and each value is checked once, where its object is made. :func:`load` of a class that
  is not ``checked`` (the agents' ``Args``) converts the values itself before building it;
- :func:`check_keys` is the key rule alone, for data whose classes come from elsewhere (a saved
  env state's dataclasses, :mod:`apc_env.envs.state`; an agent config's top level).

Every failure is a :class:`FieldError`, a ``ValueError`` whose text is ``dotted.path: reason``,
e.g. ``wind.wind_speed_m_s: must be within [3, 25] m/s (the Cp/Ct table and the operating
range), got 40``; the caller prefixes what was read (``scenario 'x': ``, ``config 'f.yaml': ``).
Nothing is evaluated: values are numbers, strings, lists and mappings of a safe YAML parse
(:mod:`apc_env.strict`), and classes come from the type hints, never from the data.

Why not pydantic 2 or cattrs (both maintained, both installable): the value of these files'
messages is the physics they carry (unit, range, why the bound): either library checks a bound
(pydantic's ``Field(ge=3, le=25)``) but says it without unit or reason, so nearly every field would
need a custom validator, hook or message, and their errors (pydantic's
``ValidationError`` list, cattrs' exception groups) would be re-worded into the one-line form
anyway. pydantic's models would duplicate the frozen dataclasses the physics and the envs use
(or its dataclass decorator would change their construction), and either would be a new runtime
dependency of the core package for a few hundred lines of code. The contract is the same as theirs:
unknown and missing keys are errors that name the key, types are strict (a bool is not a
number, ``"12"`` is not a float), and bounds are declared beside the field.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import numbers
import types
import typing
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from apc_env.safeio import excerpt

__all__ = ["FieldError", "Range", "Rule", "check_fields", "check_keys", "checked", "field_rule", "load", "rule", "under"]

T = TypeVar("T")
_MANY_KEYS = 16
"""An unknown key's message lists the allowed keys up to this many, else the nearest ones."""


class FieldError(ValueError):
    """A bad value at a dotted field path; ``str()`` is ``'path: reason'``."""

    def __init__(self, path: str, reason: str) -> None:
        self.path, self.reason = path, reason
        super().__init__(f"{path}: {reason}" if path else reason)

    def under(self, prefix: str) -> FieldError:
        """The same error one level down, at ``prefix.path``."""
        if not prefix:
            return self
        return FieldError(f"{prefix}.{self.path}" if self.path and not self.path.startswith("[") else
                          f"{prefix}{self.path}", self.reason)


@contextmanager
def under(prefix: str) -> Iterator[None]:
    """Prefix the path of any ValueError raised inside with ``prefix`` (a plain ValueError's text becomes the reason)."""
    if not prefix:
        yield
        return
    try:
        yield
    except FieldError as err:
        raise err.under(prefix) from None
    except ValueError as err:
        raise FieldError(prefix, str(err)) from None


def shown(value: Any) -> str:
    """``value`` for a message: a bounded repr, never the whole of a large value."""
    return excerpt(repr(value) if isinstance(value, str) else value, 60)


def _num(value: float | int) -> str:
    return excerpt(str(value), 40) if isinstance(value, int) else f"{value:g}"


@dataclass(frozen=True)
class Range:
    """The values a number may take: ``[lo, hi]`` (an end open if asked, an infinite end unbounded), with its unit
    (``"m/s"``, ``""`` for a fraction) and why (``"the Cp/Ct table"``), both shown in the message."""

    lo: float = -math.inf
    hi: float = math.inf
    unit: str = ""
    why: str = ""
    lo_open: bool = False
    hi_open: bool = False

    def contains(self, x: float) -> bool:
        above = x > self.lo if self.lo_open else x >= self.lo
        below = x < self.hi if self.hi_open else x <= self.hi
        return above and below

    def describe(self) -> str:
        """``within [3, 25] m/s (why)``, ``> 0 s``, ``>= 0``."""
        unit = f" {self.unit}" if self.unit else ""
        why = f" ({self.why})" if self.why else ""
        if math.isinf(self.lo) or math.isinf(self.hi):
            side, bound = (">" if self.lo_open else ">=", self.lo) if math.isinf(self.hi) else ("<" if self.hi_open else "<=", self.hi)
            return f"{side} {_num(bound)}{unit}{why}"
        left, right = "(" if self.lo_open else "[", ")" if self.hi_open else "]"
        return f"within {left}{_num(self.lo)}, {_num(self.hi)}{right}{unit}{why}"

    def check(self, path: str, x: float) -> None:
        if not self.contains(x):
            raise FieldError(path, f"must be {self.describe()}, got {_num(x)}")


@dataclass(frozen=True)
class Rule:
    """What a field accepts beyond its type hint (see :func:`rule`)."""

    range: Range | None = None
    choices: tuple[Any, ...] | None = None
    parse: Callable[..., Any] | None = None
    required: bool = False
    key: str | None = None


def rule(default: Any = dataclasses.MISSING, *, range: Range | None = None, choices: Sequence[Any] | None = None,  # noqa: A002
         parse: Callable[..., Any] | None = None, required: bool = False, key: str | None = None) -> Any:
    """A dataclass field with its rule: ``wind_speed_m_s: float = rule(range=Range(3, 25, "m/s", "why"))``.

    ``range`` bounds a number (or each number of an interval or a list), ``choices`` the allowed
    values (names: of each item of a list), ``parse(value, **context)`` builds a field that is
    given as a spec (it must return an already-built value unchanged), ``required`` makes a field
    with a default required in a file all the same (a format version), ``key`` is the field's key
    in a file and in messages when it cannot be its name (``from``, a Python keyword).
    """
    meta = {"rule": Rule(range, None if choices is None else tuple(choices), parse, required, key)}
    return dataclasses.field(default=default, metadata=meta)


def field_rule(cls: type, name: str) -> Rule:
    """The rule of field ``name`` of ``cls`` (an empty rule if it has none): for a field that takes another's range."""
    return next(f.rule for f in _plan(cls).values() if f.name == name)


@dataclass(frozen=True)
class _Field:
    """A field as the loader sees it: its name, its resolved type hint, its rule, whether a file must give it."""

    name: str
    hint: Any
    rule: Rule
    required: bool

    def convert(self, value: Any, path: str) -> Any:
        """:func:`convert` of a value of this field."""
        return convert(value, self.hint, self.rule, path)


@functools.cache
def _plan(cls: type) -> dict[str, _Field]:
    """The fields of ``cls`` by their key in a file, computed once per class."""
    hints = typing.get_type_hints(cls)
    out = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        rl = f.metadata.get("rule", Rule())
        no_default = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        out[rl.key or f.name] = _Field(f.name, hints[f.name], rl, rl.required or no_default)
    return out


# --------------------------------------------------------------------------- keys and loading


def check_keys(data: Any, required: Sequence[str], optional: Sequence[str] = (), also: Sequence[str] = ()) -> None:
    """``data`` is a mapping with every required key and no unknown one (FieldError naming the key); the keys
    ``also`` (read by the caller) are allowed too, and listed first."""
    if not isinstance(data, Mapping):
        keys = [*also, *required, *optional]
        listed = ", ".join(keys[:4]) + (", ..." if len(keys) > 4 else "")
        raise FieldError("", f"must be a mapping of keys ({listed}), got {type(data).__name__}")
    allowed = (*also, *required, *optional)
    for key in data:
        if key not in allowed:
            raise FieldError(excerpt(str(key), 40), f"unknown key ({_allowed(str(key), allowed)})")
    for key in required:
        if key not in data:
            raise FieldError(key, "missing key")


def _allowed(key: str, allowed: Sequence[str]) -> str:
    if len(allowed) <= _MANY_KEYS:
        return f"allowed: {', '.join(allowed)}"
    near = difflib.get_close_matches(key, allowed, n=3)
    return f"did you mean {' or '.join(map(repr, near))}?" if near else f"not one of the {len(allowed)} keys"


def checked(cls: type[T]) -> type[T]:
    """Class decorator, under ``@dataclass`` (which must see the ``__post_init__`` it adds): every instance checks
    its fields (:func:`check_fields`), then runs the class's own cross-field ``_check(self)`` if it has one."""
    def __post_init__(self: Any) -> None:  # noqa: N807 - the dataclass hook
        check_fields(self)
        extra = getattr(self, "_check", None)
        if extra is not None:
            extra()

    cls.__post_init__ = __post_init__  # type: ignore[attr-defined]
    cls.__checked__ = True  # type: ignore[attr-defined]
    return cls


def _is_checked(cls: type) -> bool:
    return bool(getattr(cls, "__checked__", False))


def load(cls: type[T], data: Any, path: str = "", *, ignore: Sequence[str] = (), **context: Any) -> T:
    """An instance of the dataclass ``cls`` from the mapping ``data``, strictly (see the module docstring).

    ``ignore``: keys the caller has read already (a ``kind`` that chose ``cls``), allowed and left out.
    ``context`` (e.g. ``base_dir``) is passed to the fields' parsers, here and in nested dataclasses.
    """
    if path:
        with under(path):
            return load(cls, data, ignore=ignore, **context)
    plan = _plan(cls)
    check_keys(data, [k for k, f in plan.items() if f.required], [k for k, f in plan.items() if not f.required], ignore)
    values = {}
    for key, value in data.items():
        if key in ignore:
            continue
        f = plan[key]
        value = _prepare(value, f.hint, f.rule, key, context)
        values[f.name] = value if _is_checked(cls) else convert(value, f.hint, f.rule, key)
    return cls(**values)


def _prepare(value: Any, hint: Any, rl: Rule, path: str, context: dict[str, Any]) -> Any:
    """What a file gives for a field, made into the field's object where it needs the file's context: a nested
    mapping into its dataclass, a spec into what ``parse`` makes of it."""
    if value is None and _optional(hint):
        return None
    if rl.parse is not None:
        with under(path):
            return rl.parse(value, **context)
    target = _dataclass_of(hint)
    if target is not None and isinstance(value, Mapping):
        return load(target, value, path, **context)
    return value


def _dataclass_of(hint: Any) -> type | None:
    """The dataclass a hint names (``X`` or ``X | None``), if any."""
    options = typing.get_args(hint) if _is_union(hint) else (hint,)
    found = [o for o in options if isinstance(o, type) and dataclasses.is_dataclass(o)]
    return found[0] if len(found) == 1 else None


# --------------------------------------------------------------------------- values


def check_fields(obj: Any) -> None:
    """Check and normalise every field of the dataclass instance ``obj`` in place (frozen ones too)."""
    for key, f in _plan(type(obj)).items():
        value = getattr(obj, f.name)
        out = _fast(value, f.hint, f.rule) if type(value) in _FAST else convert(value, f.hint, f.rule, key)
        if out is _SLOW:
            out = convert(value, f.hint, f.rule, key)
        if out is not value:
            object.__setattr__(obj, f.name, out)


_FAST = (float, int, str, bool)
_SLOW = object()


def _fast(value: Any, hint: Any, rl: Rule) -> Any:
    """``value`` itself when it is a plain float, int, str or bool that its field takes as it is and within the
    field's range (the common case: an already-checked value, re-checked by ``dataclasses.replace``); else a
    marker that sends it through :func:`convert`, which gives the message."""
    if rl.parse is not None or rl.choices is not None or type(value) is not hint:
        return _SLOW
    if rl.range is not None and type(value) is not str and not rl.range.contains(value):
        return _SLOW
    if type(value) is float and not math.isfinite(value):
        return _SLOW
    return value


def convert(value: Any, hint: Any, rl: Rule, path: str) -> Any:
    """``value`` checked against a type hint and a rule, normalised (FieldError at ``path`` otherwise)."""
    optional, sequence, converter = _hint_info(hint)
    if value is None and optional:
        return None
    if rl.parse is not None:
        with under(path):
            return rl.parse(value)
    if rl.choices is not None and not sequence:
        _choice(value, rl.choices, path)
    if converter is None:
        raise TypeError(f"{path}: unsupported field type {hint}")
    return converter(value, hint, rl, path)


@functools.cache
def _hint_info(hint: Any) -> tuple[bool, bool, Callable[[Any, Any, Rule, str], Any] | None]:
    """Of a type hint, once: whether None is allowed, whether it is a list, and its converter."""
    return _optional(hint), _is_sequence_hint(hint), _converter(hint)


def _converter(hint: Any) -> Callable[[Any, Any, Rule, str], Any] | None:
    """The converter of a type hint (by its origin for generics); None if the loader does not know it."""
    if _is_union(hint):
        return _union
    origin = typing.get_origin(hint) or hint
    if origin is typing.Literal:
        return _literal
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return _nested
    return _CONVERTERS.get(origin)


def _choice(value: Any, allowed: Sequence[Any], path: str) -> None:
    if not _hashable(value) or value not in allowed:
        raise FieldError(path, f"must be one of {', '.join(map(str, allowed))}, got {shown(value)}")


def _literal(value: Any, hint: Any, rl: Rule, path: str) -> Any:
    _choice(value, typing.get_args(hint), path)
    return value


def _is_union(hint: Any) -> bool:
    return typing.get_origin(hint) in (typing.Union, types.UnionType)


def _optional(hint: Any) -> bool:
    return _is_union(hint) and type(None) in typing.get_args(hint)


def _hashable(value: Any) -> bool:
    try:
        hash(value)
    except TypeError:
        return False
    return True


def _is_sequence_hint(hint: Any) -> bool:
    options = typing.get_args(hint) if _is_union(hint) else (hint,)
    return any(typing.get_origin(o) in (list, tuple) for o in options)


def _union(value: Any, hint: Any, rl: Rule, path: str) -> Any:
    options = [o for o in typing.get_args(hint) if o is not type(None)]
    errors = []
    for option in options:
        try:
            return convert(value, option, rl, path)
        except FieldError as err:
            errors.append(err)
    if len(errors) == 1:
        raise errors[0]
    names = " or ".join(_kind(o) for o in options)
    raise FieldError(path, f"must be {names}, got {type(value).__name__} {shown(value)}")


def _kind(hint: Any) -> str:
    origin = typing.get_origin(hint) or hint
    return {float: "a number", int: "an integer", bool: "true or false", str: "a string", list: "a list",
            tuple: "a list", dict: "a mapping"}.get(origin, getattr(origin, "__name__", str(origin)))


def _real(value: Any, hint: Any, rl: Rule, path: str) -> float:
    """A finite float (a bool or a string is refused, with YAML 1.1's ``1e-4``-is-a-string pitfall named)."""
    if type(value) is not float and (isinstance(value, bool) or not isinstance(value, numbers.Real)):
        tip = ""
        if isinstance(value, str) and "e" in value.lower():
            try:
                float(value)
                tip = " (YAML 1.1 reads 1e-4 as a string: write 0.0001 or 1.0e-4)"
            except ValueError:
                pass
        raise FieldError(path, f"must be a number, got {type(value).__name__} {shown(value)}{tip}")
    try:
        out = value if type(value) is float else float(value)
    except OverflowError:
        out = math.inf
    if not math.isfinite(out):
        raise FieldError(path, f"must be finite, got {out}")
    if rl.range is not None:
        rl.range.check(path, out)
    return out


def _integer(value: Any, hint: Any, rl: Rule, path: str) -> int:
    """An int (a float such as 3.0, or a bool, is refused)."""
    if type(value) is not int and (isinstance(value, bool) or not isinstance(value, numbers.Integral)):
        raise FieldError(path, f"must be an integer, got {type(value).__name__} {shown(value)}")
    out = int(value)
    if rl.range is not None:
        rl.range.check(path, out)
    return out


def _bool(value: Any, hint: Any, rl: Rule, path: str) -> bool:
    if not isinstance(value, bool):
        raise FieldError(path, f"must be true or false, got {type(value).__name__} {shown(value)}")
    return value


def _text(value: Any, hint: Any, rl: Rule, path: str) -> str:
    if not isinstance(value, str):
        raise FieldError(path, f"must be a string, got {type(value).__name__} {shown(value)}")
    return value


def _mapping(value: Any, hint: Any, rl: Rule, path: str) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise FieldError(path, f"must be a mapping, got {type(value).__name__} {shown(value)}")
    args = typing.get_args(hint)
    if not args:
        return dict(value)
    return {convert(k, args[0], Rule(), f"{path}[{shown(k)}]"): convert(v, args[1], rl, f"{path}.{k}")
            for k, v in value.items()}


def _is_list(value: Any) -> bool:
    """A list, a tuple or a 1-d array (not a string, not a mapping)."""
    if isinstance(value, np.ndarray):
        return value.ndim == 1
    return not isinstance(value, (str, bytes, Mapping)) and isinstance(value, Sequence)


def _list(value: Any, hint: Any, rl: Rule, path: str) -> list[Any]:
    if not _is_list(value):
        raise FieldError(path, f"must be a list, got {type(value).__name__} {shown(value)}")
    (item,) = typing.get_args(hint) or (Any,)
    return [_item(v, item, rl, f"{path}[{i}]") for i, v in enumerate(value)]


def _item(value: Any, hint: Any, rl: Rule, path: str) -> Any:
    return value if hint is Any else convert(value, hint, rl, path)


def _tuple(value: Any, hint: Any, rl: Rule, path: str) -> tuple[Any, ...]:
    """``tuple[T, ...]``: a non-empty list (of distinct names if the rule has choices); ``tuple[T, T]``: an interval."""
    args = typing.get_args(hint)
    if len(args) == 2 and args[1] is Ellipsis:
        return _names(value, rl, path) if rl.choices is not None else _sequence(value, args[0], rl, path)
    if len(args) == 2 and args[0] == args[1]:
        return _interval(value, args[0], rl, path)
    raise TypeError(f"{path}: unsupported field type {hint}")


def _sequence(value: Any, item: Any, rl: Rule, path: str) -> tuple[Any, ...]:
    if not _is_list(value) or len(value) == 0:
        raise FieldError(path, f"must be a non-empty list of {_PLURAL.get(item, 'values')}, got {shown(value)}")
    return tuple(convert(v, item, rl, f"{path}[{i}]") for i, v in enumerate(value))


_PLURAL = {int: "integers", float: "numbers", str: "strings", bool: "booleans"}


def _names(value: Any, rl: Rule, path: str) -> tuple[str, ...]:
    """A non-empty list of distinct names from the rule's choices."""
    allowed = rl.choices or ()
    if not _is_list(value) or len(value) == 0:
        raise FieldError(path, f"must be a non-empty list of names from {list(allowed)}, got {shown(value)}")
    for item in value:
        if not _hashable(item) or item not in allowed:
            raise FieldError(path, f"unknown name {shown(item)} (allowed: {', '.join(allowed)})")
    if len(set(value)) != len(value):
        raise FieldError(path, f"names must be distinct, got {list(value)}")
    return tuple(value)


def _interval(value: Any, item: Any, rl: Rule, path: str) -> tuple[Any, Any]:
    """A ``[low, high]`` list with low <= high, each end within the rule's range (checked at the interval's path)."""
    if not _is_list(value) or len(value) != 2:
        of = " of integers" if item is int else ""
        raise FieldError(path, f"must be a [low, high] list{of}, got {shown(value)}")
    lo, hi = (convert(v, item, Rule(), f"{path}[{i}]") for i, v in enumerate(value))
    if lo > hi:
        raise FieldError(path, f"low must be <= high, got [{_num(lo)}, {_num(hi)}]")
    if rl.range is not None:
        rl.range.check(path, lo)
        rl.range.check(path, hi)
    return lo, hi


def _nested(value: Any, cls: type, rl: Rule, path: str) -> Any:
    """A nested dataclass: an instance as it is, a mapping loaded into one."""
    if isinstance(value, cls):
        return value
    return load(cls, value, path)


_CONVERTERS: dict[Any, Callable[[Any, Any, Rule, str], Any]] = {
    float: _real, int: _integer, bool: _bool, str: _text, dict: _mapping, list: _list, tuple: _tuple,
}
"""A converter per type (the hint's origin for generics)."""
