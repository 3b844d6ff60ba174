"""The walk from ``python train.py`` to the first loss, measured: which project files run, and which configs compose.

    python benchmarks/walk.py [OVERRIDE ...] [--json PATH] [--write-doc docs/architecture.md]

Runs the real command in this process, ``train.py modality=lidar renderer=neus preset=test trainer.max_steps=1
validate_before_fit=false threads=1`` (then the OVERRIDEs; outputs go to a temp folder), under a tracer, and stops
tracing when the first ``training_step`` returns its loss. ``preset=test``: no data-loader workers and no on-disk
data cache, so the dataset code runs in this process on every run (the tracer does not follow subprocesses);
``validate_before_fit=false``: the first loss is the training step's, not the validation pass's that a run does
first by default.

What counts (``trace_first_calls``): a project file (``train.py``, ``unipad/**``, ``callbacks/**``) counts when a
function defined in it runs: a ``def``, a lambda or a method, including a dataclass's generated ``__init__`` (it
counts for the file that defines the class). Executing a module or class body does not count, nor does any call
made while an ``import`` runs (a decorator, a module-level table): a file that is only imported is listed apart.
Each file is listed once, at its first counted call, in call order, with that call's function and phase:

- ``config``: before Hydra hands the composed config to ``train.py``'s ``main`` (the recipe checks, resolvers);
- ``assembly``: building the run from the config and Lightning's loop around the step (instantiation, trainer,
  callbacks' hooks, optimizers);
- ``data``: inside a LightningDataModule's method or ``torch.utils.data`` (datasets, samplers, collate);
- ``step``: inside the task's ``training_step`` (batch -> loss).

The phase of a call is the innermost of these frames on its stack. The headline count leaves out the speed layer
(``unipad/ops/``) and the sparse convolutions (``unipad/sparse/``), counted apart.

The config files are Hydra's defaults list for the same command line (what ``train.py ... --info defaults``
prints): the files of ``conf/`` in composition order, the ``conf/hydra/`` ones (Hydra's own settings) apart.

``--json PATH`` writes the result; ``--write-doc FILE`` replaces FILE's block between ``<!-- walk:begin -->`` and
``<!-- walk:end -->`` with the walk as printed, and the one between ``<!-- layers:begin -->`` and
``<!-- layers:end -->`` with the layer map of ``tests/unit/test_layers.py`` (both writes atomic). About 10 s on
one thread.
"""
from __future__ import annotations

import argparse
import datetime
import inspect
import json
import os
import runpy
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from types import FrameType
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
COMMAND = ["modality=lidar", "renderer=neus", "preset=test", "trainer.max_steps=1", "validate_before_fit=false",
           "threads=1"]
PROJECT = ("train.py", "unipad/", "callbacks/")  # the files the walk counts (paths relative to the root)
APART = ("unipad/ops/", "unipad/sparse/")         # counted, but outside the headline
PHASES = ("config", "assembly", "data", "step")
_IMPORTING = "<frozen importlib._bootstrap"       # importlib's frames: an import statement is running


@dataclass
class FirstCall:
    """A project file's first counted call."""
    file: str       # relative to the root, '/'-separated
    function: str   # qualified name of the function that ran first
    phase: str      # what ``phase_of`` said about the call ("" when none is given)


