"""Detection losses (unweighted; the heads apply their ``loss_weights``).

Center head:

* ``heatmap``: CenterNet's gaussian focal loss on the class heatmaps, normalised per task group by
  its number of objects and summed over the groups (CenterPoint).
* ``bbox``: L1 on the 10 regression codes at the objects' centre cells, weighted per code
  (``code_weights``), normalised per task group by its number of objects and summed.

Query head: ``sigmoid_focal_loss`` (RetinaNet's focal loss on one-vs-all class logits; background =
all-zero target), summed and divided by the caller's normaliser.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F

from unipad.boxes.coder import CODE_SIZE
from unipad.boxes.targets import CenterTargets


def gaussian_focal_terms(logits: torch.Tensor, target: torch.Tensor, alpha: float = 2.0, beta: float = 4.0
                         ) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-element positive and negative focal terms (CenterNet), from logits.

    pos = -(1 - p)^alpha log p where target == 1; neg = -(1 - target)^beta p^alpha log(1 - p) elsewhere.
    Log-probabilities come from ``logsigmoid`` (no clamping of p).

    Args:
        logits: [..] heatmap logits.
        target: [..] gaussian targets in [0, 1] (1 exactly at centres).
    Returns:
        (pos, neg), both shaped like ``logits``.
    """
    p = torch.sigmoid(logits)
    log_p = F.logsigmoid(logits)
    log_1mp = F.logsigmoid(-logits)
    is_pos = target >= 1.0
    pos = torch.where(is_pos, -(1 - p).pow(alpha) * log_p, torch.zeros_like(p))
    neg = torch.where(is_pos, torch.zeros_like(p), -(1 - target).pow(beta) * p.pow(alpha) * log_1mp)
    return pos, neg


def detection_losses(
    heatmap_logits: torch.Tensor,
    codes: torch.Tensor,
    targets: CenterTargets,
    class_to_task: Sequence[int],
    code_weights: Sequence[float] | None = None,
    alpha: float = 2.0,
    beta: float = 4.0,
) -> dict[str, torch.Tensor]:
    """Heatmap focal loss and code L1 loss.

    Args:
        heatmap_logits: [B, 10, Y, X] class logits (classes in ``DETECTION_CLASSES`` order).
        codes: [B, T, 10, Y, X] regression codes of each of the T task groups.
        targets: from ``CenterTargetAssigner``.
        class_to_task: task group of each class, [10] ints in 0..T-1.
        code_weights: weight per code (10; default 1, CenterPoint uses 0.2 for the velocity).
    Returns:
        {"heatmap": scalar, "bbox": scalar}.
    """
    B, C, Y, X = heatmap_logits.shape
    T = codes.shape[1]
    if targets.heatmap.shape != heatmap_logits.shape:
        raise ValueError(f"heatmap target {list(targets.heatmap.shape)} vs logits {list(heatmap_logits.shape)}")
    if codes.shape != (B, T, CODE_SIZE, Y, X):
        raise ValueError(f"codes: expected [B, T, {CODE_SIZE}, Y, X] = {[B, T, CODE_SIZE, Y, X]}, got {list(codes.shape)}")
    c2t = torch.as_tensor(list(class_to_task), device=codes.device, dtype=torch.long)
    if c2t.numel() != C:
        raise ValueError(f"class_to_task: expected {C} entries, got {c2t.numel()}")
    w = torch.ones(CODE_SIZE, device=codes.device) if code_weights is None else \
        torch.as_tensor(list(code_weights), device=codes.device, dtype=codes.dtype)
    if w.numel() != CODE_SIZE:
        raise ValueError(f"code_weights: expected {CODE_SIZE} values, got {w.numel()}")

    pos, neg = gaussian_focal_terms(heatmap_logits, targets.heatmap, alpha, beta)
    per_class = (pos + neg).sum(dim=(0, 2, 3))  # [C]
    per_task = torch.zeros(T, device=codes.device, dtype=per_class.dtype).index_add_(0, c2t, per_class)
    obj_task = c2t[targets.labels]  # [M]
    n_task = torch.bincount(obj_task, minlength=T).to(per_task.dtype)  # objects per task group
    heatmap = (per_task / n_task.clamp_min(1)).sum()

    flat = codes.flatten(3)  # [B, T, 10, YX]
    pred = flat[targets.batch, obj_task, :, targets.index] if len(targets.labels) else codes.new_zeros(0, CODE_SIZE)
    l1 = ((pred - targets.codes).abs() * w).sum(-1)  # [M]
    per_task_l1 = torch.zeros(T, device=codes.device, dtype=l1.dtype).index_add_(0, obj_task, l1)
    bbox = (per_task_l1 / n_task.clamp_min(1)).sum()
    if not len(targets.labels):
        bbox = bbox + codes.sum() * 0.0  # keep the graph when a batch has no box
    return {"heatmap": heatmap, "bbox": bbox}


def sigmoid_focal_loss(logits: torch.Tensor, labels: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0
                       ) -> torch.Tensor:
    """Summed focal loss of class logits [N, C] against labels [N] long in 0..C (C = background).

    Per element: -alpha_t (1 - p_t)^gamma log p_t, with p_t = p for the target class and 1 - p
    elsewhere, alpha_t = alpha for the target class and 1 - alpha elsewhere (Lin et al. 2017).
    """
    C = logits.shape[-1]
    target = F.one_hot(labels.clamp(0, C), C + 1)[..., :C].to(logits.dtype)
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    p_t = p * target + (1 - p) * (1 - target)
    alpha_t = alpha * target + (1 - alpha) * (1 - target)
    return (alpha_t * (1 - p_t).pow(gamma) * ce).sum()
