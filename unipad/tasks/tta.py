"""Test-time augmentation of detection: BEV flips (and point scales), merged as the official test config does.

Official (``final_uvtr_fusion_vs0.075_finetune_test_tta.py``): ``MultiScaleFlipAug3D`` with both BEV flips and
point scales 1.0 / 1.06 / 0.96; each variant is detected, its boxes are mapped back to the original frame,
all are concatenated, and per class a rotated BEV NMS at IoU 0.1 keeps the best, at most 500 per frame by score
(``merge_all_aug_bboxes_3d`` with ``use_rotate_nms=True, nms_thr=0.1, max_num=500``). Box fusion, not
heatmap averaging, so it serves both heads (``center`` and ``uvtr``) alike.

A variant (scale s, flip_x, flip_y) maps the world by M = F s (``GlobalRotScaleFlip`` with no rotation or
shift): points and boxes move, the images stay as they are and the calibrations follow (lidar2img, cam2lidar;
depth maps scale by s), exactly as the training augmentation does, so the model sees a consistent scene.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np
import torch

from unipad.boxes.coder import box_corners_bev
from unipad.boxes.iou import quad_intersection_area
from unipad.boxes.nms import greedy_nms
from unipad.data.transforms import GlobalRotScaleFlip
from unipad.heads.base import Detections
from unipad.types import SensorBatch

# official test_cfg of the TTA config
OFFICIAL_TTA_SCALES = (1.0, 1.06, 0.96)
MERGE_IOU = 0.1
MERGE_MAX_BOXES = 500

Variant = tuple[float, bool, bool]  # (scale, flip_x, flip_y)
_MAP = GlobalRotScaleFlip()  # only its fixed-parameter apply() is used


def variants(flip: bool, scales: Sequence[float] = (1.0,)) -> list[Variant]:
    """The augmented variants besides the original: every scale x (no flip, x, y, both when ``flip``)."""
    s = [float(v) for v in scales]
    if not s or any(not v > 0 for v in s):
        raise ValueError(f"task.tta_scales={list(scales)}: expected positive point scale factors")
    flips = [(False, False), (True, False), (False, True), (True, True)] if flip else [(False, False)]
    return [(v, fx, fy) for v in s for fx, fy in flips if (v, fx, fy) != (1.0, False, False)]


def _np(t: torch.Tensor | None) -> np.ndarray | None:
    return None if t is None else t.detach().cpu().numpy()


def augment_batch(batch: SensorBatch, variant: Variant) -> SensorBatch:
    """The batch seen through M = F s: points, boxes and calibrations mapped, images unchanged (see module)."""
    scale, fx, fy = variant
    keys = {"points": batch.points, "lidar2img": batch.lidar2img, "cam2lidar": batch.cam2lidar,
            "depth_maps": batch.depth_maps}
    out = _MAP.apply({k: _np(v) for k, v in keys.items() if v is not None}, 0.0, scale, fx, fy)
    new = {k: torch.from_numpy(out[k]).to(v.device, v.dtype) for k, v in keys.items() if v is not None}
    new["boxes"] = [boxes_to(b, variant) for b in batch.boxes]
    return dataclasses.replace(batch, **new)


def _map_boxes(boxes: torch.Tensor, scale: float, fx: bool, fy: bool) -> torch.Tensor:
    out = _MAP.apply({"boxes": _np(boxes).astype(np.float64)}, 0.0, scale, fx, fy)["boxes"]
    return torch.from_numpy(out).to(boxes.device, boxes.dtype)


def boxes_to(boxes: torch.Tensor, variant: Variant) -> torch.Tensor:
    """Boxes [K, 9] of the original frame in the variant's frame."""
    return _map_boxes(boxes, *variant)


def boxes_back(boxes: torch.Tensor, variant: Variant) -> torch.Tensor:
    """Boxes [K, 9] detected in the variant's frame, in the original frame (M^-1 = F / s: flips are their own
    inverse and commute with the scale)."""
    scale, fx, fy = variant
    return _map_boxes(boxes, 1.0 / scale, fx, fy)


def rotated_nms(boxes: torch.Tensor, scores: torch.Tensor, iou_threshold: float) -> torch.Tensor:
    """Indices of the boxes [K, >=7] a greedy rotated BEV NMS keeps (one class), by descending score.

    The IoU is computed only for pairs whose circumscribed BEV circles meet (every other pair has IoU 0), so a
    merge of thousands of boxes stays cheap; the result is that of the dense ``boxes.nms.RotatedNMS``.
    """
    order = scores.argsort(descending=True)
    b = boxes[order].double()
    radius = 0.5 * torch.hypot(b[:, 3], b[:, 4])
    near = torch.cdist(b[:, :2], b[:, :2]) < radius[:, None] + radius[None]
    i, j = torch.nonzero(torch.triu(near, diagonal=1), as_tuple=True)
    inter = quad_intersection_area(box_corners_bev(b[i]), box_corners_bev(b[j]))
    area = b[:, 3] * b[:, 4]
    iou = inter / (area[i] + area[j] - inter).clamp_min(1e-12)
    suppress = torch.zeros(len(b), len(b), dtype=torch.bool, device=b.device)
    suppress[i, j] = iou > iou_threshold
    return order[greedy_nms(suppress)]


def merge_detections(dets: Sequence[Detections], iou_threshold: float = MERGE_IOU,
                     max_boxes: int = MERGE_MAX_BOXES) -> Detections:
    """One frame's detections of every variant (already in the original frame) merged: per class, greedy
    rotated BEV NMS (a box is dropped when its IoU with a higher-scored kept box exceeds ``iou_threshold``),
    then the ``max_boxes`` best by score, in descending score order."""
    boxes = torch.cat([d.boxes for d in dets])
    scores = torch.cat([d.scores for d in dets])
    labels = torch.cat([d.labels for d in dets])
    kept = [torch.nonzero(labels == c).reshape(-1) for c in labels.unique()]
    kept = [idx[rotated_nms(boxes[idx], scores[idx], iou_threshold)] for idx in kept]
    keep = torch.cat(kept) if kept else torch.zeros(0, dtype=torch.long, device=boxes.device)
    keep = keep[scores[keep].argsort(descending=True)][:max_boxes]
    return Detections(boxes[keep], scores[keep], labels[keep])


def tta_detect(detect: Callable[[SensorBatch], list[Detections]], batch: SensorBatch, original: list[Detections],
               flip: bool, scales: Sequence[float] = (1.0,)) -> list[Detections]:
    """Per frame, ``original`` (the detections of ``batch`` itself) merged with those of every variant.

    Args:
        detect: batch -> decoded detections per frame (the model in evaluation mode).
        batch: the input batch.
        original: ``detect(batch)``, already computed by the caller.
        flip: add the x, y and x+y mirrored variants.
        scales: point scale factors (official ``OFFICIAL_TTA_SCALES``; (1.0,) = flips only).
    """
    per_frame = [[d] for d in original]
    for v in variants(flip, scales):
        for i, d in enumerate(detect(augment_batch(batch, v))):
            per_frame[i].append(Detections(boxes_back(d.boxes, v), d.scores, d.labels))
    return [merge_detections(ds) if len(ds) > 1 else ds[0] for ds in per_frame]


__all__ = ["MERGE_IOU", "MERGE_MAX_BOXES", "OFFICIAL_TTA_SCALES", "augment_batch", "boxes_back", "boxes_to",
           "merge_detections", "rotated_nms", "tta_detect", "variants"]
