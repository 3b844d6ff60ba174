"""Real segmentation fine-tunes on the synthetic test preset: overfit, hand-off, CLI, devkit scoring."""
from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch
from hydra.utils import instantiate

from tests.conftest import ROOT, compose_config
from unipad.app.run import train
from unipad.artifacts.export import read_pretrained
from unipad.data.classes import NUM_LIDARSEG_CLASSES
from unipad.data.collate import collate_frames
from unipad.losses.segmentation import inverse_sqrt_frequency_weights
from unipad.metrics.segmentation import confusion_matrix, mean_iou

pytestmark = pytest.mark.slow

FAST = ["logger=none", "threads=1"]  # one intra-op thread: far faster than two on the shared 2-core box


def test_overfits_one_scene(test_cfg, one_thread):
    """150 steps on one synthetic frame must reach a high mIoU over its classes (eval-mode BN)."""
    torch.manual_seed(0)
    cfg = test_cfg("task=segmentation", "data.cache_dir=null")
    dm = instantiate(cfg.data)
    dm.setup()
    batch = collate_frames([dm.train_set[0]])
    task = instantiate(cfg.task)
    target = task.targets(batch)
    opt = torch.optim.AdamW(task.parameters(), lr=2e-2, weight_decay=0.0)
    for _ in range(150):
        loss, _ = task.losses(task(batch.points, batch.points_batch, 1), target)
        opt.zero_grad()
        loss.backward()
        opt.step()
    task.eval()
    with torch.no_grad():
        pred = task(batch.points, batch.points_batch, 1).argmax(-1)
    cm = confusion_matrix(pred, target, NUM_LIDARSEG_CLASSES, ignore_index=-1)
    present = int((cm.sum(1) > 0).sum())
    miou = mean_iou(cm).item()  # over the classes in the GT or the predictions
    assert present >= 8 and miou > 0.6, (present, miou)


def test_pretrain_then_finetune_hands_off_the_encoder(tmp_path):
    pre = compose_config(["preset=test", *FAST, "callbacks.render_maps=null"], run_dir=tmp_path / "pre")
    train(pre)
    export = tmp_path / "pre" / "pretrained.pt"
    cfg = compose_config(["preset=test", "task=segmentation", *FAST, f"pretrained={export}"], run_dir=tmp_path / "seg")
    task = instantiate(cfg.task)  # the task as the run builds it: weights after loading equal the export
    part = read_pretrained(export)["parts"]["lidar_encoder"]
    state = task.unet.encoder.state_dict()
    assert set(state) == set(part)
    for k, v in part.items():
        assert torch.equal(state[k], v), k
    metrics = train(cfg)
    assert 0.0 <= metrics["val/miou"] <= 1.0 and np.isfinite(metrics["val/loss"])
    out = read_pretrained(tmp_path / "seg" / "finetuned.pt")
    assert set(out["parts"]) == {"lidar_encoder", "seg_decoder", "seg_head"}
    assert any(not torch.equal(out["parts"]["lidar_encoder"][k], part[k]) for k in part)  # it was fine-tuned
    summary = json.loads((tmp_path / "seg" / "summary.json").read_text())
    assert "val/miou" in summary["start"] and "val/miou" in summary["end"]


def test_class_weights_from_the_training_labels(tmp_path):
    cfg = compose_config(["preset=test", "task=segmentation", *FAST, "task.class_weighting=inverse_sqrt_frequency",
                          "data.cache_dir=null"], run_dir=tmp_path / "run")
    train(cfg)
    ckpt = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=False)
    dm = instantiate(cfg.data)
    dm.setup()
    counts = sum(torch.bincount(dm.train_set[i]["point_labels"], minlength=17) for i in range(len(dm.train_set)))
    assert torch.allclose(ckpt["state_dict"]["class_weights"], inverse_sqrt_frequency_weights(counts[1:]))