class FirstCallTracer:
    """Records, in order, the first counted call of each file under ``root`` that ``counts(rel_path)`` accepts.

    ``phase_of(frame)`` names the phase of a call (None: an import is running, the call does not count); the
    default asks only whether an import runs. ``stop`` (a function name): tracing ends when a function of that
    name in a counted file returns; its return value is kept in ``stopped_with``.
    """

    def __init__(self, root: Path, counts: Callable[[str], bool], phase_of: Callable[[FrameType], str | None]
                 | None = None, stop: str | None = None):
        self.root = str(Path(root).resolve()) + os.sep
        self.counts = counts
        self.phase_of = phase_of or (lambda frame: None if importing(frame) else "")
        self.stop = stop
        self.first: dict[str, FirstCall] = {}
        self.stopped = False
        self.stopped_with: Any = None
        self.imported: list[str] = []  # ``imported_only()`` when tracing stopped
        self._rel: dict[str, str | None] = {}  # co_filename -> counted relative path, or None

    def relative(self, filename: str) -> str | None:
        rel = self._rel.get(filename, "?")
        if rel == "?":
            real = os.path.realpath(filename)  # a symlinked package counts as its real file
            rel = real[len(self.root):].replace(os.sep, "/") if real.startswith(self.root) else None
            rel = self._rel[filename] = rel if rel is not None and self.counts(rel) else None
        return rel

    def _trace(self, frame: FrameType, event: str, arg: Any):
        if self.stopped:  # a thread started while tracing still calls in
            return None
        code = frame.f_code
        rel = self.relative(code.co_filename)
        name = code.co_qualname
        if rel is None:
            if code.co_filename != "<string>" or code.co_name != "__init__":
                return None
            rel, name = self._generated(frame)  # a dataclass's __init__: the class's file
            if rel is None:
                return None
        local = None
        if code.co_name == self.stop:
            frame.f_trace_lines = False
            local = self._at_stop  # sees the frame's return
        if rel in self.first or not code.co_flags & inspect.CO_OPTIMIZED:  # a module or class body
            return local
        phase = self.phase_of(frame)
        if phase is not None:
            self.first[rel] = FirstCall(rel, name, phase)
        return local

    def _generated(self, frame: FrameType) -> tuple[str | None, str]:
        cls = type(frame.f_locals.get("self"))
        module = sys.modules.get(cls.__module__)
        filename = getattr(module, "__file__", None)
        return (self.relative(filename) if filename else None), f"{cls.__qualname__}.__init__"

    def _at_stop(self, frame: FrameType, event: str, arg: Any):
        if event == "return" and not self.stopped:
            self.stopped, self.stopped_with = True, arg
            self.imported = self.imported_only()  # before the rest of the run imports more
            self.close()
        return self._at_stop

    def imported_only(self) -> list[str]:
        """Counted files of the modules loaded so far whose functions have not run, sorted."""
        files = {getattr(m, "__file__", None) for m in list(sys.modules.values())}
        rels = {self.relative(f) for f in files if f}
        return sorted(r for r in rels if r is not None and r not in self.first)

    def __enter__(self) -> FirstCallTracer:
        self._before = sys.gettrace(), threading.gettrace()  # a debugger's or coverage's, restored on close
        threading.settrace(self._trace)
        sys.settrace(self._trace)
        return self

    def close(self) -> None:
        sys.settrace(self._before[0])
        threading.settrace(self._before[1])  # type: ignore[arg-type]

    def __exit__(self, *exc) -> None:
        self.close()


def trace_first_calls(fn: Callable[[], Any], root: Path, counts: Callable[[str], bool], **kw) -> FirstCallTracer:
    """Run ``fn()`` under a :class:`FirstCallTracer` (keywords: ``phase_of``, ``stop``) and return the tracer."""
    with FirstCallTracer(root, counts, **kw) as tracer:
        fn()
    return tracer


def importing(frame: FrameType | None) -> bool:
    """Whether an import statement is running below ``frame``."""
    while frame is not None:
        if frame.f_code.co_filename.startswith(_IMPORTING):
            return True
        frame = frame.f_back
    return False


def run_phase(frame: FrameType | None, main_file: str, root: Path = ROOT, data_module: type | None = None
              ) -> str | None:
    """The phase of a call in the traced run (module docstring): the innermost marker frame on the stack decides;
    ``main_file``'s ``main`` marks the assembly, a method of a ``data_module`` (default: LightningDataModule) the
    data, a ``training_step`` under ``root`` the step. None while an import runs."""
    if data_module is None:
        from lightning import LightningDataModule as data_module

    phase = None
    while frame is not None:
        code = frame.f_code
        if code.co_filename.startswith(_IMPORTING):
            return None
        if phase is None:
            if code.co_name == "training_step" and code.co_filename.startswith(str(root)):
                phase = "step"
            elif f"{os.sep}torch{os.sep}utils{os.sep}data{os.sep}" in code.co_filename or (
                    code.co_varnames[:1] == ("self",) and code.co_flags & inspect.CO_OPTIMIZED
                    and isinstance(frame.f_locals.get("self"), data_module)):
                phase = "data"
            elif code.co_name == "main" and code.co_filename == main_file:
                phase = "assembly"
        frame = frame.f_back
    return phase or "config"


def in_project(rel: str) -> bool:
    return rel == PROJECT[0] or rel.startswith(PROJECT[1:]) and rel.endswith(".py")


