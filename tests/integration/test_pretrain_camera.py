"""Real camera and fusion pre-training runs on the synthetic test preset."""
from __future__ import annotations

import json

import cv2
import pytest
import torch
from hydra.utils import instantiate

from unipad.plotting.render_panels import HATCH
from unipad.artifacts.export import read_pretrained
from unipad.artifacts.handoff import load_pretrained
from tests.conftest import compose_config
from unipad.artifacts.merge_exports import main as merge_main
from unipad.app.run import train

pytestmark = pytest.mark.slow
QUICK = ["logger=none", "callbacks.render_maps=null", "validate_before_fit=false", "data.frames_per_scene=1"]


def _fresh_parts(cfg, modality: str) -> dict:
    parts = {"projection": instantiate(cfg.neck)}
    if modality in ("camera", "fusion"):
        parts.update(camera_encoder=instantiate(cfg.encoder), fpn=instantiate(cfg.fpn),
                     view_transform=instantiate(cfg.view_transform))
    if modality == "lidar":
        parts.update(lidar_encoder=instantiate(cfg.encoder), lidar_dense_encoder=instantiate(cfg.dense3d))
    if modality == "fusion":
        parts.update(lidar_encoder=instantiate(cfg.lidar_encoder), lidar_dense_encoder=instantiate(cfg.lidar_dense))
    return parts


def test_camera_pretraining_end_to_end(test_cfg, tmp_path):
    cfg = test_cfg("modality=camera", "encoder=convnext_pico")
    metrics = train(cfg)
    run = tmp_path / "run"
    for key in ("val/loss_depth", "val/loss_rgb", "val/depth_l1", "val/depth_l1_masked", "val/depth_l1_visible",
                "val/depth_abs_rel", "val/rgb_psnr"):
        assert key in metrics and torch.isfinite(torch.tensor(metrics[key])), key
    assert 0.0 < metrics["val/rgb_psnr"] < 60.0  # dB of [0, 1] colours
    history = json.loads((run / "metrics.json").read_text())["history"]  # one row per validation
    assert history and all("val/rgb_psnr" in row for row in history)
    assert list((run / "renders").glob("rgb_epoch*.png")) and list((run / "renders").glob("depth_epoch*.png"))
    rgb = cv2.imread(str(max((run / "renders").glob("rgb_epoch*.png"))))[..., ::-1]
    assert rgb.shape[1] >= 3 * 352 and (rgb == HATCH[0]).all(-1).sum() > 1000  # masked patch hatched
    payload = read_pretrained(run / "pretrained.pt")
    assert set(payload["parts"]) == {"camera_encoder", "fpn", "view_transform", "projection", "renderer"}
    fresh = _fresh_parts(cfg, "camera")
    report = load_pretrained(run / "pretrained.pt", fresh, parts=["camera_encoder", "fpn"])  # parts are selectable
    assert report.loaded == ["camera_encoder", "fpn"] and not any(report.missing.values())
    summary = json.loads((run / "summary.json").read_text())
    assert summary["start"]["val/loss_rgb"] > 0
    # the camera detection fine-tune adds 3 volume convs to the view transform: the strict hand-off of
    # every exported part still loads, the convs are reported as new at fine-tuning
    det = instantiate(compose_config(["preset=test", "task=detection", "modality=camera", "encoder=convnext_pico",
                                      f"pretrained={run / 'pretrained.pt'}"], tmp_path / "det").task)
    assert set(det.loaded_parts) == {"camera_encoder", "fpn", "view_transform"}
    assert det.handoff_report.fresh["view_transform"] and all(
        k.startswith("convs.") for k in det.handoff_report.fresh["view_transform"])


@pytest.mark.parametrize("view_transform", ["uvtr", "bevdet", "bevdepth", "bevformer", "lss_aspp fpn=stage4"])
def test_every_view_transform_trains_a_step(view_transform, test_cfg):
    cfg = test_cfg("modality=camera", "encoder=convnext_pico", *f"view_transform={view_transform}".split(), *QUICK)
    metrics = train(cfg)
    assert torch.isfinite(torch.tensor(metrics["val/loss_depth"]))


