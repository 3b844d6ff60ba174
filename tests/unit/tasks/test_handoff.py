import pytest
import torch
from torch import nn

from unipad.artifacts.export import export_pretrained
from unipad.tasks.handoff import load_handoff, resolve_parts

AVAILABLE = ["lidar_encoder", "camera_encoder", "fpn", "view_transform", "projection", "head"]


def test_resolve_parts():
    assert resolve_parts(None, AVAILABLE) == ["lidar_encoder", "camera_encoder", "fpn", "view_transform"]
    assert resolve_parts(["encoder", "fpn"], AVAILABLE) == ["lidar_encoder", "camera_encoder", "fpn"]
    assert resolve_parts("projection", AVAILABLE) == ["projection"]
    assert resolve_parts("all", AVAILABLE) == AVAILABLE and resolve_parts(["all"], AVAILABLE) == AVAILABLE
    assert resolve_parts(["head", "fpn"], AVAILABLE) == ["head", "fpn"]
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


def test_a_fusion_detector_starts_from_the_merged_fine_tuned_detectors(tmp_path):
    """The official fusion start: the camera and LiDAR detectors' exports merged (camera first, LiDAR wins shared
    parts: its projection and head), loaded whole with ``pretrained_parts=all`` (a plain hand-off leaves the
    projection and the head fresh: test_resolve_parts). The widths match as at preset=paper (both volumes 8
    channels here)."""
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from tests.conftest import compose_config
    from unipad.artifacts.merge_exports import merge
    from unipad.artifacts.export import write_export

    def task(modality, *extra, **kw):
        small = [] if modality == "lidar" else ["encoder=convnext_pico"]  # `encoder`: the image backbone there
        cfg = compose_config(["preset=test", "task=detection", f"modality={modality}", *small, *extra], run_dir=tmp_path)
        return instantiate(cfg.task, **kw)

    torch.manual_seed(0)
    cam, lidar = task("camera"), task("lidar", "dense3d.out_channels=8")
    for name, t in (("cam", cam), ("lidar", lidar)):
        parts = {k: m.state_dict() for k, m in t.export_modules().items()}
        write_export(tmp_path / f"{name}.pt", parts, {})
    merged = merge([tmp_path / "cam.pt", tmp_path / "lidar.pt"], prefer="last")
    assert merged["sources"]["head"].endswith("lidar.pt") and merged["sources"]["fpn"].endswith("cam.pt")
    write_export(tmp_path / "merged.pt", merged["parts"], {})
    paper = compose_config(["experiment=paper_detection_fusion", "pretrained=merged.pt"], run_dir=tmp_path)
    mult = OmegaConf.to_container(paper.task.lr_mult, resolve=True)  # the task refuses a prefix naming no weight
    fused = task("fusion", pretrained=str(tmp_path / "merged.pt"), pretrained_parts="all", lr_mult=mult)
    assert fused.lr_mult == mult and set(mult.values()) == {0.1}
    source = {"camera_encoder": cam, "fpn": cam, "view_transform": cam, "lidar_encoder": lidar,
              "lidar_dense_encoder": lidar, "projection": lidar, "head": lidar}
    got = fused.export_modules()
    assert set(got) == set(source)
    for part, origin in source.items():
        want = origin.export_modules()[part].state_dict()
        assert all(torch.equal(v, want[k]) for k, v in got[part].state_dict().items()), part
    assert sorted(fused.loaded_parts) == sorted(source)
