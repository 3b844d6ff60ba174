"""The tasks' evaluators: the data protocol, the quick detection metric, segmentation's devkit writer, render scores."""
from __future__ import annotations

import logging
from types import SimpleNamespace

import pytest
import torch

from unipad.data.classes import LIDARSEG_CLASSES
from unipad.eval.detection_evaluator import DetectionEvaluator, quick_metric_sums
from unipad.eval.evaluator import DevkitData, devkit_data
from unipad.eval.render_evaluator import RenderEvaluator
from unipad.eval.segmentation_evaluator import SegmentationEvaluator
from unipad.heads.base import Detections
from unipad.types import SensorBatch


def _task(datamodule=None, branches=("lidar",)):
    """What an evaluator reads of its task: trainer (data module), branches, grid, device, reduce_sums."""
    trainer = SimpleNamespace(datamodule=datamodule, sanity_checking=False, world_size=1)
    return SimpleNamespace(_trainer=trainer, trainer=trainer, branches={b: None for b in branches}, device="cpu",
                           grid=SimpleNamespace(pc_range=(-10, -10, -5, 10, 10, 3)),
                           reduce_sums=lambda s: {k: torch.as_tensor(v, dtype=torch.float64) for k, v in s.items()})


def _nuscenes_like(root, version, val_split=None):
    """A data module that answers the protocol as NuScenesDataModule does."""
    return SimpleNamespace(devkit_data=lambda: DevkitData(root, version, val_split))


def test_the_data_protocol_is_the_data_modules_devkit_data():
    from unipad.data.nuscenes.datamodule import NuScenesDataModule
    from unipad.data.synthetic.datamodule import SyntheticDataModule

    nus = _nuscenes_like("/data/nus", "v1.0-mini", "mini_val")
    assert devkit_data(nus) == DevkitData("/data/nus", "v1.0-mini", "mini_val")
    plain = SyntheticDataModule.__new__(SyntheticDataModule)  # the base's answer: no nuScenes tables
    assert devkit_data(plain) is None
    table = NuScenesDataModule.__new__(NuScenesDataModule)
    table.root, table.version, table.val_split = "/r", "v1.0-mini", ["scene-0001"]
    assert devkit_data(table) == DevkitData("/r", "v1.0-mini", ["scene-0001"])
    assert devkit_data(SimpleNamespace(root="/r", version="v1.0-mini")) is None  # attributes alone are not the protocol
    assert devkit_data(None) is None


def test_detection_devkit_is_off_on_plain_data_and_on_a_scene_list(caplog):
    assert DetectionEvaluator().devkit(_task(SimpleNamespace())) is None
    ev = DetectionEvaluator()
    with caplog.at_level(logging.WARNING, logger="unipad"):
        assert ev.devkit(_task(_nuscenes_like("/r", "v1.0-mini", ["scene-0001"]))) is None
    assert "list of scenes" in caplog.text
    with pytest.raises(ValueError, match="task.evaluator.attribute_rule='fast'"):
        DetectionEvaluator(attribute_rule="fast")


def test_detection_class_range_grid_clips_to_the_tasks_grid():
    task = _task(_nuscenes_like("/r", "v1.0-mini", "mini_val"))  # grid x / y: +-10 m
    assert DetectionEvaluator().devkit(task).max_range is None  # official: the config's own ranges
    assert DetectionEvaluator(class_range="grid").devkit(task).max_range == 10.0
    with pytest.raises(ValueError, match="task.evaluator.class_range='near'"):
        DetectionEvaluator(class_range="near")


def test_quick_metric_known_answer():
    """GT 0 (car at the origin) is hit by the car 1 m away; GT 1 (outside the grid) is not counted; the
    pedestrian prediction at GT 2's centre has another class; the score-0.1 car is below the threshold."""
    gt = torch.tensor([[0.0, 0, 0], [50.0, 0, 0], [5.0, 5, 0]])
    gl = torch.tensor([0, 0, 0])
    det = Detections(boxes=torch.tensor([[1.0, 0, 0], [5.0, 5, 0], [5.0, 5.5, 0]]),
                     scores=torch.tensor([0.9, 0.8, 0.1]), labels=torch.tensor([0, 5, 0]))
    got = quick_metric_sums([det], [gt], [gl], (-10, -10, -5, 10, 10, 3), score=0.3, distance=2.0)
    assert got == {"gt_boxes": 2, "gt_hit": 1, "pred_boxes": 2, "pred_confirmed": 1, "frames": 1, "detections": 3}
    ev = DetectionEvaluator(quick_metric_score=0.3)
    task = _task(SimpleNamespace())
    ev.reset(task)
    ev.update(task, SensorBatch(torch.zeros(0, 4), torch.zeros(0, dtype=torch.long), meta=[{}]), [det], [gt], [gl])
    m = ev.compute(task)
    assert {k: float(v) for k, v in m.items()} == {"val/center_hit_rate": 0.5, "val/center_precision": 0.5,
                                                   "val/detections_per_frame": 3.0}


