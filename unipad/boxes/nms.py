"""Non-maximum suppression of decoded boxes: circle NMS (centre distance) and BEV rotated-IoU NMS.

Both are greedy and class-aware (a box only suppresses lower-scored boxes of its own class). The
pairwise suppression matrix is computed in one batched op; only the greedy pass walks the
candidates (at most ``pre_max`` of them, highest score first).
"""
from __future__ import annotations

import torch

from unipad.boxes.iou import bev_iou
from unipad.data.classes import DETECTION_CLASSES


def greedy_nms(suppress: torch.Tensor) -> torch.Tensor:
    """Greedy NMS on a score-sorted suppression matrix.

    Args:
        suppress: [K, K] bool, suppress[i, j] = box i (higher score) removes box j; rows and
            columns in descending score order.
    Returns:
        [K] bool, the kept boxes.
    """
    K = suppress.shape[0]
    rows = torch.triu(suppress, diagonal=1).cpu()
    removed = torch.zeros(K, dtype=torch.bool)
    keep = torch.zeros(K, dtype=torch.bool)
    for i in range(K):  # sequential by definition; K is bounded by pre_max
        if removed[i]:
            continue
        keep[i] = True
        removed |= rows[i]
    return keep.to(suppress.device)


def _sorted_candidates(scores: torch.Tensor, pre_max: int) -> torch.Tensor:
    order = scores.argsort(descending=True)
    return order[:pre_max]


class CircleNMS:
    """Class-aware greedy NMS by BEV centre distance (CenterPoint's circle NMS).

    Args:
        radius: suppression distance in metres per class name (classes not listed use ``default_radius``).
        default_radius: metres, for classes not in ``radius``.
        pre_max: at most this many highest-scored boxes enter NMS per frame.
    """

    def __init__(self, radius: dict[str, float] | None = None, default_radius: float = 1.0, pre_max: int = 1000):
        radius = dict(radius or {})
        unknown = set(radius) - set(DETECTION_CLASSES)
        if unknown:
            raise ValueError(f"nms.radius: unknown class(es) {sorted(unknown)}; expected names from {DETECTION_CLASSES}")
        if default_radius < 0 or any(float(v) < 0 for v in radius.values()):
            raise ValueError("nms.radius: expected non-negative distances in metres")
        self.radius = torch.tensor([float(radius.get(n, default_radius)) for n in DETECTION_CLASSES])
        self.pre_max = int(pre_max)

    def __call__(self, boxes: torch.Tensor, scores: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        """Indices [K'] of kept boxes (boxes [K, 9], scores [K], labels [K] long), by descending score."""
        order = _sorted_candidates(scores, self.pre_max)
        b, lab = boxes[order], labels[order]
        dist = torch.cdist(b[:, :2].double(), b[:, :2].double())
        rad = self.radius.to(boxes.device, torch.float64)[lab]
        same = lab[:, None] == lab[None]
        keep = greedy_nms(same & (dist < rad[:, None]))
        return order[keep]


class RotatedNMS:
    """Class-aware greedy NMS by rotated BEV IoU.

    Args:
        iou_threshold: a box is removed when its IoU with a kept, higher-scored box of its class
            exceeds this; one value, or per class name (``default_threshold`` elsewhere).
        default_threshold: for classes not listed in a per-class ``iou_threshold``.
        pre_max: at most this many highest-scored boxes enter NMS per frame.
    """

    def __init__(self, iou_threshold: float | dict[str, float] = 0.2, default_threshold: float = 0.2,
                 pre_max: int = 1000):
        if isinstance(iou_threshold, (int, float)):
            per = {n: float(iou_threshold) for n in DETECTION_CLASSES}
        else:
            per = dict(iou_threshold)
            unknown = set(per) - set(DETECTION_CLASSES)
            if unknown:
                raise ValueError(f"nms.iou_threshold: unknown class(es) {sorted(unknown)}")
        values = [float(per.get(n, default_threshold)) for n in DETECTION_CLASSES]
        if any(not 0.0 <= v <= 1.0 for v in values):
            raise ValueError(f"nms.iou_threshold: expected values in [0, 1], got {values}")
        self.threshold = torch.tensor(values)
        self.pre_max = int(pre_max)

    def __call__(self, boxes: torch.Tensor, scores: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        """Indices [K'] of kept boxes, by descending score."""
        order = _sorted_candidates(scores, self.pre_max)
        b, lab = boxes[order], labels[order]
        iou = bev_iou(b.double(), b.double())
        thr = self.threshold.to(boxes.device, torch.float64)[lab]
        same = lab[:, None] == lab[None]
        keep = greedy_nms(same & (iou > thr[:, None]))
        return order[keep]

