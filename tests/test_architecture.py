"""The source tree's shape: no function over 80 lines, no file over 600, no import cycle between the
modules of fusion, frontend and backend (imports inside functions count too)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fusion", "frontend", "backend")
MAX_FUNCTION_LINES = 80
MAX_FILE_LINES = 600


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            out[name.removesuffix(".__init__")] = path
    return out


def _imported(module: str, path: Path, node: ast.AST, known: dict[str, Path]) -> set[str]:
    """The known modules an import statement names (``from a.b import c`` names a.b, or a.b.c if that is
    a module; relative imports resolved)."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    elif isinstance(node, ast.ImportFrom):
        base = node.module or ""
        if node.level:
            parts = module.split(".")
            keep = len(parts) - node.level + (1 if path.name == "__init__.py" else 0)
            base = ".".join(parts[:keep] + ([base] if base else []))
        names = [base] + [f"{base}.{a.name}" for a in node.names]
    else:
        return set()
    hits = set()
    for n in names:
        while n and n not in known:
            n = n.rpartition(".")[0]
        if n:
            hits.add(n)
    return hits


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in edges:
        if v not in index:
            visit(v)
    return out


def test_no_long_function_no_long_file_no_import_cycle():
    known = _modules()
    long_functions, long_files = [], []
    edges: dict[str, set[str]] = {m: set() for m in known}
    for module, path in known.items():
        text = path.read_text(encoding="utf-8")
        if len(text.splitlines()) > MAX_FILE_LINES:
            long_files.append(f"{path.relative_to(ROOT)}: {len(text.splitlines())} lines")
        tree = ast.parse(text)
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = (node.end_lineno or node.lineno) - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long_functions.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name}: {n} lines")
            # a submodule naming its own package (``from backend import factors``) is no cycle: the package's
            # __init__ runs first whatever the order
            edges[module] |= {m for m in _imported(module, path, node, known) if m != module
                              and not module.startswith(m + ".")}
    assert not long_functions, long_functions
    assert not long_files, long_files
    assert not _cycles(edges), _cycles(edges)


def test_the_checks_find_what_they_look_for(tmp_path):
    # the cycle finder on a made-up graph, and the relative import resolver on a package's __init__
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []
    known = {"p": tmp_path / "p" / "__init__.py", "p.q": tmp_path / "p" / "q.py"}
    node = ast.parse("from .q import x").body[0]
    assert _imported("p", known["p"], node, known) == {"p.q"}