def defaults_list(overrides: list[str], conf: Path = ROOT / "conf", name: str = "train") -> list[dict[str, Any]]:
    """Hydra's defaults list for config ``name`` in ``conf`` with ``overrides``, in composition order: config path,
    package, parent, and the file (relative to ``conf``'s parent; None: one of Hydra's own)."""
    from hydra._internal.config_loader_impl import ConfigLoaderImpl
    from hydra._internal.utils import create_config_search_path
    from hydra.types import RunMode

    loader = ConfigLoaderImpl(config_search_path=create_config_search_path(str(conf)))
    rows = []
    for d in loader.compute_defaults_list(name, overrides, RunMode.RUN).defaults:
        file = conf / f"{d.config_path}.yaml"
        rows.append({"config": d.config_path, "package": d.package or "", "parent": d.parent or "",
                     "file": file.relative_to(conf.parent).as_posix() if file.is_file() else None})
    return rows


def revision() -> str:
    """The checkout's commit ("+ changes" when the tracked files differ from it); "" outside a git checkout."""
    git = ["git", "-C", str(ROOT)]
    try:
        rev = subprocess.run([*git, "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True)
        changed = subprocess.run([*git, "diff", "--quiet", "HEAD"], capture_output=True, check=False).returncode != 0
    except (OSError, subprocess.CalledProcessError):
        return ""
    return rev.stdout.strip() + (" + changes" if changed else "")


def walk(extra: list[str]) -> dict[str, Any]:
    """Run the command (``COMMAND`` + ``extra``) under the tracer; the result ``--json`` writes."""
    import lightning  # noqa: F401  (imported before tracing: the walk's own cost, not the run's)
    import torch

    overrides = COMMAND + list(extra)
    train = ROOT / "train.py"
    with tempfile.TemporaryDirectory(prefix="unipad-walk-") as tmp:
        argv, cwd = sys.argv, os.getcwd()
        sys.argv = [str(train), *overrides, f"paths.output_dir={tmp}"]
        os.chdir(ROOT)
        tracer = FirstCallTracer(ROOT, in_project, lambda f: run_phase(f, str(train)), stop="training_step")
        try:
            with tracer:
                runpy.run_path(str(train), run_name="__main__")
        except SystemExit as e:
            if e.code not in (None, 0):
                raise SystemExit(f"error: train.py {' '.join(overrides)} exited with {e.code}") from None
        finally:
            sys.argv = argv
            os.chdir(cwd)
    if not tracer.stopped:
        raise SystemExit(f"error: train.py {' '.join(overrides)} finished without calling training_step")
    calls = list(tracer.first.values())
    configs = defaults_list(overrides)
    loss = tracer.stopped_with
    return {
        "command": "python train.py " + " ".join(overrides),
        "date": datetime.date.today().isoformat(),
        "revision": revision(),
        "first_loss": float(loss.detach()) if isinstance(loss, torch.Tensor) and loss.numel() == 1 else None,
        "files": [asdict(c) | {"layer": layer_of(c.file)} for c in calls],
        "headline": sum(not c.file.startswith(APART) for c in calls),
        "apart": {p: sum(c.file.startswith(p) for c in calls) for p in APART},
        "per_phase": {p: sum(c.phase == p and not c.file.startswith(APART) for c in calls) for p in PHASES},
        "imported_only": tracer.imported,
        "configs": configs,
        "config_files": sum(c["file"] is not None and not c["config"].startswith("hydra/") for c in configs),
        "hydra_config_files": sum(c["file"] is not None and c["config"].startswith("hydra/") for c in configs),
    }


def module_of(rel: str) -> str | None:
    """The dotted module of a counted file (``callbacks/`` installs as ``unipad.callbacks``); None for train.py."""
    if not rel.endswith(".py") or "/" not in rel:
        return None
    parts = rel[:-3].split("/")
    parts = ["unipad", *parts] if parts[0] == "callbacks" else parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer_map() -> tuple[list[list[str]], Callable[[str], str | None]]:
    """The package's layers, lowest first, and ``node_of``, from the layer test (its ``LAYERS`` is the map)."""
    sys.path.insert(0, str(ROOT))
    try:
        from tests.unit.test_layers import LAYERS, node_of
    finally:
        sys.path.remove(str(ROOT))
    return LAYERS, node_of


def layer_of(rel: str) -> str:
    """``rel``'s layer number as text ("" for train.py or a file in no layer)."""
    layers, node_of = layer_map()
    module = module_of(rel)
    node = node_of(module) if module else None
    return next((str(i) for i, nodes in enumerate(layers) if node in nodes), "")


def layers_report() -> str:
    """The layer map as a Markdown table: each layer's folders (``unipad/x/``) and modules (``unipad/x.py``)."""
    layers, _ = layer_map()

    def where(node: str) -> str:
        path = ROOT / Path(*node.split("."))
        if node == "unipad":
            return "`unipad/__init__.py`"
        if node == "unipad.callbacks":
            return "`callbacks/`"
        rel = path.relative_to(ROOT).as_posix()
        return f"`{rel}/`" if path.is_dir() else f"`{rel}.py`"

    lines = ["| layer | folders and modules |", "|---|---|"]
    lines += [f"| {i} | {', '.join(where(n) for n in nodes)} |" for i, nodes in enumerate(layers)]
    return "\n".join(lines) + "\n"


def report(r: dict[str, Any]) -> str:
    """The walk as Markdown (what the script prints and ``--write-doc`` writes)."""
    apart = ", ".join(f"{n} in `{p}`" for p, n in r["apart"].items())
    phases = ", ".join(f"{r['per_phase'][p]} {p}" for p in PHASES)
    lines = [
        f"Generated by `python benchmarks/walk.py` on {r['date']}"
        + (f" at {r['revision']}" if r["revision"] else "") + f": `{r['command']}` (outputs in a temp folder),",
        "traced from `train.py`'s start to the first `training_step`'s loss"
        + (f" ({r['first_loss']:.4g})." if r["first_loss"] is not None else "."),
        "",
        f"**{r['headline']} code files** outside `unipad/ops/` and `unipad/sparse/` ({phases}); apart: {apart}.",
        (f"**{r['config_files']} config files** composed from `conf/` (+ {r['hydra_config_files']} of Hydra's own "
         "settings in `conf/hydra/`)."),
        "",
        ("A file counts when a function defined in it runs (not a module or class body, not during an import), "
         "listed at its first call; phase: `config` before Hydra hands the config to `train.py`'s `main`, "
         "`data` inside a data module or `torch.utils.data`, `step` inside `training_step`, `assembly` the rest."),
        "",
        "| # | phase | layer | file | first function run |",
        "|---|---|---|---|---|",
    ]
    n = 0
    for c in r["files"]:
        mark = "" if c["file"].startswith(APART) else str(n := n + 1)
        lines.append(f"| {mark} | {c['phase']} | {c['layer']} | `{c['file']}` | `{c['function']}` |")
    lines += ["", f"Imported, no function run ({len(r['imported_only'])}): "
              + ", ".join(f"`{f}`" for f in r["imported_only"]) + ".", "",
              "Config files in composition order (Hydra's defaults list; `train.py ... --info defaults`):", "",
              "| config | package | from |", "|---|---|---|"]
    for c in r["configs"]:
        if c["file"] is not None and not c["config"].startswith("hydra/"):
            lines.append(f"| `{c['file']}` | `{c['package'] or '_global_'}` | {c['parent'] or '-'} |")
    return "\n".join(lines) + "\n"


def markers(block: str) -> tuple[str, str]:
    """The lines that open and close a generated block of the doc (``walk``, ``layers``)."""
    return f"<!-- {block}:begin -->", f"<!-- {block}:end -->"


def replace_blocks(doc: str, blocks: dict[str, str], name: str) -> str:
    """``doc`` with each named block's text replaced (``name``: the file, for the error)."""
    for block, text in blocks.items():
        begin, end = markers(block)
        i, j = doc.find(begin), doc.find(end)
        if i < 0 or j < i:
            raise ValueError(f"{name}: expected a block between '{begin}' and '{end}' to replace")
        doc = doc[: i + len(begin)] + "\n" + text + doc[j:]
    return doc


def write_doc(path: Path, blocks: dict[str, str]) -> None:
    """Replace the named blocks of ``path`` (atomic: readers see the old file or the new one)."""
    from unipad.artifacts.checkpoint import atomic_path

    doc = replace_blocks(path.read_text(), blocks, str(path))
    with atomic_path(path) as tmp:
        tmp.write_text(doc)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("overrides", nargs="*", help="more train.py overrides, after the walk's own")
    ap.add_argument("--json", type=Path, help="write the result here")
    ap.add_argument("--write-doc", type=Path, help="replace this Markdown file's walk and layers blocks")
    args = ap.parse_args(argv)
    try:
        if args.write_doc is not None:  # before the run: a missing block fails at once
            replace_blocks(args.write_doc.read_text(), {"walk": "", "layers": ""}, str(args.write_doc))
        r = walk(args.overrides)
        text = report(r)
        print(text)
        if args.json is not None:
            from unipad.artifacts.checkpoint import atomic_path

            with atomic_path(args.json) as tmp:
                tmp.write_text(json.dumps(r, indent=1) + "\n")
        if args.write_doc is not None:
            write_doc(args.write_doc, {"walk": text, "layers": layers_report()})
    except (ValueError, OSError) as e:
        print(f"error: {e.filename}: {e.strerror}" if isinstance(e, OSError) else f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
