"""benchmarks/walk.py: the tracer lists the files whose functions run, in first-call order, and nothing that was only
imported; the tracing stops at the named function's return; the doc's generated blocks are replaced in place; the layer
column reads the layer test's map."""
import importlib
import runpy
import sys
import textwrap

import pytest

from tests.conftest import ROOT
from tests.unit.test_layers import LAYER_OF

sys.path.insert(0, str(ROOT / "benchmarks"))
import walk

STUBS = {
    # run() imports d (whose body calls c.table(): an import-time call, not counted), then calls b.f
    "walkstub_a.py": """
        import walkstub_b

        def run():
            import walkstub_d
            return walkstub_b.f()

        def stop_then_more():
            walkstub_b.loss()
            return walkstub_b.f()

        if __name__ == "__main__":  # run as a script (as the walk runs train.py): the module body is no call
            run()
    """,
    "walkstub_b.py": """
        import walkstub_c

        def f():
            return walkstub_c.Box(2).twice()  # the dataclass's generated __init__ counts for walkstub_c

        def loss():
            return 2.5
    """,
    "walkstub_c.py": """
        import dataclasses

        @dataclasses.dataclass
        class Box:
            x: int

            def twice(self):
                return 2 * self.x

        def table():
            return [1, 2]
    """,
    "walkstub_d.py": """
        import walkstub_c

        TABLE = walkstub_c.table()

        class Unused:  # a class body runs at import: not a call
            y = 1

        def never():
            pass
    """,
    # the phase markers: main (assembly), a data module's method (data), training_step (step); probe() asks
    "walkstub_phases.py": """
        import sys

        PHASE_OF = None  # set by the test

        def probe():
            return PHASE_OF(sys._getframe(1))

        class DataModule:  # stands in for LightningDataModule
            pass

        class Data(DataModule):
            def setup(self, stage=None):
                return probe()

        class Task:
            def training_step(self):
                return [probe(), Data().setup()]  # the innermost marker decides

        def main():
            return [probe(), Data().setup(), Task().training_step()]
    """,
}


@pytest.fixture
def stubs(tmp_path, monkeypatch):
    for name, text in STUBS.items():
        (tmp_path / name).write_text(textwrap.dedent(text))
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    for name in STUBS:
        sys.modules.pop(name[:-3], None)


def counts_stubs(rel: str) -> bool:
    return rel.startswith("walkstub_")


def test_files_whose_functions_run_in_first_call_order(stubs):
    t = walk.trace_first_calls(lambda: runpy.run_path(str(stubs / "walkstub_a.py"), run_name="__main__"), stubs,
                               counts_stubs)
    assert [(c.file, c.function) for c in t.first.values()] == [
        ("walkstub_a.py", "run"), ("walkstub_b.py", "f"), ("walkstub_c.py", "Box.__init__")]
    assert sys.modules["walkstub_d"].TABLE == [1, 2]  # d's import-time call ran, and was not counted


def test_tracing_stops_when_the_named_function_returns(stubs):
    before = sys.gettrace()
    t = walk.trace_first_calls(lambda: importlib.import_module("walkstub_a").stop_then_more(), stubs, counts_stubs,
                               stop="loss")
    assert t.stopped and t.stopped_with == 2.5
    assert [(c.file, c.function) for c in t.first.values()] == [("walkstub_a.py", "stop_then_more"),
                                                                ("walkstub_b.py", "loss")]  # c runs after it
    assert t.imported == ["walkstub_c.py"]  # loaded (by b), no function run before the stop
    assert sys.gettrace() is before  # the tracer in place before (none, or coverage's) is back


def test_phase_of_a_call_is_the_innermost_marker_on_the_stack(stubs):
    m = importlib.import_module("walkstub_phases")
    m.PHASE_OF = lambda frame: walk.run_phase(frame, m.__file__, stubs, m.DataModule)
    assert m.probe() == "config"  # before main
    assert m.main() == ["assembly", "data", ["step", "data"]]
    assert walk.run_phase(None, m.__file__, stubs, m.DataModule) == "config"


def test_write_doc_replaces_only_the_marked_blocks(tmp_path):
    (wb, we), (lb, le) = walk.markers("walk"), walk.markers("layers")
    doc = tmp_path / "architecture.md"
    doc.write_text(f"# Title\n{lb}\nold map\n{le}\nkept\n{wb}\nold walk\n{we}\nalso kept\n")
    walk.write_doc(doc, {"walk": "new walk\n", "layers": "new map\n"})
    assert doc.read_text() == f"# Title\n{lb}\nnew map\n{le}\nkept\n{wb}\nnew walk\n{we}\nalso kept\n"
    doc.write_text(f"{lb}\nmap only\n{le}\n")
    with pytest.raises(ValueError, match="architecture.md: expected a block between '<!-- walk:begin -->'"):
        walk.write_doc(doc, {"layers": "x\n", "walk": "y\n"})
    assert doc.read_text() == f"{lb}\nmap only\n{le}\n"  # nothing written


def test_defaults_list_names_the_composed_files_in_order(tmp_path):
    conf = tmp_path / "conf"
    for name, text in {"train": "defaults:\n  - _self_\n  - model: small\n  - preset: null\nseed: 0\n",
                       "model/small": "defaults:\n  - /part@parts.a: x\nwidth: 2\n",
                       "part/x": "depth: 1\n", "preset/test": "# @package _global_\nseed: 1\n"}.items():
        (conf / name).parent.mkdir(parents=True, exist_ok=True)
        (conf / f"{name}.yaml").write_text(text)
    rows = walk.defaults_list(["preset=test"], conf)
    ours = [(r["file"], r["package"], r["parent"]) for r in rows if r["file"] is not None]
    assert ours == [("conf/train.yaml", "", "<root>"), ("conf/part/x.yaml", "model.parts.a", "model/small"),
                    ("conf/model/small.yaml", "model", "train"), ("conf/preset/test.yaml", "", "train")]
    assert any(r["config"] == "hydra/config" and r["file"] is None for r in rows)  # Hydra's own


def test_layer_of_reads_the_layer_map():
    assert walk.module_of("callbacks/render_maps.py") == "unipad.callbacks.render_maps"
    assert walk.module_of("unipad/renderers/sampling/__init__.py") == "unipad.renderers.sampling"
    assert walk.module_of("train.py") is None
    files = {"unipad/types.py": "unipad.types", "unipad/losses/render.py": "unipad.losses",
             "unipad/tasks/pretrain.py": "unipad.tasks", "callbacks/render_maps.py": "unipad.callbacks"}
    assert {f: walk.layer_of(f) for f in files} == {f: str(LAYER_OF[node]) for f, node in files.items()}
    assert walk.layer_of("train.py") == ""
