"""The backend's rooms: no import circles, packages that keep to their job, short modules and functions.

Read from the source with :mod:`ast` (nothing is imported), so a violation names the file and line.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "backend" / "georay"
MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 80
LONG_MODULES_ALLOWED = {"synth/terrain.py"}  # the procedural terrain generator: one recipe, many features


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """The georay modules a file imports, anywhere in it (late imports inside functions count)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("georay"):
            for alias in node.names:  # ``from georay.x import y`` may import the module georay.x.y
                sub = f"{node.module}.{alias.name}"
                found.add(sub if sub in modules else node.module)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("georay"))
    return {m for m in found if m in modules}


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(path, modules) - {name} for name, path in modules.items()}


def _parents(name: str) -> set[str]:
    parts = name.split(".")
    return {".".join(parts[:i]) for i in range(1, len(parts))}


def test_no_import_circles():
    graph = _graph()
    # a package's __init__ re-exporting its own modules is not a circle with them
    edges = {a: {b for b in bs if a not in _parents(b) and b not in _parents(a)} for a, bs in graph.items()}
    state: dict[str, int] = {}
    cycles = []

    def visit(node, stack):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == 1:
                cycles.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = 2

    for node in sorted(edges):
        if node not in state:
            visit(node, [])
    assert not cycles, "import circles: " + "; ".join(" -> ".join(c) for c in cycles)


@pytest.mark.parametrize("package, forbidden", [
    ("georay.model", ("georay.synth", "georay.training", "georay.evaluation", "georay.reconstruct")),
    ("georay.camera", ("georay.model", "georay.synth", "georay.reconstruct", "georay.evaluation", "georay.training")),
    ("georay.reconstruct", ("georay.synth", "georay.training", "georay.evaluation")),
    ("georay.synth", ("georay.model", "georay.reconstruct", "georay.evaluation", "georay.training")),
])
def test_packages_keep_to_their_job(package, forbidden):
    graph = _graph()
    bad = [f"{a} imports {b}" for a, bs in graph.items() if a == package or a.startswith(package + ".")
           for b in bs if any(b == f or b.startswith(f + ".") for f in forbidden)]
    assert not bad, "; ".join(bad)


def test_modules_and_functions_are_short():
    long_modules, long_functions = [], []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        text = path.read_text()
        n = text.count("\n")
        if n > MAX_MODULE_LINES and rel not in LONG_MODULES_ALLOWED:
            long_modules.append(f"{rel} ({n} lines)")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    long_functions.append(f"{rel}:{node.lineno} {node.name} ({length} lines)")
    assert not long_modules, f"modules over {MAX_MODULE_LINES} lines: {long_modules}"
    assert not long_functions, f"functions over {MAX_FUNCTION_LINES} lines: {long_functions}"


def test_one_nodata_value():
    """No literal -9999 outside georay.io (every writer and reader uses io.NODATA)."""
    offenders = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.name == "io.py" and path.parent == PACKAGE:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and abs(node.value) == 9999:
                offenders.append(f"{path.relative_to(PACKAGE)}:{node.lineno}")
    assert not offenders, f"literal -9999 (use georay.io.NODATA): {offenders}"
