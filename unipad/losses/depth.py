"""Depth-distribution supervision of view transforms that predict depth (BEVDepth style).

Shapes: B frames, N cameras, D depth bins, H x W image pixels, h x w feature pixels. Depths are
camera z in metres; 0 marks a pixel without ground truth.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from unipad.geometry import lidar_depth_image
from unipad.types import BranchOutput, SensorBatch


def downsample_depth(gt_depth: torch.Tensor, feature_hw: tuple[int, int]) -> torch.Tensor:
    """Min-pool valid depths [B, N, H, W] (0 = none) to the feature stride -> [B, N, h, w] (0 = none).

    Each feature pixel takes the nearest (smallest positive) depth among the image pixels it
    covers; H and W must be integer multiples of h and w.
    """
    B, N, H, W = gt_depth.shape
    h, w = feature_hw
    if H % h or W % w:
        raise ValueError(f"gt_depth: image size {(H, W)} is not an integer multiple of the feature size {(h, w)}")
    sh, sw = H // h, W // w
    d = torch.where(gt_depth > 0, gt_depth, torch.full_like(gt_depth, float("inf")))
    d = d.reshape(B, N, h, sh, w, sw).amin(dim=(3, 5))
    return torch.where(torch.isinf(d), torch.zeros_like(d), d)


def depth_loss(depth_logits: torch.Tensor, depth_bins: torch.Tensor, gt_depth: torch.Tensor) -> torch.Tensor:
    """BEVDepth depth loss: BCE between softmax(depth) and the one-hot GT bin, on pixels with depth.

    Args:
        depth_logits: [B, N, D, h, w] logits of the D depth bins.
        depth_bins: [D] bin depths in metres, evenly spaced (min + k * step).
        gt_depth: [B, N, H, W] camera z-depth in metres (exact or sparse LiDAR), 0 = none.

    Returns:
        Scalar: sum over bins of the binary cross-entropy, averaged over the feature pixels whose
        min-pooled GT depth falls within half a step of a bin (0 when there is none).
    """
    B, N, D, h, w = depth_logits.shape
    if gt_depth.shape[:2] != (B, N) or gt_depth.dim() != 4:
        raise ValueError(f"gt_depth: expected [B, N, H, W] with (B, N) = {(B, N)}, got {list(gt_depth.shape)}")
    if depth_bins.shape != (D,):
        raise ValueError(f"depth_bins: expected [{D}] bin depths, got {list(depth_bins.shape)}")
    d = downsample_depth(gt_depth, (h, w)).to(depth_logits.dtype)  # [B, N, h, w]
    bins = depth_bins.to(depth_logits)
    step = bins[1] - bins[0]
    k = torch.round((d - bins[0]) / step).long()
    has = (d > 0) & (k >= 0) & (k < D)
    prob = depth_logits.permute(0, 1, 3, 4, 2)[has].softmax(dim=-1)  # [P, D]
    if prob.shape[0] == 0:
        return depth_logits.sum() * 0.0
    target = F.one_hot(k[has], D).to(prob.dtype)
    bce = F.binary_cross_entropy(prob.clamp(1e-7, 1 - 1e-7), target, reduction="sum")
    return bce / prob.shape[0]


def depth_net_loss(batch: SensorBatch, outs: list[BranchOutput]) -> torch.Tensor:
    """BEVDepth-style supervision of predicted depth distributions by projected LiDAR depth.

    Applies to every branch output with ``depth_logits`` (a view transform that predicts depth),
    averaged over them; off in pre-training by default (``task.loss_weights.depth_net: 0``, as the
    official code), weight 1 in the camera detection fine-tune.
    """
    logits = [o for o in outs if getattr(o, "depth_logits", None) is not None]
    if not logits:
        raise ValueError("task.loss_weights.depth_net > 0 but no view transform predicts depth (use bevdepth/bevdet/uvtr)")
    gt = lidar_depth_image(batch.points, batch.points_batch, batch.lidar2img, batch.image_hw)  # [B, N, H, W], 0 = none
    losses = []
    for o in logits:
        Hp, Wp = o.image_hw
        padded = F.pad(gt, (0, Wp - gt.shape[-1], 0, Hp - gt.shape[-2]))
        losses.append(depth_loss(o.depth_logits, o.depth_bins, padded))
    return sum(losses) / len(losses)
