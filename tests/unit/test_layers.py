"""The package's layers: every module imports, and no module imports from a higher layer or in a cycle.

The order (lowest first) is the README's "Layout" section. A module belongs to the longest node that
names it (``unipad.renderers.sampling.x`` -> ``unipad.renderers.sampling``, ``unipad.renderers.neus``
-> ``unipad.renderers``). An import is allowed when the imported node's layer is at or below the
importer's; between nodes of one layer, imports must not form a cycle. Imports inside functions count.
"""
from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

LAYERS: list[list[str]] = [
    # 0 core: the grid, the data contracts, the run artifacts (checkpoint format, atomic writes, locks, exports,
    #   merges) and the speed layer unipad.ops (compiled-kernel build cache, worker pool, C kernels, hand-written
    #   autograd Functions beside their references; the synthetic world's camera raycaster uses the build cache,
    #   so it sits below the data)
    ["unipad", "unipad.geometry", "unipad.types", "unipad.errors", "unipad.artifacts", "unipad.ops"],
    # 1 data sources (nuScenes, the synthetic world) and the class tables
    ["unipad.data"],
    # 2 building blocks: sparse convs, the fields (SDF, Gaussian; their lookup is in ops), boxes, masks, ray
    #   selection, metrics, along-ray sampling, compositing and splatting (the renderers' lowest layer)
    #   augmentations that need box overlaps (GT-paste's object database; the data modules reach it through
    #   unipad.data.transforms.attach_steps, without importing it)
    ["unipad.sparse", "unipad.fields", "unipad.boxes", "unipad.masking", "unipad.rays", "unipad.metrics",
     "unipad.augment",
     "unipad.renderers.compositing", "unipad.renderers.sampling", "unipad.renderers.splatting"],
    # 3 losses
    ["unipad.losses"],
    # 4 model components, the evaluators (devkit scoring, render metrics) and the pictures of results
    ["unipad.encoders", "unipad.view_transforms", "unipad.necks", "unipad.heads", "unipad.renderers", "unipad.eval",
     "unipad.pretext", "unipad.plotting"],
    # 5 LightningModules
    ["unipad.tasks"],
    # 6 the application: callbacks, run assembly, stages and tools, loggers, sweeps, converters
    ["unipad.callbacks", "unipad.app", "unipad.loggers", "unipad.sweeps", "unipad.interop"],
]
LAYER_OF = {node: i for i, nodes in enumerate(LAYERS) for node in nodes}


def source_modules() -> dict[str, Path]:
    """Dotted module name -> file, for ``unipad/`` and the top-level ``callbacks/`` (installed as unipad.callbacks)."""
    mods = {}
    for folder, package in ((ROOT / "unipad", "unipad"), (ROOT / "callbacks", "unipad.callbacks")):
        for path in folder.rglob("*.py"):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join([package, *parts])] = path
    return mods


def node_of(module: str) -> str | None:
    """The longest layer node naming ``module`` (None: not in any layer); ``unipad`` is the package root alone."""
    best = None
    for node in LAYER_OF:
        names = module == node or (node != "unipad" and module.startswith(node + "."))
        if names and (best is None or len(node) > len(best)):
            best = node
    return best


def imports_of(module: str, path: Path) -> set[str]:
    """unipad modules imported anywhere in the file (absolute names; relative imports resolved)."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            found.add(base)
            found.update(f"{base}.{a.name}" for a in node.names)  # `from pkg import module`
    return {m for m in found if m == "unipad" or m.startswith("unipad.")}


def layer_violations(edges: dict[str, set[str]]) -> list[str]:
    """Upward imports and cycles in a node graph ``importer node -> imported nodes``."""
    problems = []
    for a, targets in edges.items():
        for b in targets:
            if LAYER_OF[b] > LAYER_OF[a]:
                problems.append(f"upward import: {a} (layer {LAYER_OF[a]}) imports {b} (layer {LAYER_OF[b]})")
    # cycles: depth-first search over node edges (self-imports inside a node are fine)
    state: dict[str, int] = {}

    def visit(n: str, stack: list[str]) -> None:
        state[n] = 1
        for m in sorted(edges.get(n, ())):
            if m == n:
                continue
            if state.get(m) == 1:  # on the current path
                problems.append("cycle: " + " -> ".join(stack[stack.index(m):] + [m]))
            elif m not in state:
                visit(m, stack + [m])
        state[n] = 2

    for n in sorted(edges):
        if n not in state:
            visit(n, [n])
    return problems


def node_graph() -> dict[str, set[str]]:
    mods = source_modules()
    edges: dict[str, set[str]] = {}
    for module, path in mods.items():
        src = node_of(module)
        assert src is not None, f"{module} ({path}) is in no layer: add it to LAYERS and the README's Layout"
        for imported in imports_of(module, path):
            dst = node_of(imported)
            if dst is not None and (imported in mods or any(m.startswith(imported + ".") for m in mods)):
                edges.setdefault(src, set()).add(dst)
        edges.setdefault(src, set())
    return edges


def test_no_upward_or_circular_imports_between_layers():
    assert layer_violations(node_graph()) == []


def test_the_check_finds_an_upward_import_and_a_cycle():
    graph = {node: set() for node in LAYER_OF}
    graph["unipad.types"] = {"unipad.tasks"}  # core importing a LightningModule
    graph["unipad.encoders"] = {"unipad.heads"}
    graph["unipad.heads"] = {"unipad.encoders"}  # same layer, but a cycle
    found = layer_violations(graph)
    assert any(p.startswith("upward import: unipad.types") for p in found)
    assert any(p.startswith("cycle:") and "unipad.encoders" in p and "unipad.heads" in p for p in found)


# what layer 0 may import besides itself: the core must load without Lightning, Hydra or the data libraries
CORE_THIRD_PARTY = {"torch", "numpy", "omegaconf", "yaml"}  # yaml: omegaconf's own dependency


def outside_imports(path: Path) -> set[str]:
    """Top-level names of the non-unipad, non-standard-library packages a file imports (anywhere in it)."""
    import sys

    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name.partition(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            names.add(node.module.partition(".")[0])
    return {n for n in names if n not in sys.stdlib_module_names and n not in ("unipad", "__future__")}


def test_layer_0_imports_only_torch_numpy_omegaconf_yaml():
    mods = source_modules()
    found = {m: sorted(outside_imports(p) - CORE_THIRD_PARTY) for m, p in mods.items() if LAYER_OF.get(node_of(m)) == 0}
    assert found and {m: names for m, names in found.items() if names} == {}


def test_outside_imports_sees_lightning(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("import os\nimport torch.nn\ndef f():\n    from lightning.pytorch import Callback\n")
    assert outside_imports(f) == {"torch", "lightning"}


@pytest.mark.parametrize("module", sorted(source_modules()))
def test_every_module_imports(module):
    importlib.import_module(module)
