"""No function of the library takes more than 12 parameters (read with ``ast``).

A kernel with two dozen positional arrays and floats is where a swapped argument hides: the
compiled kernels take the parameter NamedTuples (:mod:`apc_env.core.records`) and their arrays
grouped by owner instead. A method's ``self`` or ``cls`` is not counted (the caller does not pass
it); ``*args`` and ``**kwargs`` count one each.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("apc_env", "baselines", "agents")
MAX_PARAMETERS = 12


def _parameters(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    a = node.args
    names = [p.arg for p in (*a.posonlyargs, *a.args, *a.kwonlyargs)]
    count = len(names) + (a.vararg is not None) + (a.kwarg is not None)
    return count - (1 if names and names[0] in ("self", "cls") else 0)


def _wide_functions() -> list[str]:
    wide = []
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and _parameters(node) > MAX_PARAMETERS:
                    wide.append(f"{path.relative_to(REPO)}:{node.lineno} {node.name} ({_parameters(node)})")
    return wide


def test_no_library_function_takes_more_than_12_parameters():
    wide = _wide_functions()
    assert not wide, f"functions with more than {MAX_PARAMETERS} parameters: {wide}"


def test_the_count_sees_a_wide_function():
    tree = ast.parse("def f(a, b, c, d, e, f, g, h, i, j, k, l, m): pass\n"
                     "class C:\n    def g(self, a, b, c, d, e, f, g, h, i, j, k, l): pass\n")
    counts = [_parameters(n) for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)]
    assert sorted(counts) == [12, 13]