def test_segmentation_confusion_metrics_and_no_devkit_on_plain_data():
    task = _task(SimpleNamespace())
    ev = SegmentationEvaluator()
    ev.reset(task)
    assert ev._devkit is None
    ev.update(task, SensorBatch(torch.zeros(4, 4), torch.zeros(4, dtype=torch.long)), torch.tensor([0, 0, 1, 1]), torch.tensor([0, 1, 1, -1]))
    m = ev.compute(task)
    first, second = LIDARSEG_CLASSES[1:3]  # class index k = lidarseg label k + 1
    assert float(m["val/acc"]) == pytest.approx(2 / 3) and float(m["val/miou"]) == pytest.approx(1 / 2)
    assert float(m[f"val/iou_{first}"]) == pytest.approx(1 / 2) and float(m[f"val/iou_{second}"]) == pytest.approx(1 / 2)
    assert "val/miou_devkit" not in m
    with pytest.raises(ValueError, match="num_classes=17"):
        SegmentationEvaluator(num_classes=17)


def test_devkit_predictions_are_the_keyframe_points_and_their_count_is_checked(tmp_path):
    """Sweep points (time lag > 0) carry no lidarseg label: only keyframe points are written, and a frame whose
    keyframe count differs from its label file (e.g. a point-range filter dropped some) stops with one line."""
    ev = SegmentationEvaluator()
    (tmp_path / "lidarseg").mkdir()
    (tmp_path / "lidarseg" / "a.bin").write_bytes(b"\0" * 3)  # 3 labels, one byte each
    written = {}
    ev._nusc = SimpleNamespace(dataroot=str(tmp_path), get=lambda table, tok: {"filename": "lidarseg/a.bin"})
    ev._devkit = {"writer": SimpleNamespace(write=lambda tok, lab: written.__setitem__(tok, lab.tolist()))}
    pts = torch.zeros(5, 6)
    pts[[1, 3], 4] = 0.05  # rows 1 and 3 are sweep points
    batch = SensorBatch(points=pts, points_batch=torch.zeros(5, dtype=torch.long),
                        meta=[{"lidar_token": "tok", "sample_token": "s0"}])
    ev.write_predictions(batch, torch.tensor([7, 8, 9, 10, 11]))
    assert written == {"tok": [7, 9, 11]}
    pts[4, 4] = 0.05  # now only 2 keyframe points for 3 labels
    with pytest.raises(ValueError, match="sample s0: 2 keyframe points in the batch, but its lidarseg file has 3"):
        ev.write_predictions(batch, torch.tensor([7, 8, 9, 10, 11]))


def test_render_scores_pool_rays_over_batches_and_regions():
    """Two batches of one ray each: the depth L1 is pooled over rays (not averaged per batch); the masked
    ray's error is in the _masked metric only; PSNR from the pooled colour error."""
    task = _task()
    ev = RenderEvaluator()
    ev.reset(task)

    def step(pred, gt, masked, rgb_err):
        rays = SimpleNamespace(depth=torch.tensor([[gt, gt]]), has_depth=torch.tensor([[True, False]]),
                               valid=torch.tensor([[True, True]]), rgb=torch.full((1, 2, 3), 0.5))
        render = SimpleNamespace(depth=torch.tensor([[pred, 0.0]]), rgb=torch.full((1, 2, 3), 0.5 + rgb_err))
        ev.update(task, rays, render, torch.tensor([[masked, False]]))

    step(3.0, 2.0, True, 0.1)
    step(2.0, 4.0, False, 0.1)
    m = {k: float(v) for k, v in ev.compute(task).items()}
    assert m["val/depth_l1"] == pytest.approx(1.5) and m["val/depth_abs_rel"] == pytest.approx((0.5 + 0.5) / 2)
    assert m["val/depth_l1_masked"] == pytest.approx(1.0) and m["val/depth_l1_visible"] == pytest.approx(2.0)
    assert m["val/rgb_psnr"] == pytest.approx(20.0, abs=1e-4)  # MSE 0.01
