"""Real detection fine-tuning runs: CLI on the test preset, camera / fusion steps, devkit-scored runs."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch

from tests.conftest import ROOT, compose_config
from unipad.app.run import train

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("one_thread")]
QUICK = ["logger=none", "validate_before_fit=false"]


def test_cli_lidar_test_preset_runs(tmp_path):
    run = tmp_path / "cli"
    out = subprocess.run([sys.executable, "train.py", "task=detection", "modality=lidar", "preset=test",
                          f"hydra.run.dir={run}", "threads=1"], cwd=ROOT, capture_output=True, text=True, timeout=600, check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    metrics = json.loads((run / "metrics.json").read_text())["last"]
    for key in ("val/loss", "val/loss_heatmap", "val/loss_bbox", "val/center_hit_rate", "val/center_precision"):
        assert key in metrics, key
    assert "val/NDS" not in metrics and "val/mAP" not in metrics  # synthetic data: no devkit, no NDS
    assert list((run / "detection").glob("bev_epoch*.png"))
    assert (run / "finetuned.pt").is_file() and (run / "checkpoints" / "last.ckpt").is_file()


def test_cli_uvtr_head_runs_and_exports_the_head(tmp_path):
    run = tmp_path / "uvtr"
    out = subprocess.run([sys.executable, "train.py", "task=detection", "modality=lidar", "preset=test", "head=uvtr",
                          f"hydra.run.dir={run}", "threads=1", "logger=none"], cwd=ROOT, capture_output=True, text=True,
                         timeout=600, check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    metrics = json.loads((run / "metrics.json").read_text())["last"]
    for key in ("val/loss", "val/loss_cls", "val/loss_bbox", "val/loss_iou", "val/center_hit_rate"):
        assert key in metrics, key
    assert "val/loss_heatmap" not in metrics and "val/loss_dn_cls" not in metrics  # no denoising in validation
    from unipad.artifacts.export import read_pretrained

    parts = read_pretrained(run / "finetuned.pt")["parts"]
    assert "head" in parts and any(k.startswith("layers.1.cross_attn.") for k in parts["head"])
    assert "reference_points.weight" in parts["head"]


@pytest.mark.parametrize("modality", ["camera", "fusion"])
def test_camera_and_fusion_run_two_steps(modality, tmp_path):
    cfg = compose_config(["task=detection", f"modality={modality}", "preset=test", "encoder=convnext_pico", *QUICK],
                         run_dir=tmp_path / modality)
    assert cfg.branches.camera.mask is None and cfg.callbacks.render_maps is None
    assert cfg.task.lr_mult == {"branches.camera.backbone": 1.0}  # random weights: full rate (0.1 x on trained ones)
    assert cfg.branches.camera.grid_mask._target_.endswith("GridMask")  # the official fine-tune augmentation
    metrics = train(cfg)
    assert torch.isfinite(torch.tensor(metrics["val/loss"])) and metrics["val/loss_heatmap"] > 0


def test_devkit_scored_finetune_from_a_pretraining_export(tmp_path):
    """Pre-train (test preset), then fine-tune on the synthetic world exported as nuScenes: devkit metrics."""
    pre = compose_config(["preset=test", *QUICK, "callbacks.render_maps=null", "data.frames_per_scene=1"],
                         run_dir=tmp_path / "pre")
    train(pre)
    export = tmp_path / "pre" / "pretrained.pt"
    run = tmp_path / "det"
    cfg = compose_config(["task=detection", "modality=lidar", "preset=test", "data=synthetic_nuscenes",
                          f"pretrained={export}", "pretrained_parts=[encoder]", "logger=none",
                          "data.world.lidar_azimuth_steps=256"], run_dir=run)
    metrics = train(cfg)
    for key in ("val/NDS", "val/mAP", "val/AP_car", "val/AP_barrier"):
        assert key in metrics and 0.0 <= metrics[key] <= 1.0 + 1e-6, key
    for key in ("val/mATE", "val/mASE", "val/mAOE", "val/mAVE", "val/mAAE"):  # errors (metres, radians, ...)
        assert key in metrics and metrics[key] >= 0.0, key
    summary = json.loads((run / "summary.json").read_text())
    assert "val/NDS" in summary["end"]
    results = sorted((run / "detection").glob("results_*.json"))
    data = json.loads(results[-1].read_text())
    from nuscenes import NuScenes

    root = next(run.rglob("export_info.json")).parent  # the export data=synthetic_nuscenes wrote
    nusc = NuScenes("v1.0-mini", str(root), verbose=False)
    val = {s["token"] for s in nusc.sample if nusc.get("scene", s["scene_token"])["name"] in ("scene-0103", "scene-0916")}
    assert set(data["results"]) == val  # exactly the split's samples
    assert (results[-1].parent / results[-1].name.replace("results_", "eval_").removesuffix(".json")
            / "metrics_summary.json").is_file()
    assert list((run / "detection").glob("bev_epoch*.png"))


def test_overfit_one_scene_reaches_devkit_map(tmp_path):
    """Train on one exported synthetic scene and score it with the devkit: mAP well above chance."""
    steps = 120
    epochs = steps // 3
    cfg = compose_config([
        "task=detection", "modality=lidar", "preset=test", "data=synthetic_nuscenes", "logger=none",
        "validate_before_fit=false", "callbacks.checkpoint=null", "trainer.enable_progress_bar=false",
        # one scene of 3 frames, trained on and evaluated (mini_val)
        "data.train_scenes=0", "data.val_scenes=1", "data.frames_per_scene=3", "data.train_split=mini_val",
        "data.world.lidar_azimuth_steps=512", "+data.world.box_range=23.0", "+data.world.n_objects=40",
        # +-24 m grid of 1 m BEV cells (every box is inside it); a small encoder and head
        "grid.pc_range=[-24,-24,-3,24,24,3]", "grid.voxel_size=[1.0,1.0,1.5]",
        "encoder.input_stride=[1,1,1]", "encoder.channels=[16]", "encoder.neck_scales=1", "encoder.out_channels=16",
        "head.bev_neck.out_channels=32", "head.shared_channels=16", "head.head_channels=8",
        "scheduler.max_lr=5e-3", f"trainer.max_steps={steps}", f"trainer.max_epochs={epochs}",
        f"trainer.check_val_every_n_epoch={epochs}",
    ], run_dir=tmp_path / "overfit")
    metrics = train(cfg)
    print({k: round(v, 4) for k, v in metrics.items() if k.startswith("val/")})  # shown with pytest -s
    assert metrics["val/mAP"] > 0.6, {k: round(v, 3) for k, v in metrics.items() if k.startswith("val/")}
    assert metrics["val/NDS"] > 0.5


def test_uvtr_head_overfits_one_scene_to_devkit_nds(tmp_path):
    """The query head trained on one exported synthetic scene and scored on it by the devkit: mAP >= 0.8, NDS >= 0.7.

    500 steps (2026-12-25, one thread: NDS 0.774, mAP 0.867, mATE 0.15, mAVE 1.32 against 1.73 untrained). Velocity
    is the slowest part of the box to learn for the query head (one sweep: it is memorised per object): the same
    run needs about 1000 steps for NDS >= 0.8 (this test's schedule until then, 100 s of the suite)."""
    steps = 500
    epochs = steps // 3
    cfg = compose_config([
        "task=detection", "modality=lidar", "preset=test", "data=synthetic_nuscenes", "logger=none", "head=uvtr",
        "validate_before_fit=false", "callbacks.checkpoint=null", "trainer.enable_progress_bar=false",
        "data.train_scenes=0", "data.val_scenes=1", "data.frames_per_scene=3", "data.train_split=mini_val",
        "data.world.lidar_azimuth_steps=512", "+data.world.box_range=23.0", "+data.world.n_objects=40",
        "grid.pc_range=[-24,-24,-3,24,24,3]", "grid.voxel_size=[1.0,1.0,1.5]",
        "encoder.input_stride=[1,1,1]", "encoder.channels=[16]", "encoder.neck_scales=1", "encoder.out_channels=16",
        # 100 queries for 40 objects, 3 decoder layers of 64 (the official structure, CPU widths)
        "head.num_queries=100", "head.num_layers=3", "head.embed_dims=64", "head.num_heads=4", "head.ffn_channels=128",
        "scheduler.max_lr=2e-3", f"trainer.max_steps={steps}", f"trainer.max_epochs={epochs}",
        f"trainer.check_val_every_n_epoch={epochs}",
    ], run_dir=tmp_path / "overfit")
    metrics = train(cfg)
    print({k: round(v, 4) for k, v in metrics.items() if k.startswith("val/")})  # shown with pytest -s
    assert metrics["val/NDS"] >= 0.7, {k: round(v, 3) for k, v in metrics.items() if k.startswith("val/")}
    assert metrics["val/mAP"] >= 0.8
