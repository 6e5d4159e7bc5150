"""The layers, read statically: the library never imports upward, and no module imports itself through a cycle.

Bottom to top, one layer per part: ``apc_env.core`` (the physics), the domain (strict files, signals,
scenarios, metrics, the score, the env ids), ``apc_env.envs``, the evaluation path, ``baselines``,
``agents``, then the application ``apc_env.app``. Imports are read with ``ast`` (every ``import``
statement, also the lazy ones inside functions), so a lazy upward import fails here even though a
runtime check would pass; and a fresh interpreter shows what each low import really loads
(:func:`test_lower_layers_load_no_env_at_run_time`).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("apc_env", "baselines", "agents")
LAYER = {
    "apc_env.core": 0,
    "apc_env": 1, "apc_env.strict": 1, "apc_env.safeio": 1, "apc_env.signals": 1, "apc_env.scenario": 1,
    "apc_env.metrics": 1, "apc_env.scoring": 1, "apc_env.registration": 1,
    "apc_env.envs": 2,
    "apc_env.evaluation": 3,
    "baselines": 4,
    "agents": 5,
    "apc_env.app": 6,
}
"""A module's layer: the longest matching prefix. Bottom to top: the physics core; the domain (strict
files, signals, scenarios, metrics, the score, the env ids); the envs; the evaluation path; baselines;
agents; the application. The package's ``__init__`` (layer 1) imports the ids' registration only (checked
apart, in :func:`test_package_init_registers_only`)."""


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in (REPO / pkg).rglob("*.py"):
            parts = path.relative_to(REPO).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


def _layer(module: str) -> int | None:
    best = None
    for prefix, layer in LAYER.items():
        if module == prefix or module.startswith(prefix + "."):
            if best is None or len(prefix) > len(best[0]):
                best = (prefix, layer)
    return None if best is None else best[1]


def _imports(name: str, path: Path) -> set[str]:
    """Every module a file imports (absolute names; relative imports resolved), lazy ones included."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    typing_only = set()
    for node in ast.walk(tree):  # ``if TYPE_CHECKING:`` blocks are for type checkers, never run
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            typing_only.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    found = set()
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            found.add(mod)
            found.update(f"{mod}.{a.name}" for a in node.names)  # "from pkg import module"
    return found


MODULES = _modules()
GRAPH = {name: {m for m in _imports(name, path) if m in MODULES and m != name} for name, path in MODULES.items()}


def test_nothing_imports_upward():
    upward = []
    for name, path in MODULES.items():
        if name == "apc_env":  # the package's front door: test_package_init_registers_only
            continue
        mine = _layer(name)
        for m in _imports(name, path):
            theirs = _layer(m)
            if theirs is not None and theirs > mine:
                upward.append(f"{name} imports {m}")
    assert not upward, upward


def test_the_library_never_imports_torch():
    heavy = []
    for name, path in MODULES.items():
        if _layer(name) <= LAYER["apc_env.evaluation"]:
            heavy += [f"{name} imports {m}" for m in _imports(name, path)
                      if m.split(".")[0] in ("torch", "stable_baselines3", "sb3_contrib", "ray")]
    assert not heavy, heavy


def _module_level_imports(path: Path) -> set[str]:
    """The top-level package of every import outside a function body (run when the module is imported)."""
    found = set()

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                continue
            if isinstance(child, ast.Import):
                found.update(a.name.split(".")[0] for a in child.names)
            elif isinstance(child, ast.ImportFrom) and not child.level:
                found.add((child.module or "").split(".")[0])
            visit(child)

    visit(ast.parse(path.read_text(), filename=str(path)))
    return found


def test_package_init_registers_only():
    """``apc_env/__init__`` imports the ids' registration (:mod:`apc_env.registration`, gymnasium only) when
    it runs, and the PettingZoo env only inside its module ``__getattr__``."""
    path = MODULES["apc_env"]
    eager = _module_level_imports(path) - {"__future__", "typing"}
    assert eager == {"apc_env"}, eager
    tree = ast.parse(path.read_text())
    top = {ast.unparse(n) for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))}
    assert top == {"from typing import Any", "from apc_env.registration import register_envs"}, top
    registration = _module_level_imports(MODULES["apc_env.registration"]) - {"__future__"}
    assert registration == {"gymnasium"}, registration


