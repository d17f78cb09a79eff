"""planning.stl has no import circle: its modules form layers (weighted below exact/smooth)."""

from __future__ import annotations

import ast
from pathlib import Path

import planning.stl

PACKAGE = Path(planning.stl.__file__).parent


def _imports() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for path in PACKAGE.glob("*.py"):
        if path.stem == "__init__":
            continue
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                if node.module == "planning.stl":
                    deps |= {a.name for a in node.names}
                elif node.module.startswith("planning.stl."):
                    deps.add(node.module.rsplit(".", 1)[1])
        graph[path.stem] = deps
    return graph


def test_no_import_circle_in_the_stl_engine():
    graph = _imports()
    state: dict[str, int] = {}

    def visit(mod: str, trail: tuple[str, ...]) -> None:
        if state.get(mod) == 2:
            return
        assert state.get(mod) != 1, f"import circle: {' -> '.join(trail + (mod,))}"
        state[mod] = 1
        for dep in graph.get(mod, ()):
            visit(dep, trail + (mod,))
        state[mod] = 2

    for mod in graph:
        visit(mod, ())
    assert "exact" not in graph["weighted"] and "smooth" not in graph["weighted"]
