"""The layers of docs/ARCHITECTURE.md ("Layers"), read from the source with ``ast``: no
import cycle between the project's modules, the scenario leaf built on the standard library
alone, and every module placed in the layers contract that ``make lint`` checks
(``[tool.importlinter]`` in pyproject.toml; lint-imports checks the direction of the
imports)."""

from __future__ import annotations

import ast
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("agents", "analysis", "comms", "world")
LEAF = ("world.scenario", "world.catalogue")
LAYERS_CONTRACT = "Layers: "           # how the name of the layers contract begins



def _modules() -> dict[str, Path]:
    """Every module of the project: dotted name -> file (a package is its __init__.py)."""
    out = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


MODULES = _modules()


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _project_module(name: str) -> str | None:
    """The project module ``name`` is, or is in (``agents.kernels.njit`` -> agents.kernels)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imports(module: str, source: str | None = None) -> tuple[set[str], set[str], set[str]]:
    """What ``module`` imports, anywhere in its file (``source``, or the file's text; in
    functions too): (the project modules it imports at run time, those it imports under
    ``if TYPE_CHECKING:`` only, the top-level names of everything else it imports)."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    runtime: set[str] = set()
    typing_only: set[str] = set()
    external: set[str] = set()

    def add(target: str, type_checking: bool) -> None:
        found = _project_module(target)
        if found is None:
            external.add(target.partition(".")[0])
        elif found != module:
            (typing_only if type_checking else runtime).add(found)

    def visit(node: ast.AST, type_checking: bool) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.body:
                visit(child, True)
            for child in node.orelse:
                visit(child, type_checking)
            return
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name, type_checking)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            for alias in node.names:    # `from agents import kernels` imports a module
                sub = f"{base}.{alias.name}"
                add(sub if sub in MODULES else base, type_checking)
        for child in ast.iter_child_nodes(node):
            visit(child, type_checking)

    visit(ast.parse(path.read_text() if source is None else source, str(path)), False)
    return runtime, typing_only - runtime, external


IMPORTS = {m: _imports(m) for m in MODULES}


def _cycles(graph: dict[str, set[str]]) -> set[frozenset[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: set[frozenset[str]] = set()

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                found.add(frozenset(component))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return found


def test_the_reader_sees_every_kind_of_import():
    """At run time, under TYPE_CHECKING, in a function body, relative, and a module
    imported by ``from package import module``; and in the project's files."""
    source = """
from __future__ import annotations
from typing import TYPE_CHECKING
import numpy as np
from agents import kernels
from world.scenario import Scenario
if TYPE_CHECKING:
    from agents.core import AgentCore
    from comms.messages import Plan
def later():
    import comms.codec
    from .base import Solo
from comms.messages import Plan
"""
    runtime, typing_only, external = _imports("agents.strategies.greedy", source)
    assert runtime == {"agents.kernels", "world.scenario", "comms.codec", "comms.messages",
                       "agents.strategies.base"}
    assert typing_only == {"agents.core"}
    assert external == {"__future__", "typing", "numpy"}
    assert "analysis.boundcheck" in IMPORTS["analysis.launch.study"][0]       # in a function
    assert "world.catalogue" in IMPORTS["agents.strategies.registry"][0]


def test_no_import_cycle_at_run_time():
    """No two modules import each other, directly or around a loop, at run time."""
    assert _cycles({m: IMPORTS[m][0] for m in MODULES}) == set()


def test_no_import_cycle_behind_type_checking_either():
    """Counting the imports made for annotations only (``if TYPE_CHECKING:``) too, there is
    no cycle: a part that needs another's type names a Protocol of what it uses instead
    (e.g. agents.costs.Context, agents.view.Planner)."""
    assert _cycles({m: IMPORTS[m][0] | IMPORTS[m][1] for m in MODULES}) == set()


def test_the_scenario_leaf_imports_the_standard_library_only():
    """The scenario and the catalogue it validates against import nothing of the project
    but each other, and nothing outside the standard library."""
    for module in LEAF:
        runtime, typing_only, external = IMPORTS[module]
        assert runtime | typing_only <= set(LEAF), (module, runtime | typing_only)
        assert external <= set(sys.stdlib_module_names) | {"__future__"}, (module, external)


def _layers() -> list[list[str]]:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    (contract,) = [c for c in config["contracts"] if c["name"].startswith(LAYERS_CONTRACT)]
    return [[name.strip() for name in layer.replace("|", ":").split(":")]
            for layer in contract["layers"]]


def test_every_module_is_in_a_layer():
    """Each module is in exactly one layer of the contract (a layer is a module and what is
    in it), except a package holding layers (``analysis``, ``world``, ``analysis.launch``),
    whose __init__ import-linter does not place; so a new module is checked too."""
    layers = [name for layer in _layers() for name in layer]
    assert len(layers) == len(set(layers)) and set(layers) <= set(MODULES)
    for module in MODULES:
        homes = [name for name in layers if module == name or module.startswith(name + ".")]
        holds_layers = any(name.startswith(module + ".") for name in layers)
        assert len(homes) == 1 or (not homes and holds_layers), (module, homes)
