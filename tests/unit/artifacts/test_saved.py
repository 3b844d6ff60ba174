"""A saved model of either kind read once, with its kind, step and config."""
import pytest
import torch
from torch import nn

from unipad.artifacts.checkpoint import atomic_torch_save
from unipad.artifacts.export import export_pretrained
from unipad.artifacts.saved import read_saved


def test_read_saved_reads_each_kind_once(tmp_path, monkeypatch):
    export = export_pretrained(tmp_path / "finetuned.pt", {"head": nn.Linear(2, 1)}, {"task": {}}, {"global_step": 5})
    ckpt = tmp_path / "last.ckpt"
    atomic_torch_save({"state_dict": {"w": torch.ones(1)}, "global_step": 9, "unipad_config": {"task": {"a": 1}}}, ckpt)
    loads = []
    real = torch.load
    monkeypatch.setattr(torch, "load", lambda *a, **k: loads.append(a[0]) or real(*a, **k))
    saved = read_saved(export)
    assert (saved.kind, saved.step, sorted(saved.weights), loads) == ("export", 5, ["head"], [export])
    saved = read_saved(ckpt)
    assert (saved.kind, saved.step, saved.config, list(saved.weights)) == ("checkpoint", 9, {"task": {"a": 1}}, ["w"])
    assert len(loads) == 2
    with pytest.raises(FileNotFoundError, match=r"^ckpt=.*nope\.pt: file not found$"):
        read_saved(tmp_path / "nope.pt")
