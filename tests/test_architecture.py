"""The package's import graph: no circle, and no import from a lower layer to a higher one
(docs/ARCHITECTURE.md)."""

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "jadrc"

# layer of each top-level part of jadrc (modules and subpackages); imports may only go to a
# part of the same or a lower layer
LAYERS = {
    "_validate": 0, "_params": 0, "_rk4": 0, "_guard": 0, "_resources": 0, "_sampling": 0,
    "_schema": 0, "_deprecated": 0,
    "signals": 1, "control": 1, "plants": 1, "io": 1,
    "sim": 2,
    "analysis": 3,
    "tune": 4, "sweep": 4, "apps": 4,
    "config": 5, "export": 5,
    "cli": 6,
}


def _modules():
    mods = {}
    for f in SRC.rglob("*.py"):
        rel = f.relative_to(SRC.parent).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        mods[".".join(parts)] = f
    return mods


def _imports(name, path, mods):
    tree = ast.parse(path.read_text())
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = pkg.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
            cands = [base] + [f"{base}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            cands = [a.name for a in node.names]
        else:
            continue
        out |= {c for c in cands if c in mods and c != name}
    return out


def _part(name):
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else None


def test_every_part_has_a_layer():
    parts = {_part(m) for m in _modules()} - {None}
    assert parts <= set(LAYERS), sorted(parts - set(LAYERS))


def test_imports_point_down_and_never_circle():
    mods = _modules()
    edges = {m: _imports(m, f, mods) for m, f in mods.items()}
    upward = [(a, b) for a, bs in edges.items() for b in bs
              if _part(a) and _part(b) and LAYERS[_part(b)] > LAYERS[_part(a)]]
    assert not upward, upward
    # no circle between modules (package __init__ re-exports excluded: they only collect)
    graph = {m: {b for b in bs if mods[b].name != "__init__.py"}
             for m, bs in edges.items() if mods[m].name != "__init__.py"}
    state = {}

    def visit(u, stack):
        state[u] = 1
        for v in graph.get(u, ()):
            if state.get(v) == 1:
                raise AssertionError("import circle: " + " -> ".join(stack + [u, v]))
            if not state.get(v):
                visit(v, stack + [u])
        state[u] = 2

    for m in graph:
        if not state.get(m):
            visit(m, [])


def test_no_module_over_about_400_lines():
    big = {str(f.relative_to(SRC)): n for f in SRC.rglob("*.py")
           if (n := len(f.read_text().splitlines())) > 420}
    assert not big, big
