"""Sampling and compositing are the lowest layer of unipad.renderers: they never import a renderer."""
import ast

import pytest

from tests.conftest import ROOT

PKG = ROOT / "unipad" / "renderers"
LOW = sorted((PKG / "sampling").glob("*.py")) + [PKG / "compositing.py"]
RENDERER_MODULES = {f"unipad.renderers.{m}" for m in ("base", "neus", "volsdf", "unisurf")}


def _imports(path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return out


@pytest.mark.parametrize("path", LOW, ids=lambda p: p.relative_to(PKG).as_posix())
def test_low_layer_imports_no_renderer(path):
    assert not _imports(path) & RENDERER_MODULES
    if path.name == "compositing.py":
        assert not any(m.startswith("unipad.renderers.sampling") for m in _imports(path))
