"""Strict YAML: the one loader every file the package reads goes through (scenarios, agent configs).

``read_yaml(path, what)`` parses with a ``yaml.SafeLoader`` subclass that only adds a check
for duplicate keys: nothing is evaluated, no Python object is built, a key given twice is an
error, and every failure is one ``ValueError`` naming the file and the line. Before anything
is built, the file must be a regular file of at most :data:`MAX_YAML_BYTES`
(:func:`apc_env.safeio.read_regular`: a FIFO or a device is refused, not read), and its node
tree, with every alias counted as often as it is used, at most :data:`MAX_YAML_DEPTH` deep
and :data:`MAX_YAML_NODES` large: a "billion laughs" of nested aliases is refused before it
can be expanded by anything downstream (a message, a copy, a hash). The checks of the
contents (unknown or missing keys, types, ranges) belong to the readers
(``apc_env.scenario``, ``apc_env.signals``, ``agents.config``), which name the dotted field.

Why not pydantic: the readers' messages carry the physics (units, ranges, why a bound), which
pydantic would need a custom validator for at nearly every field; the frozen dataclasses the
rest of the code uses would be duplicated as models. The contract a user sees is the same:
unknown or missing keys are errors that name the key.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from apc_env.safeio import UnsafeFileError, excerpt, read_regular

__all__ = ["MAX_YAML_BYTES", "MAX_YAML_DEPTH", "MAX_YAML_NODES", "StrictLoader", "parse_yaml", "read_yaml"]

MAX_YAML_BYTES = 1 << 20
"""The largest YAML file read, bytes (1 MiB; the largest shipped config is under 4 kB)."""
MAX_YAML_DEPTH = 32
"""The deepest nesting of mappings and lists accepted (the shipped files nest 4 deep)."""
MAX_YAML_NODES = 100_000
"""The most nodes a YAML document may expand to, aliases counted at every use."""


class _TooLarge(ValueError):
    """A document refused by :func:`_check_size` (its message is already the whole one)."""


class StrictLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a key given twice in one mapping, and flow collections (``[``, ``{``)
    nested more than MAX_YAML_DEPTH deep as soon as it scans them: PyYAML's scanner keeps a possible key per
    open flow level and rescans them all at every token, so deep flow nesting costs quadratic time (2.5 s
    for 1,500 levels) before the parser's recursion would stop it."""

    def fetch_flow_collection_start(self, TokenClass: type) -> None:  # noqa: N803 - PyYAML's signature
        if self.flow_level >= MAX_YAML_DEPTH:
            raise yaml.scanner.ScannerError(None, None, f"nested more than {MAX_YAML_DEPTH} levels deep",
                                            self.get_mark())
        super().fetch_flow_collection_start(TokenClass)


def _mapping(loader: StrictLoader, node: yaml.MappingNode) -> dict[Any, Any]:
    loader.flatten_mapping(node)
    seen: set[Any] = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=True)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                "while reading a mapping", node.start_mark, f"duplicate key {key!r}", key_node.start_mark
            )
        seen.add(key)
    return loader.construct_mapping(node, deep=True)


StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping)


def _check_size(root: yaml.Node | None, where: str) -> None:
    """Refuse a node tree deeper than MAX_YAML_DEPTH or expanding to more than MAX_YAML_NODES nodes.

    Iterative (no recursion to exhaust), and each distinct node's expanded size is computed
    once, so a crafted graph costs time linear in its distinct nodes.
    """
    if root is None:
        return
    sizes: dict[int, int] = {}
    stack: list[tuple[yaml.Node, int, bool]] = [(root, 1, False)]
    while stack:
        node, depth, done = stack.pop()
        if depth > MAX_YAML_DEPTH:
            raise _TooLarge(f"{where}: nested more than {MAX_YAML_DEPTH} levels deep")
        children = _children(node)
        if done:
            sizes[id(node)] = 1 + sum(sizes[id(c)] for c in children)
            if sizes[id(node)] > MAX_YAML_NODES:
                raise _TooLarge(f"{where}: expands to more than {MAX_YAML_NODES:,} values (nested aliases?)")
            continue
        if id(node) in sizes:
            continue
        stack.append((node, depth, True))
        stack.extend((c, depth + 1, False) for c in children if id(c) not in sizes)


def _children(node: yaml.Node) -> list[yaml.Node]:
    if isinstance(node, yaml.MappingNode):
        return [n for pair in node.value for n in pair]
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    return []


def parse_yaml(text: str, where: str) -> Any:
    """Parse YAML text strictly; ``where`` names the source in the error (``scenario file 'x.yaml'``)."""
    try:
        loader = StrictLoader(text)
        try:
            root = loader.get_single_node()
            _check_size(root, where)
            return None if root is None else loader.construct_document(root)
        finally:
            loader.dispose()
    except RecursionError:
        raise ValueError(f"{where}: nested too deeply to parse (at most {MAX_YAML_DEPTH} levels)") from None
    except yaml.MarkedYAMLError as err:
        line = f" (line {err.problem_mark.line + 1})" if err.problem_mark is not None else ""
        raise ValueError(f"{where}: not valid YAML: {err.problem or err.context}{line}") from None
    except yaml.YAMLError as err:
        raise ValueError(f"{where}: not valid YAML: {excerpt(' '.join(str(err).split()), 200)}") from None
    except _TooLarge:
        raise
    except ValueError as err:  # a scalar the resolver matched but Python refuses, e.g. a 5,000-digit integer
        detail = str(err).splitlines()[0].split("; use sys.set_int_max_str_digits")[0]  # not Python's way around it
        raise ValueError(f"{where}: a value that cannot be read: {excerpt(detail, 100)}") from None


def read_yaml(path: str | Path, what: str) -> Any:
    """Read and parse a YAML file strictly; ``what`` says what it is (``scenario file``, ``config``)."""
    where = f"{what} '{path}'"
    try:
        text = read_regular(path, MAX_YAML_BYTES, what).decode()
    except UnsafeFileError as err:
        raise ValueError(str(err)) from None
    except UnicodeDecodeError:
        raise ValueError(f"{where}: not a text file (not YAML)") from None
    return parse_yaml(text, where)
