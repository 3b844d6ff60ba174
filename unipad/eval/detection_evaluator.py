"""Validation scoring of 3D detection: a quick non-official metric on any data, the devkit on nuScenes-format data.

Quick metric (every data set): a ground-truth box inside the grid's x/y range is *hit* when a prediction of
its class with score >= ``quick_metric_score`` has its centre within ``quick_metric_distance`` m; a prediction
is *confirmed* when it hits a box. Logged: ``val/center_hit_rate`` (hit / boxes), ``val/center_precision``
(confirmed / predictions), ``val/detections_per_frame`` (all decoded boxes, any score).

Devkit (nuScenes-format data, :func:`unipad.eval.evaluator.devkit_data` with a split name): every frame's
boxes become result rows (LiDAR -> global with the frame's ``lidar2global``), the results JSON over exactly
the split's samples is written to ``<run>/detection/results_epochEEE_stepSSSSSS.json`` and scored by
``DetectionEval`` (``<run>/detection/eval_<tag>/``): ``val/NDS``, ``val/mAP``, ``val/mATE`` ... ``val/mAAE``,
``val/AP_<class>``. Not during the sanity check.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import torch

from unipad.eval.evaluator import devkit_data, trainer_datamodule
from unipad.eval.nuscenes_detection import ATTRIBUTE_RULES, NuScenesDetectionEvaluator, grid_class_range, score_results

CLASS_RANGES = ("official", "grid")

log = logging.getLogger("unipad")


def _np(x: Any) -> np.ndarray:
    return x.detach().cpu().numpy() if torch.is_tensor(x) else np.asarray(x)


def quick_metric_sums(dets: list, boxes: list[torch.Tensor], labels: list[torch.Tensor],
                      pc_range, score: float, distance: float) -> dict[str, int]:
    """Counts of the quick metric over a batch (module docstring): ``gt_boxes``, ``gt_hit``, ``pred_boxes``,
    ``pred_confirmed``, ``frames``, ``detections``; boxes [M, >=2] LiDAR frame, ``pc_range`` the grid's."""
    lo = pc_range
    hits = gts = confirmed = preds = 0
    for d, gb, gl in zip(dets, boxes, labels):
        inside = (gb[:, 0] >= lo[0]) & (gb[:, 0] < lo[3]) & (gb[:, 1] >= lo[1]) & (gb[:, 1] < lo[4])
        gb, gl = gb[inside], gl[inside]
        keep = d.scores >= score
        pb, pl = d.boxes[keep], d.labels[keep]
        gts += len(gb)
        preds += len(pb)
        if len(gb) and len(pb):
            close = (torch.cdist(gb[:, :2].float(), pb[:, :2].float()) <= distance)
            close &= gl[:, None] == pl[None]
            hits += int(close.any(1).sum())
            confirmed += int(close.any(0).sum())
    return {"gt_boxes": gts, "gt_hit": hits, "pred_boxes": preds, "pred_confirmed": confirmed,
            "frames": len(dets), "detections": sum(len(d.scores) for d in dets)}


