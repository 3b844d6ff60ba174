"""Losses of the 2D pre-training stages: SparK's per-patch normalised pixel loss, per-pixel cross-entropy."""
from __future__ import annotations

import torch
import torch.nn.functional as F


def patchify(images: torch.Tensor, patch: int) -> torch.Tensor:
    """[B, C, H, W] (H, W multiples of ``patch``) -> [B, L, patch * patch * C], L = (H / patch) * (W / patch) in
    row-major patch order."""
    B, C, H, W = images.shape
    if H % patch or W % patch:
        raise ValueError(f"patchify: image {H} x {W} is not a multiple of the patch size {patch}")
    h, w = H // patch, W // patch
    x = images.reshape(B, C, h, patch, w, patch).permute(0, 2, 4, 3, 5, 1)  # [B, h, w, p, p, C]
    return x.reshape(B, h * w, patch * patch * C)


def patch_normalized_l2(pred: torch.Tensor, target: torch.Tensor, visible: torch.Tensor, patch: int) -> torch.Tensor:
    """SparK's reconstruction loss: each target patch normalised by its own mean and (unbiased) std (+1e-6 in the
    variance), squared error per patch averaged over its pixels and channels, then averaged over the masked patches.

    Args:
        pred, target: [B, C, H, W] reconstruction and input image (normalised images; H, W multiples of ``patch``).
        visible: [B, 1, H / patch, W / patch] bool, True = the encoder saw the patch (those are not scored).
        patch: patch edge in pixels.

    Returns:
        Scalar loss (0 when no patch is masked).
    """
    if pred.shape != target.shape:
        raise ValueError(f"patch_normalized_l2: pred {list(pred.shape)} and target {list(target.shape)} differ")
    t, p = patchify(target, patch), patchify(pred, patch)
    t = (t - t.mean(-1, keepdim=True)) / (t.var(-1, keepdim=True) + 1e-6).sqrt()
    per_patch = (p - t).pow(2).mean(-1)  # [B, L]
    masked = (~visible).reshape(per_patch.shape).to(per_patch.dtype)
    return (per_patch * masked).sum() / (masked.sum() + 1e-8)


def pixel_cross_entropy(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Mean per-pixel cross-entropy. logits [B, K, H, W], labels [B, H, W] int64 in 0..K-1."""
    return F.cross_entropy(logits, labels)


__all__ = ["patch_normalized_l2", "patchify", "pixel_cross_entropy"]