IMPORT_CHECK = """
import sys, importlib
importlib.import_module({module!r})
envs = sorted(m for m in sys.modules if m == "apc_env.envs" or m.startswith("apc_env.envs."))
bad = envs + [m for m in ("pettingzoo", "apc_env.scenario", "torch", "baselines", "agents") if m in sys.modules]
print(",".join(bad))
"""


@pytest.mark.parametrize("module", ["apc_env", "apc_env.core", "apc_env.metrics", "apc_env.scoring", "apc_env.signals",
                                    "apc_env.registration"])
def test_lower_layers_load_no_env_at_run_time(module):
    """What an import really pulls in, in a fresh interpreter: the package (its ids registered), the physics,
    the metrics and the score load no module of ``apc_env.envs`` (not even the package), no PettingZoo and no
    scenario layer (the static test above reads imports; this runs them)."""
    out = subprocess.run([sys.executable, "-c", IMPORT_CHECK.format(module=module)], capture_output=True,
                         text=True, check=True, cwd=REPO)
    assert out.stdout.strip() == "", f"import {module} loads {out.stdout.strip()}"


NUMPY_REFERENCE_CHECK = """
import sys
import numpy as np
import gymnasium, apc_env
from apc_env.core import SimParams
from apc_env.registration import ENV_ID
env = gymnasium.make(ENV_ID, scenario="paper_13", sim=SimParams(backend={backend!r}), max_episode_steps=None)
env.reset(seed=0)
env.step(np.zeros(9, dtype=np.float32))
print("apc_env.core.step_numpy" in sys.modules)
"""


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_the_numpy_reference_is_loaded_by_backend_numpy_only(backend):
    """The compiled backend resets and steps without the numpy reference path (``core/step_numpy.py``, the
    kernels' test oracle): only ``backend="numpy"`` imports it."""
    code = NUMPY_REFERENCE_CHECK.format(backend=backend)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO)
    assert out.stdout.strip() == str(backend == "numpy"), out.stdout


def test_import_apc_env_registers_the_ids():
    code = ("import gymnasium, apc_env; from apc_env.registration import ENV_IDS; "
            "assert all(i in gymnasium.registry for i in ENV_IDS); "
            "env = apc_env.parallel_env(scenario='paper_13'); print(env.possible_agents[0])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO)
    assert out.stdout.strip() == "turbine_0"


def test_ray_is_imported_only_inside_functions():
    """Ray is the [ray] extra: importing any module (the CLI, the leaderboard, loading an RLlib-trained model)
    must work without it, so ``ray`` is imported only in the functions that run Ray or RLlib."""
    eager = [name for name, path in MODULES.items() if "ray" in _module_level_imports(path)]
    assert not eager, eager


def test_no_module_imports_itself_through_a_cycle():
    # a cycle through a package's __init__ re-exporting its submodules is not one: drop package -> own child edges
    graph = {n: {m for m in deps if not m.startswith(n + ".")} for n, deps in GRAPH.items()}
    cycles = []
    state: dict[str, int] = {}

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycles.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, stack + [nxt])
        state[node] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n, [n])
    assert not cycles, cycles[:3]


@pytest.mark.parametrize("module", ["apc_env", "apc_env.evaluation", "apc_env.scoring", "baselines"])
def test_the_library_imports_without_torch(module):
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('torch', 'stable_baselines3', 'agents'):\n"
        "            raise ImportError('blocked: ' + name)\n"
        "sys.meta_path.insert(0, Block())\n"
        f"import {module}\n"
        "import gymnasium; gymnasium.make('apc_env/WakedFarm-v1')\n"
        "print('ok')\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-2000:]
