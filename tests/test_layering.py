"""The package's layering: no import cycle among the modules of ``heli_jax`` (module-level
and deferred imports inside functions alike), and the library imports none of the scripts
(``tuning/``, ``experiments/``, ``benchmarks/``, ``examples/``)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "heli_jax"


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in PACKAGE.rglob("*.py")}


def _imports(path: Path) -> set[str]:
    """The modules ``path`` imports anywhere in its body: ``import a.b`` gives ``a.b``;
    ``from a import b`` gives ``a.b`` when that is a module, else ``a``."""
    names = set()
    package = _module_name(path) if path.name == "__init__.py" else _module_name(path.parent)
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolved against the importing package
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            for alias in node.names:
                full = f"{base}.{alias.name}"
                names.add(full if full in MODULES else base)
    return names


GRAPH = {m: {i for i in _imports(p) if i in MODULES and i != m} for m, p in MODULES.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_cycle_finder_finds_a_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(graph) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_the_walk_sees_the_package_modules_and_their_imports():
    assert "heli_jax.rollout" in MODULES and "heli_jax.tuning.loop" in MODULES
    assert "heli_jax.tuning.estimators" in GRAPH["heli_jax.tuning.problem"]
    assert "heli_jax.plant" in GRAPH["heli_jax"]


def test_no_import_cycle_in_the_package():
    assert _cycles(GRAPH) == []


def test_the_protocols_do_not_depend_on_the_aero():
    assert not GRAPH["heli_jax.protocols"] & {"heli_jax.plant", "heli_jax.controller"}


def test_the_library_imports_no_script():
    scripts = ("tuning", "experiments", "benchmarks", "examples", "tests")
    for module, path in MODULES.items():
        bad = {i for i in _imports(path) if i.split(".")[0] in scripts}
        assert not bad, f"{module} imports {bad}"