def test_fusion_joint_and_separate_then_merged(test_cfg, tmp_path):
    cfg = test_cfg("modality=fusion", "encoder=convnext_pico", *QUICK)
    train(cfg)
    joint = read_pretrained(tmp_path / "run" / "pretrained.pt")
    assert set(joint["parts"]) == {"camera_encoder", "fpn", "view_transform", "lidar_encoder",
                                   "lidar_dense_encoder", "projection", "renderer"}
    fresh = _fresh_parts(cfg, "fusion")
    assert not any(load_pretrained(tmp_path / "run" / "pretrained.pt", fresh).missing.values())

    # the official route: camera and LiDAR pre-trained separately, then merged for the fused model
    cam_cfg = compose_config(["preset=test", "modality=camera", "encoder=convnext_pico", *QUICK], tmp_path / "cam")
    lid_cfg = compose_config(["preset=test", "modality=lidar", "dense3d.out_channels=8", *QUICK], tmp_path / "lid")
    train(cam_cfg)
    train(lid_cfg)
    merged = tmp_path / "merged.pt"
    assert merge_main([str(tmp_path / "cam" / "pretrained.pt"), str(tmp_path / "lid" / "pretrained.pt"),
                       "--out", str(merged), "--prefer", "first"]) == 0
    fresh = _fresh_parts(cfg, "fusion")
    report = load_pretrained(merged, fresh)  # strict: every part of the fused model is there with matching shapes
    assert sorted(report.loaded) == sorted(fresh)
    for part in ("lidar_encoder", "lidar_dense_encoder"):  # the LiDAR side comes from the LiDAR run
        lid = read_pretrained(tmp_path / "lid" / "pretrained.pt")["parts"][part]
        assert all(torch.equal(v, fresh[part].state_dict()[k]) for k, v in lid.items()), part


def test_fusion_concat_and_depth_supervision_train(test_cfg):
    cfg = test_cfg("modality=fusion", "encoder=convnext_pico", "fuser=concat", "view_transform=bevdepth",
                   "task.loss_weights.depth_net=1.0", *QUICK)
    metrics = train(cfg)
    assert torch.isfinite(torch.tensor(metrics["val/loss_depth_net"])) and metrics["val/loss_depth_net"] > 0


@pytest.mark.parametrize("experiment,metric", [("pretrain2d_spark", "val/loss"), ("pretrain2d_semantic", "val/miou")])
def test_2d_stage_exports_a_backbone_that_init_stage_loads(experiment, metric, test_cfg, tmp_path):
    """The camera pipeline's first link: a 2D stage's export initialises the camera pre-training's backbone."""
    stage = test_cfg(f"experiment={experiment}", "encoder=convnext_pico", "logger=none")
    metrics = train(stage)
    assert metric in metrics and torch.isfinite(torch.tensor(metrics[metric]))
    export = tmp_path / "run" / "pretrained.pt"
    payload = read_pretrained(export)
    assert set(payload["parts"]) == {"camera_encoder", "pretext"}
    assert payload["config"]["data"]["seed"] == 1000  # the image pool's own world
    cam = compose_config(["preset=test", "modality=camera", "encoder=convnext_pico", "encoder.init=stage",
                          f"encoder.weights={export}", *QUICK], tmp_path / "cam")
    assert cam.task.lr_mult["branches.camera.backbone"] == 0.1  # trained weights: the official 0.1 x
    backbone = instantiate(cam.encoder)
    assert backbone.init == "stage"
    for k, v in backbone.state_dict().items():  # every tensor from the stage (the output norms of returned levels)
        assert torch.equal(v, payload["parts"]["camera_encoder"][k]), k
    if experiment == "pretrain2d_spark":  # the chain's next link, then eval.py once the stage file is gone
        from unipad.app.evaluate import load_saved

        train(cam)
        export.unlink()
        loaded = load_saved(tmp_path / "cam" / "pretrained.pt", out=tmp_path / "eval")
        assert loaded.cfg.encoder.init == "random"  # every weight from the export, not the moved init file
        trained = read_pretrained(tmp_path / "cam" / "pretrained.pt")["parts"]["camera_encoder"]
        for k, v in loaded.task.branches["camera"].backbone.state_dict().items():
            assert torch.equal(v, trained[k]), k
