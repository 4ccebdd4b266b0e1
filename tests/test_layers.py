"""The layering of design.md, checked by walking every module's imports (evo core/tools/cli style):
fusion.core imports nothing of ours; frontend and backend import fusion.core only and never each
other; gtsam only under backend/; onnxruntime only inside matcher modules."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append(node.module)
    return out


def _modules(pkg: str) -> list[Path]:
    return sorted((ROOT / pkg).rglob("*.py"))


def test_core_imports_nothing_of_ours() -> None:
    for p in _modules("fusion/core"):
        for m in _imports(p):
            top = m.split(".")[0]
            assert top not in ("frontend", "backend"), f"{p}: imports {m}"
            if top == "fusion":
                assert m.startswith("fusion.core"), f"{p}: fusion.core must not import {m}"
            assert top not in ("cv2", "gtsam", "onnxruntime", "rasterio", "filterpy", "kiss_icp"), f"{p}: {m}"


def test_frontend_and_backend_import_core_only() -> None:
    for pkg, other in (("frontend", "backend"), ("backend", "frontend")):
        for p in _modules(pkg):
            for m in _imports(p):
                top = m.split(".")[0]
                assert top != other, f"{p}: {pkg} must not import {m}"
                if top == "fusion":
                    assert m.startswith("fusion.core"), f"{p}: {pkg} may import fusion.core only, not {m}"


def test_heavy_imports_stay_in_their_place() -> None:
    for pkg in ("fusion", "frontend", "backend"):
        for p in _modules(pkg):
            rel = p.relative_to(ROOT).as_posix()
            for m in _imports(p):
                top = m.split(".")[0]
                if top == "gtsam":
                    assert rel.startswith("backend/"), f"{rel}: gtsam outside backend/"
                if top == "onnxruntime":
                    assert rel.startswith("frontend/matchers/"), f"{rel}: onnxruntime outside the matchers"
