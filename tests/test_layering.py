"""The package's imports run one way (docs: DESIGN.md section 1): no cycles, no hidden function-level imports.

An AST scan of tracker_lite/ and cli/ (installed as tracker_lite.cli). Each subpackage has a layer;
a module may import its own subpackage and lower layers only, so a new cycle fails here, naming
the import that closes it.
"""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = {
    "files": 0, "resources": 0, "config": 1,
    "nn": 2,
    "task": 3, "report": 3,
    "envs": 4,
    "hw": 5,                      # hw may use envs, never the reverse
    "model": 6,
    "control": 7,
    "run": 8,
    "users": 9,
    "bench": 10, "cli": 10,
}
OPTIONAL_EXTRAS = {"gymnasium"}   # imported where used, so the package imports without them


def _modules():
    for base, prefix in ((ROOT / "tracker_lite", ("tracker_lite",)), (ROOT / "cli", ("tracker_lite", "cli"))):
        for path in sorted(base.rglob("*.py")):
            rel = path.relative_to(base).with_suffix("")
            parts = prefix + tuple(p for p in rel.parts if p != "__init__")
            yield path, parts, path.name == "__init__.py"


def _subpackage(parts: tuple[str, ...]) -> str:
    return parts[1] if len(parts) > 1 else "tracker_lite"


def _targets(node, parts, is_pkg) -> list[tuple[str, ...]]:
    """The tracker_lite modules an import statement names (absolute parts)."""
    if isinstance(node, ast.Import):
        return [tuple(a.name.split(".")) for a in node.names if a.name.split(".")[0] == "tracker_lite"]
    if node.level == 0:
        mod = tuple((node.module or "").split("."))
        return [mod] if mod[0] == "tracker_lite" else []
    base = parts if is_pkg else parts[:-1]
    base = base[:len(base) - (node.level - 1)]
    return [base + tuple(node.module.split("."))] if node.module else [base + (a.name,) for a in node.names]


def _scan():
    edges, inner = [], []
    for path, parts, is_pkg in _modules():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for fn in ast.walk(tree):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for node in ast.walk(fn):
                    if isinstance(node, (ast.Import, ast.ImportFrom)):
                        names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                        if not all(n.split(".")[0] in OPTIONAL_EXTRAS for n in names) or getattr(node, "level", 0):
                            inner.append(f"{path.relative_to(ROOT)}:{node.lineno}: {ast.unparse(node)}")
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                for target in _targets(node, parts, is_pkg):
                    edges.append((path.relative_to(ROOT), parts, target, node.lineno))
    return edges, inner


def test_no_function_level_imports():
    _, inner = _scan()
    assert not inner, "imports inside functions hide the dependency graph:\n" + "\n".join(inner)


def test_imports_go_down_the_layers_only():
    edges, _ = _scan()
    bad = []
    for path, parts, target, line in edges:
        src, dst = _subpackage(parts), _subpackage(target)
        if src == dst or dst == "tracker_lite":
            continue
        assert src in LAYERS and dst in LAYERS, f"{path}:{line}: add {src if src not in LAYERS else dst!r} to LAYERS"
        if LAYERS[dst] >= LAYERS[src] and not (src == "cli" and dst == "bench"):
            bad.append(f"{path}:{line}: {src} (layer {LAYERS[src]}) imports {'.'.join(target)} (layer {LAYERS[dst]})")
    assert not bad, "imports that run up the layers (and so can close a cycle):\n" + "\n".join(bad)


def _module_cycle() -> list[tuple] | None:
    """The first import cycle between modules (a list of module paths, first = last), or None."""
    edges, _ = _scan()
    graph: dict[tuple, set] = {}
    names = {parts for _, parts, _ in _modules()}
    for _, parts, target, _ in edges:
        while target and target not in names:          # `from .x import name` names a module or a symbol
            target = target[:-1]
        if target and target != parts and not (len(target) < len(parts) and parts[:len(target)] == target):
            graph.setdefault(parts, set()).add(target)
    state: dict[tuple, int] = {}
    stack: list[tuple] = []

    def visit(node):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_no_module_level_cycles():
    cycle = _module_cycle()
    assert cycle is None, "import cycle: " + " -> ".join(".".join(c) for c in cycle)


def test_the_scan_sees_a_cycle(tmp_path, monkeypatch):
    """The checks above can fail: a planted upward import is reported."""
    pkg = tmp_path / "tracker_lite"
    (pkg / "nn").mkdir(parents=True)
    (pkg / "run").mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "nn" / "__init__.py").write_text("from ..run.loop import f\n")
    (pkg / "run" / "__init__.py").write_text("")
    (pkg / "run" / "loop.py").write_text("from ..nn import x\n\ndef f():\n    from ..nn import y\n")
    (tmp_path / "cli").mkdir()
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path)
    edges, inner = _scan()
    assert inner and "loop.py:4" in inner[0]
    cycle = _module_cycle()                          # nn -> run.loop -> nn
    assert cycle is not None and ("tracker_lite", "nn") in cycle and ("tracker_lite", "run", "loop") in cycle
    try:
        test_imports_go_down_the_layers_only()
    except AssertionError as e:
        assert "nn (layer 2) imports tracker_lite.run" in str(e)
    else:
        raise AssertionError("the upward import nn -> run was not reported")
