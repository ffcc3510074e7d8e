"""The package layout: solver's rooms import only downward, with no import circle, and every public
name user code relies on is still importable from ``solver`` (docs/architecture.md)."""
import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOLVER = ROOT / "solver"

#: layer of each room; a module may import only from its own layer or below
LAYERS = {"errors": 0, "scene": 0, "schema": 0, "primitives": 0, "walls": 0, "contact": 1, "mesh": 1, "physics": 2, "stepping": 2, "remesh": 2,
          "checkpoint": 3, "diagnostics": 3, "simulation": 3, "population": 3, "population_presets": 3, "__init__": 3, "validation": 4}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {_module_name(p): p for p in SOLVER.rglob("*.py")}


def _imports(path: Path) -> set[str]:
    """Solver modules that ``path`` imports anywhere (top level or inside functions)."""
    out = set()
    pkg = _module_name(path) if path.name == "__init__.py" else _module_name(path).rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            names = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for n in names:
            while n and n not in MODULES:
                n = n.rpartition(".")[0]
            if n and n != "solver":
                out.add(n)
    return out


GRAPH = {m: _imports(p) - {m} for m, p in MODULES.items()}


def _room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def test_every_solver_module_has_a_layer():
    assert {_room(m) for m in MODULES} <= set(LAYERS)


def test_no_import_circle_in_solver():
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for n in sorted(GRAPH[m]):
            if state.get(n) == "open":
                cycle = stack[stack.index(n):] + [n]
                pytest.fail("import circle: " + " -> ".join(cycle))
            if n not in state:
                visit(n)
        stack.pop()
        state[m] = "done"

    for m in sorted(GRAPH):
        if m not in state:
            visit(m)


def test_rooms_import_only_downward():
    bad = [f"{m} -> {n}" for m, deps in GRAPH.items() for n in deps
           if LAYERS[_room(n)] > LAYERS[_room(m)]]
    assert not bad, "imports that run up the layers: " + ", ".join(sorted(bad))


def test_solver_imports_no_env_recording_or_cellenv_library():
    banned = {"gymnasium", "rerun", "mcap", "cellenv"}
    found = []
    for m, p in MODULES.items():
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, (ast.Import, ast.ImportFrom)) and not getattr(node, "level", 0):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                found += [f"{m}: {n}" for n in names if n.split(".")[0] in banned]
    assert not found


def test_public_names_and_readme_names_import():
    import solver
    for name in solver.__all__:
        assert hasattr(solver, name), name
    readme = (ROOT / "README.md").read_text()
    code = "\n".join(re.findall(r"```python\n(.*?)```", readme, flags=re.S))
    used = set(re.findall(r"\bsolver\.([A-Za-z_][A-Za-z0-9_]*)", code))
    assert used, "the README's Python snippets use solver.<name>"
    missing = [n for n in used if not hasattr(solver, n)]
    assert not missing, f"README uses solver.{missing} which solver does not export"
    for mod, names in re.findall(r"from (solver[\w.]*|cellenv[\w.]*) import ([\w, ]+)", code):
        imported = __import__(mod, fromlist=["_"])
        for n in (s.strip() for s in names.split(",")):
            assert hasattr(imported, n), f"README: from {mod} import {n}"
