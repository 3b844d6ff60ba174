"""Checkpoints users expect: the opt-in best one (``callbacks.best``, unipad.app.run) and ``eval.py ckpt=RUN/checkpoints/``,
every checkpoint of a folder scored in step order and collated (unipad.app.evaluate)."""
from __future__ import annotations

import json

import pytest
import torch

from unipad.app import evaluate as ev


def _ckpt(path, step):
    torch.save({"global_step": step, "state_dict": {}, "unipad_config": {"optimized_metric": "val/NDS"}}, path)


@pytest.fixture
def folder(tmp_path):
    d = tmp_path / "run" / "checkpoints"
    d.mkdir(parents=True)
    _ckpt(d / "last.ckpt", 5)
    _ckpt(d / "epoch=0-step=2.ckpt", 2)
    _ckpt(d / "best.ckpt", 2)
    (d / "corrupt.ckpt").write_bytes(b"not a torch file")
    (d / ".last.ckpt.123.tmp").write_bytes(b"")  # an atomic writer's temp file
    (d / "notes.txt").write_text("x")
    return d


def test_checkpoints_are_listed_in_step_order(folder, tmp_path):
    found = ev.checkpoints_in(folder)
    assert [(p.name, s) for p, s, _ in found] == [("best.ckpt", 2), ("epoch=0-step=2.ckpt", 2), ("last.ckpt", 5),
                                                  ("corrupt.ckpt", None)]
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match=r"^ckpt=.*empty: no checkpoint \(\*\.ckpt\) in the folder"):
        ev.checkpoints_in(tmp_path / "empty")


def test_evaluate_all_scores_each_then_collates(folder, monkeypatch):
    scored = []

    def fake_evaluate(path, overrides, out, compose_fn):
        scored.append((path.name, out.name, list(overrides)))
        if path.name == "corrupt.ckpt":
            raise ValueError(f"ckpt={path}: truncated or corrupt file")
        step = torch.load(path, weights_only=False)["global_step"]
        return {"val/NDS": 0.1 * step, "val/loss": 1.0 / step, "val/AP_car": 0.5}

    monkeypatch.setattr(ev, "evaluate", fake_evaluate)
    with pytest.raises(ValueError, match=r"1 of 4 checkpoint\(s\) could not be scored \(first: corrupt.ckpt: ckpt="):
        ev.evaluate_all(folder, ["data.val_split=val"])
    out = folder.parent / "eval_checkpoints"  # beside checkpoints/, one folder per file
    assert scored == [("best.ckpt", "best", ["data.val_split=val"]), ("epoch=0-step=2.ckpt", "epoch=0-step=2",
                      ["data.val_split=val"]), ("last.ckpt", "last", ["data.val_split=val"]),
                      ("corrupt.ckpt", "corrupt", ["data.val_split=val"])]
    rows = json.loads((out / "checkpoints.json").read_text())["rows"]
    assert [(r["file"], r["step"]) for r in rows] == [("best.ckpt", 2), ("epoch=0-step=2.ckpt", 2), ("last.ckpt", 5),
                                                      ("corrupt.ckpt", None)]
    assert rows[2]["metrics"]["val/NDS"] == pytest.approx(0.5) and "error" in rows[3]
    table = (out / "checkpoints.md").read_text().splitlines()
    assert table[0] == "| file | step | val/NDS | val/loss |"  # the run's optimized_metric first; per-class APs left out
    assert table[4] == "| last.ckpt | 5 | 0.5000 | 0.2000 |"
    assert table[5].startswith("| corrupt.ckpt | - | error: ckpt=")


def test_the_best_checkpoint_is_off_until_a_metric_is_named():
    from lightning.pytorch.callbacks import ModelCheckpoint

    from unipad.app.run import _missing_monitor, best_checkpoint

    assert best_checkpoint("ckpts", monitor=None, mode="max") is None
    cb = best_checkpoint("ckpts", monitor="val/NDS", mode="max")
    assert isinstance(cb, ModelCheckpoint) and (cb.monitor, cb.mode, cb.filename, cb.save_top_k) == (
        "val/NDS", "max", "best", 1)
    with pytest.raises(ValueError, match=r"^callbacks.best.mode=null: expected max or min"):
        best_checkpoint("ckpts", monitor="val/NDS")
    lightning_says = ("`ModelCheckpoint(monitor='val/nds')` could not find the monitored key in the returned metrics: "
                      "['val/NDS', 'val/mAP', 'epoch', 'step']. HINT: Did you call `log('val/nds', value)`?")
    assert _missing_monitor(Exception(lightning_says)) == (
        "callbacks.best.monitor=val/nds: not a metric this run validates; expected one of val/NDS, val/mAP")
    assert _missing_monitor(Exception("something else")) is None
