import pytest
import torch
from torch import nn

from unipad.artifacts.checkpoint import export_pretrained, load_pretrained
from unipad.artifacts.merge_exports import main, merge


def test_merge_unites_parts_and_refuses_clashes(tmp_path):
    cam = export_pretrained(tmp_path / "cam.pt", {"camera_encoder": nn.Linear(2, 3), "projection": nn.Linear(3, 3)}, {"m": "c"})
    lid = export_pretrained(tmp_path / "lid.pt", {"lidar_encoder": nn.Linear(4, 3), "projection": nn.Linear(3, 3)}, {"m": "l"})
    with pytest.raises(ValueError, match="part 'projection' is in both"):
        merge([cam, lid])
    out = tmp_path / "fused.pt"
    assert main([str(cam), str(lid), "--out", str(out), "--prefer", "first"]) == 0
    fresh = {"camera_encoder": nn.Linear(2, 3), "lidar_encoder": nn.Linear(4, 3), "projection": nn.Linear(3, 3)}
    report = load_pretrained(out, fresh)
    assert sorted(report.loaded) == ["camera_encoder", "lidar_encoder", "projection"]
    src = torch.load(cam, weights_only=False)["parts"]["projection"]
    assert torch.equal(fresh["projection"].weight, src["weight"])
    assert main([str(cam), str(tmp_path / "missing.pt"), "--out", str(tmp_path / "x.pt")]) == 2
    assert not (tmp_path / "x.pt").exists()
