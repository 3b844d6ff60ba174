"""Loading export parts into modules: selected parts, missing / unexpected / optional keys, the report."""
import pytest
import torch
from torch import nn

from unipad.artifacts.export import export_pretrained, read_pretrained
from unipad.artifacts.handoff import load_pretrained


def _net(seed=0):
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(3, 4), nn.BatchNorm1d(4), nn.Linear(4, 2))


def test_export_and_load_roundtrip(tmp_path):
    src = {"lidar_encoder": _net(0), "projection": nn.Conv3d(2, 2, 3)}
    path = export_pretrained(tmp_path / "pretrained.pt", src, {"grid": {"voxel_size": [1, 1, 1]}}, {"val/loss": 1.0})
    dst = {"lidar_encoder": _net(1), "projection": nn.Conv3d(2, 2, 3)}
    report = load_pretrained(path, dst, parts=["lidar_encoder"])
    assert report.loaded == ["lidar_encoder"] and report.missing["lidar_encoder"] == []
    for k, v in src["lidar_encoder"].state_dict().items():
        assert torch.equal(v, dst["lidar_encoder"].state_dict()[k])
    assert not torch.equal(src["projection"].weight, dst["projection"].weight)  # not selected
    assert read_pretrained(path)["config"]["grid"]["voxel_size"] == [1, 1, 1]


def test_missing_keys_fail_unless_not_strict(tmp_path):
    path = export_pretrained(tmp_path / "p.pt", {"lidar_encoder": nn.Linear(3, 4)}, None)
    bigger = {"lidar_encoder": nn.Sequential(nn.Linear(3, 4))}  # keys "0.weight" vs "weight"
    with pytest.raises(ValueError, match="missing"):
        load_pretrained(path, bigger)
    report = load_pretrained(path, bigger, strict=False)
    assert report.missing["lidar_encoder"] == ["0.bias", "0.weight"]
    assert report.unexpected["lidar_encoder"] == ["bias", "weight"]
    assert "missing" in report.summary()


def test_keys_a_module_names_optional_are_new_at_fine_tuning_not_missing(tmp_path):
    path = export_pretrained(tmp_path / "p.pt", {"view_transform": nn.Sequential(nn.Linear(3, 4))}, None)

    class WithConvs(nn.Module):  # like a view transform whose volume convs exist only at fine-tuning
        handoff_optional_prefixes = ("convs.",)

        def __init__(self):
            super().__init__()
            self.add_module("0", nn.Linear(3, 4))
            self.convs = nn.Linear(4, 4)

    report = load_pretrained(path, {"view_transform": WithConvs()})  # strict: passes
    assert report.fresh["view_transform"] == ["convs.bias", "convs.weight"] and report.missing["view_transform"] == []
    assert "new at fine-tuning" in report.summary()
    WithConvs.handoff_optional_prefixes = ()
    with pytest.raises(ValueError, match="2 missing"):
        load_pretrained(path, {"view_transform": WithConvs()})