class DetectionEvaluator:
    """Scores a ``DetectionTask``'s validation epoch (module docstring).

    Args:
        eval_config: devkit detection config name.
        attribute_rule: "velocity" (from the predicted speed) or "default" (one per class) for the results file.
        quick_metric_distance: centre distance (m) of the quick metric.
        quick_metric_score: score threshold of the quick metric.
        class_range: ``official`` (the devkit config's class ranges: car 50 m, pedestrian 40 m, barrier 30 m ...)
            or ``grid`` (each clipped to the grid's inscribed radius, :func:`grid_class_range`; preset=cpu: 32 m),
            so that objects outside the volume, which no model of this grid can detect, are not counted. At the
            paper's grid (54 m) both are the same.

    ``update(task, batch, dets, boxes, labels)``: ``dets`` the decoded ``Detections`` per frame (LiDAR frame),
    ``boxes`` [M, 9] / ``labels`` [M] the ground truth the task trained on per frame.
    """

    def __init__(self, eval_config: str = "detection_cvpr_2019", attribute_rule: str = "velocity",
                 quick_metric_distance: float = 2.0, quick_metric_score: float = 0.3, class_range: str = "official"):
        if attribute_rule not in ATTRIBUTE_RULES:
            raise ValueError(f"task.evaluator.attribute_rule={attribute_rule!r}: expected one of {ATTRIBUTE_RULES}")
        if class_range not in CLASS_RANGES:
            raise ValueError(f"task.evaluator.class_range={class_range!r}: expected one of {CLASS_RANGES}")
        self.class_range = class_range
        self.eval_config = eval_config
        self.attribute_rule = attribute_rule
        self.quick_metric_distance = float(quick_metric_distance)
        self.quick_metric_score = float(quick_metric_score)
        self._devkit: NuScenesDetectionEvaluator | None = None
        self._devkit_checked = False
        self._sums: dict[str, torch.Tensor] = {}
        self._results: dict[str, list[dict]] = {}

    def devkit(self, task: Any) -> NuScenesDetectionEvaluator | None:
        """The devkit evaluator when the validation data is a nuScenes data root with a devkit split (asked once)."""
        if self._devkit_checked:
            return self._devkit
        self._devkit_checked = True
        data = devkit_data(trainer_datamodule(task))
        if data is not None:
            if not isinstance(data.val_split, str):
                log.warning("data.val_split is a list of scenes: the devkit scores only named splits; no NDS/mAP")
            else:
                use = set(task.branches)
                max_range = grid_class_range(task.grid.pc_range) if self.class_range == "grid" else None
                self._devkit = NuScenesDetectionEvaluator(
                    data.root, data.version, data.val_split, self.eval_config, self.attribute_rule,
                    meta={"use_lidar": "lidar" in use, "use_camera": "camera" in use}, max_range=max_range)
        return self._devkit

    def reset(self, task: Any) -> None:
        self._sums, self._results = {}, {}

    def update(self, task: Any, batch, dets: list, boxes: list[torch.Tensor], labels: list[torch.Tensor]) -> None:
        counts = quick_metric_sums(dets, boxes, labels, task.grid.pc_range, self.quick_metric_score,
                                   self.quick_metric_distance)
        for k, v in counts.items():
            self._sums[k] = self._sums.get(k, 0) + torch.as_tensor(v, dtype=torch.float64, device=task.device)
        devkit = self.devkit(task)
        if devkit is None:
            return
        for i, d in enumerate(dets):
            meta = batch.meta[i] if i < len(batch.meta) else {}
            token, l2g = meta.get("sample_token"), meta.get("lidar2global")
            if token is None or l2g is None:
                raise ValueError("nuScenes evaluation needs meta sample_token and lidar2global in every validation frame")
            aug = meta.get("aug_matrix")
            if aug is not None and not np.allclose(_np(aug), np.eye(4)):
                raise ValueError("validation frames are augmented (meta aug_matrix); set data.val_transforms=[] to "
                                 "evaluate")
            self._results[str(token)] = devkit.results(str(token), _np(d.boxes), _np(d.scores), _np(d.labels),
                                                       _np(l2g).astype(np.float64))

    def compute(self, task: Any) -> dict[str, torch.Tensor]:
        if not self._sums:
            return {}
        s = task.reduce_sums(self._sums)
        metrics = {"val/center_hit_rate": s["gt_hit"] / s["gt_boxes"].clamp_min(1),
                   "val/center_precision": s["pred_confirmed"] / s["pred_boxes"].clamp_min(1),
                   "val/detections_per_frame": s["detections"] / s["frames"].clamp_min(1)}
        if self.devkit(task) is not None and not task.trainer.sanity_checking:
            metrics.update({k: torch.tensor(v, dtype=torch.float64) for k, v in self.devkit_metrics(task).items()})
        return metrics

    def devkit_metrics(self, task: Any) -> dict[str, float]:
        """Gather per-sample results (all ranks), write the JSON and score it on rank 0; broadcast the metrics."""
        trainer = task.trainer
        results = self._results
        if trainer.world_size > 1:
            import torch.distributed as dist

            parts: list = [None] * trainer.world_size
            dist.all_gather_object(parts, results)
            results = {k: v for p in parts for k, v in p.items()}
        metrics: dict[str, float] = {}
        if trainer.is_global_zero:
            tag = f"epoch{trainer.current_epoch:03d}_step{trainer.global_step:06d}"
            folder = Path(trainer.default_root_dir) / "detection"
            path = folder / f"results_{tag}.json"
            _, flat = score_results(self._devkit, path, results, folder / f"eval_{tag}")
            if flat is None:
                log.warning("detection: no box above the score threshold in any validation sample; no devkit metrics")
            else:
                metrics = {f"val/{k.replace('AP/', 'AP_')}": v for k, v in flat.items()}
                log.info("devkit %s: NDS %.4f  mAP %.4f (%s)", self._devkit.eval_set, flat["NDS"], flat["mAP"], path)
        if trainer.world_size > 1:
            metrics = trainer.strategy.broadcast(metrics, src=0)
        return metrics


__all__ = ["DetectionEvaluator", "quick_metric_sums"]
