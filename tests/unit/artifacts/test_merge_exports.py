"""Merging exports: parts united by name, clashes refused, the output never an input, NaN/Inf inputs refused."""
import pytest
import torch
from torch import nn

from unipad.artifacts.export import export_pretrained
from unipad.artifacts.handoff import load_pretrained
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


def test_merge_exports_refuses_out_equal_to_an_input_and_non_finite_inputs(tmp_path, capsys):
    from unipad.artifacts.merge_exports import main

    cam = export_pretrained(tmp_path / "cam.pt", {"camera_encoder": nn.Linear(2, 3)}, None)
    lid = export_pretrained(tmp_path / "lid.pt", {"lidar_encoder": nn.Linear(4, 3)}, None)
    before = lid.read_bytes()
    assert main([str(cam), str(lid), "--out", str(lid)]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        (f"error: --out={lid}: the same file as the input {lid}; expected another path (writing it would replace the "
         "input)")]
    assert lid.read_bytes() == before
    payload = torch.load(cam, weights_only=False)
    payload["parts"]["camera_encoder"]["weight"][0, 0] = float("nan")
    torch.save(payload, cam)
    assert main([str(cam), str(lid), "--out", str(tmp_path / "fused.pt")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [(f"error: pretrained={cam}: part 'camera_encoder': non-finite weights (NaN/Inf) in ['weight']; "
                    "refusing to load them")]
    assert not (tmp_path / "fused.pt").exists()