def test_cli_runs_task_segmentation_preset_test(tmp_path):
    out = subprocess.run(
        [sys.executable, "train.py", "task=segmentation", "preset=test", "threads=1", f"hydra.run.dir={tmp_path}"],
        check=False, cwd=ROOT, capture_output=True, text=True, timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert {"val/miou", "val/acc", "val/iou_car", "val/loss_ce"} <= set(summary["end"])
    assert (tmp_path / "finetuned.pt").is_file() and not (tmp_path / "renders").exists()
    picture = cv2.imread(str(max((tmp_path / "segmentation").glob("seg_epoch000_step*.png"))))
    assert picture is not None and picture.shape[1] > 2 * picture.shape[0]  # prediction | ground truth | errors
    bad = subprocess.run(
        [sys.executable, "train.py", "task=segmentation", "preset=test", "task.class_weighting=foo",
         f"hydra.run.dir={tmp_path / 'bad'}"], check=False, cwd=ROOT, capture_output=True, text=True, timeout=600,
    )
    assert bad.returncode == 2 and bad.stderr.strip().startswith("error: task.class_weighting='foo'")


def test_devkit_scores_a_finetune_on_an_exported_set(tmp_path):
    """Fine-tune on the synthetic world exported as nuScenes; LidarSegEval scores the written predictions."""
    pytest.importorskip("nuscenes")
    # mini_val = scene-0103 + scene-0916: LidarSegEval needs both, hence val_scenes=2
    cfg = compose_config(["preset=test", "task=segmentation", *FAST, "data=synthetic_nuscenes", "data.val_scenes=2",
                          "data.cameras=[]", "trainer.max_steps=4"], run_dir=tmp_path / "run")
    metrics = train(cfg)
    assert "val/miou_devkit" in metrics and "val/fwiou_devkit" in metrics
    # the devkit scores the same keyframe points as the training-time confusion matrix
    assert metrics["val/miou_devkit"] == pytest.approx(metrics["val/miou"], abs=1e-5)
    assert metrics["val/fwiou_devkit"] == pytest.approx(metrics["val/fwiou"], abs=1e-5)
    results = tmp_path / "run" / "lidarseg_results"
    bins = sorted((results / "lidarseg" / "mini_val").glob("*_lidarseg.bin"))
    assert len(bins) == 2 * cfg.data.frames_per_scene and (results / "mini_val" / "submission.json").is_file()
    from unipad.eval.lidarseg import load_nuscenes, run_lidarseg_eval

    dm = instantiate(cfg.data)
    again = run_lidarseg_eval(results, "mini_val", nusc=load_nuscenes(dm.root, dm.version))
    assert again["miou"] == pytest.approx(metrics["val/miou_devkit"], abs=1e-6)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert "val/miou_devkit" in summary["start"] and "val/miou_devkit" in summary["end"]


def test_devkit_eval_is_skipped_when_the_split_is_incomplete(tmp_path, caplog):
    """data=synthetic_nuscenes with one val scene lacks scene-0916 of mini_val: the run goes on without the devkit."""
    pytest.importorskip("nuscenes")
    cfg = compose_config(["preset=test", "task=segmentation", *FAST, "data=synthetic_nuscenes", "data.cameras=[]"],
                         run_dir=tmp_path / "run")
    with caplog.at_level("WARNING", logger="unipad"):
        metrics = train(cfg)
    assert "val/miou" in metrics and "val/miou_devkit" not in metrics
    assert "devkit lidarseg eval skipped" in caplog.text and "scene-0916" in caplog.text


def test_a_failed_devkit_eval_removes_its_predictions(tmp_path, monkeypatch, capsys):
    """The devkit failing on the written predictions: one error line, exit 2, no prediction files left."""
    pytest.importorskip("nuscenes")
    import unipad.eval.segmentation_evaluator as seg
    from unipad.app.run import EXIT_BAD_INPUT, guarded_train

    def fail(*args, **kwargs):
        raise AssertionError("Error: predictions do not match the points")

    monkeypatch.setattr(seg, "run_lidarseg_eval", fail)
    cfg = compose_config(["preset=test", "task=segmentation", *FAST, "data=synthetic_nuscenes", "data.val_scenes=2",
                          "data.cameras=[]", "trainer.max_steps=2"], run_dir=tmp_path / "run")
    with pytest.raises(SystemExit) as e:
        guarded_train(cfg)
    assert e.value.code == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the devkit's LidarSegEval failed (AssertionError: Error: predictions do not match" in err[0]
    assert not list((tmp_path / "run" / "lidarseg_results").rglob("*_lidarseg.bin"))
