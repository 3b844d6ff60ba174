"""benchmarks/doc_commands.py: what it extracts from a doc's ``bash`` fences, what it skips, what it fills in."""
import sys

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import doc_commands

DOC = """# title
```bash
make train   # 1. first
# a comment line
python train.py task=detection \\
    pretrained=RUN/pretrained.pt   # joined

python eval.py ckpt=RUN/finetuned.pt 'x=a # not a comment'
```
```python
import torch
```
```
python train.py not_bash=1
```
```bash
tensorboard --logdir outputs/runs
```
"""


def test_the_extraction_finds_the_bash_fences_and_joins_continuations():
    assert doc_commands.bash_lines(DOC) == [
        (3, "make train   # 1. first"),
        (5, "python train.py task=detection pretrained=RUN/pretrained.pt   # joined"),
        (8, "python eval.py ckpt=RUN/finetuned.pt 'x=a # not a comment'"),
        (17, "tensorboard --logdir outputs/runs"),
    ]
    assert [[n for n, _ in f] for f in doc_commands.fences(DOC)] == [[3, 5, 8], [17]]


def test_placeholders_are_filled_in_the_code_not_in_the_comment():
    made = []
    need = lambda name: made.append(name) or f"/w/{name}"
    line = "python convert.py to-mmdet3d RUN/pretrained.pt x.pth   # RUN = that run folder, /tmp/ not here"
    assert doc_commands.fill(line, need) == ("python convert.py to-mmdet3d /w/pretrain/pretrained.pt x.pth   "
                                             "# RUN = that run folder, /tmp/ not here")
    assert doc_commands.fill("python eval.py 'k=a #b' ckpt=RUN/checkpoints/", need) == \
        "python eval.py 'k=a #b' ckpt=/w/detection/checkpoints/"  # a quoted # starts no comment
    assert doc_commands.fill("python train.py modality=camera encoder=convnext_s pretrained=PATH", need) == \
        "python train.py modality=camera encoder=convnext_s pretrained=/w/camera_convnext_s/pretrained.pt"
    assert doc_commands.fill("RUN=$(ls -d x) && python a.py pretrained=${RUN}pretrained.pt --out /tmp/w", need) \
        == "RUN=$(ls -d x) && python a.py pretrained=${RUN}pretrained.pt --out /w/tmp/w"  # a shell variable stays
    assert made == ["pretrain", "detection", "camera_convnext_s", "tmp"]


def test_every_skip_has_a_reason_and_long_benchmarks_are_skipped():
    assert all(isinstance(r, str) and len(r) > 5 for r in doc_commands.SKIPPED.values())
    assert doc_commands.skip_reason("python eval.py ckpt=RUN/finetuned.pt data=nuscenes data.root=/d") == \
        doc_commands.SKIPPED["python eval.py ckpt=RUN/finetuned.pt data=nuscenes"]
    assert doc_commands.skip_reason("python benchmarks/pretrain_gain.py --preset default") == doc_commands.LONG
    assert doc_commands.skip_reason("python benchmarks/step.py") == doc_commands.LONG  # no quick size
    assert doc_commands.skip_reason("python benchmarks/walk.py --write-doc docs/architecture.md") is None
    assert doc_commands.skip_reason("python train.py task=detection") is None
    assert doc_commands.FIXTURES["detection"][-1] == "pretrained={pretrain}/pretrained.pt"  # made from "pretrain"
