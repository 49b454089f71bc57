"""The tree's layers hold, read from the code's own import statements (lazy ones inside functions
included): ``hal`` imports nothing of ``regenctl``; ``regenctl.runtime`` (what runs in the vehicle
daemon) imports nothing of ``regenctl.studies`` or ``regenctl.cli``; ``regenctl.studies`` imports
nothing of ``regenctl.cli``; and no two modules import each other, directly or around a circle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("hal", "regenctl")

#: Circles still to be broken by the restructuring (issue 15); each entry is the set of modules
#: on one circle. Must shrink to nothing; a new circle fails the test at once.
KNOWN_CIRCLES: list[frozenset[str]] = []


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    found: dict[str, Path] = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            found[_module_name(path)] = path
    return found


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The project module ``name`` refers to (a module, or a package for a name inside it)."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def _imports(module: str, path: Path) -> set[str]:
    """Every project module that ``module`` imports, at the top or inside a function.

    ``from pkg import name`` is an arrow to ``pkg.name`` where that is a module, else to ``pkg``.
    """
    tree = ast.parse(path.read_text(), str(path))
    is_pkg = path.name == "__init__.py"
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = module.split(".") if is_pkg else module.split(".")[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, base] if base else anchor)
            names += [
                f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names
            ]
    targets = {_resolve(n) for n in names}
    return {t for t in targets if t is not None and t != module}


GRAPH = {m: _imports(m, p) for m, p in MODULES.items()}


def _in(module: str, layer: str) -> bool:
    return module == layer or module.startswith(layer + ".")


RULES = [
    ("hal", "regenctl"),
    ("regenctl.runtime", "regenctl.studies"),
    ("regenctl.runtime", "regenctl.cli"),
    ("regenctl.studies", "regenctl.cli"),
]


@pytest.mark.parametrize(("layer", "forbidden"), RULES, ids=[f"{a}-x-{b}" for a, b in RULES])
def test_a_lower_layer_never_imports_a_higher_one(layer: str, forbidden: str) -> None:
    arrows = sorted(
        f"{m} -> {t}"
        for m, targets in GRAPH.items()
        if _in(m, layer)
        for t in targets
        if _in(t, forbidden)
    )
    assert not arrows, f"{layer} must not import {forbidden}:\n" + "\n".join(arrows)


def _circles() -> list[frozenset[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[frozenset[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in GRAPH.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(frozenset(comp))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    return found


def test_no_module_imports_another_around_a_circle() -> None:
    circles = _circles()
    new = [sorted(c) for c in circles if c not in KNOWN_CIRCLES]
    assert not new, f"import circles: {new}"


def test_the_known_circles_are_still_there_until_broken() -> None:
    """Keeps KNOWN_CIRCLES honest: a circle that was broken must leave the list."""
    circles = _circles()
    gone = [sorted(c) for c in KNOWN_CIRCLES if c not in circles]
    assert not gone, f"broken circles still listed in KNOWN_CIRCLES: {gone}"


def test_the_graph_sees_lazy_imports() -> None:
    """The check is only worth something if it reads imports inside functions too."""
    # imported in run_realtime
    assert "regenctl.runtime.service.daemon" in GRAPH["regenctl.runtime.app"]
