import pytest
import torch
from torch import nn

from unipad.artifacts.export import export_pretrained
from unipad.tasks.handoff import load_handoff, resolve_parts

AVAILABLE = ["lidar_encoder", "camera_encoder", "fpn", "view_transform", "projection"]


def test_resolve_parts():
    assert resolve_parts(None, AVAILABLE) == ["lidar_encoder", "camera_encoder", "fpn", "view_transform"]
    assert resolve_parts(["encoder", "fpn"], AVAILABLE) == ["lidar_encoder", "camera_encoder", "fpn"]
    assert resolve_parts("projection", AVAILABLE) == ["projection"]
    with pytest.raises(ValueError, match="unknown part 'neck'"):
        resolve_parts(["neck"], AVAILABLE)
    with pytest.raises(ValueError, match="'encoder' matches no encoder"):
        resolve_parts(["encoder"], ["fpn"])


def test_load_handoff_copies_weights_and_reports(tmp_path):
    src = {"lidar_encoder": nn.Linear(3, 4), "projection": nn.Linear(4, 4)}
    path = export_pretrained(tmp_path / "p.pt", src, config={})
    dst = {"lidar_encoder": nn.Linear(3, 4), "projection": nn.Linear(4, 4)}
    report = load_handoff(str(path), dst)
    assert report.loaded == ["lidar_encoder"]
    assert torch.equal(dst["lidar_encoder"].weight, src["lidar_encoder"].weight)
    assert not torch.equal(dst["projection"].weight, src["projection"].weight)  # fine-tune keeps its own
    assert load_handoff(None, dst) is None
    wrong = {"lidar_encoder": nn.Sequential(nn.Linear(3, 4))}
    with pytest.raises(ValueError, match="missing"):
        load_handoff(str(path), wrong)
    assert load_handoff(str(path), wrong, strict=False).missing["lidar_encoder"] == ["0.bias", "0.weight"]
