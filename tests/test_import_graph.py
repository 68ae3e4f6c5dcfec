"""The package's import graph has no cycle, and library modules never import a CLI.

Every module of ``uchain_marl`` is parsed with :mod:`ast`; each ``import`` and
``from ... import`` statement anywhere in it (module level, inside functions,
inside ``if TYPE_CHECKING``) becomes an edge to the package module it names.
Relative imports are resolved against the importing module; ``from . import x``
is an edge to the submodule ``x`` when ``x`` is one, not to the package
``__init__``. A function-local import that only dodges a circle is still a
circle, so it counts the same as a top-level one.
"""

from __future__ import annotations

import ast
from pathlib import Path

import uchain_marl

PACKAGE = "uchain_marl"
PACKAGE_DIR = Path(uchain_marl.__file__).resolve().parent


def _module_name(path: Path) -> str:
    """The dotted module name of ``path`` inside the package."""
    parts = list(path.relative_to(PACKAGE_DIR.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    """Every module of the package, by dotted name."""
    return {_module_name(p): p for p in sorted(PACKAGE_DIR.rglob("*.py"))}


def _is_package(name: str, modules: dict[str, Path]) -> bool:
    return modules[name].name == "__init__.py"


def _target(name: str, modules: dict[str, Path]) -> str | None:
    """The package module that importing ``name`` loads last (its longest known prefix)."""
    parts = name.split(".")
    for end in range(len(parts), 0, -1):
        candidate = ".".join(parts[:end])
        if candidate in modules:
            return candidate
    return None


def _imports(name: str, modules: dict[str, Path]) -> set[str]:
    """The package modules that module ``name`` imports, anywhere in its body."""
    tree = ast.parse(modules[name].read_text(encoding="utf-8"), filename=str(modules[name]))
    here = name if _is_package(name, modules) else name.rpartition(".")[0]
    edges: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                edges.add(_target(alias.name, modules) or "")
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = here.split(".")
                base_parts = base_parts[: len(base_parts) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                edges.add(sub if sub in modules else (_target(base, modules) or ""))
    edges.discard("")
    edges.discard(name)
    return edges


def import_graph() -> dict[str, set[str]]:
    """Module name -> the package modules it imports."""
    modules = _modules()
    return {name: _imports(name, modules) for name in modules}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a closed path of module names, or None."""
    white, grey, black = 0, 1, 2
    colour = dict.fromkeys(graph, white)
    for root in sorted(graph):
        if colour[root] != white:
            continue
        path = [root]
        stack = [iter(sorted(graph[root]))]
        colour[root] = grey
        while stack:
            child = next(stack[-1], None)
            if child is None:
                colour[path.pop()] = black
                stack.pop()
                continue
            if colour.get(child, black) == grey:
                return path[path.index(child):] + [child]
            if colour.get(child) == white:
                colour[child] = grey
                path.append(child)
                stack.append(iter(sorted(graph[child])))
    return None


def _is_cli(name: str) -> bool:
    return name == f"{PACKAGE}.cli" or name.endswith(".cli")


def test_find_cycle_reports_a_cycle() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    cycle = find_cycle(graph)
    assert cycle is not None and cycle[0] == cycle[-1] and set(cycle) == {"a", "b", "c"}
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_relative_imports_resolve_to_submodules() -> None:
    graph = import_graph()
    # ``from .sim.scenario import ...`` in uchain_marl/runner.py names the submodule
    assert f"{PACKAGE}.sim.scenario" in graph[f"{PACKAGE}.runner"]
    assert f"{PACKAGE}.sim" not in graph[f"{PACKAGE}.runner"]
    # ``from . import rng as crng`` in sim/core.py is the submodule rng, not sim/__init__
    assert f"{PACKAGE}.sim.rng" in graph[f"{PACKAGE}.sim.core"]
    assert f"{PACKAGE}.sim" not in graph[f"{PACKAGE}.sim.core"]


def test_function_local_imports_are_edges() -> None:
    # cmd_simulate imports the metrics inside the function
    assert f"{PACKAGE}.eval.metrics" in import_graph()[f"{PACKAGE}.cli"]


def test_import_graph_has_no_cycle() -> None:
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_only_cli_modules_import_cli_modules() -> None:
    offenders = sorted(
        f"{name} imports {dep}"
        for name, deps in import_graph().items()
        if not _is_cli(name)
        for dep in deps
        if _is_cli(dep)
    )
    assert not offenders, "; ".join(offenders)
