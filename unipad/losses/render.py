"""Pre-training losses on rendered rays (unweighted; the task applies loss_weights)."""
from __future__ import annotations

import torch

from unipad.types import RayBundle, RenderOutput


def render_losses(out: RenderOutput, rays: RayBundle, scene_scale: float) -> dict[str, torch.Tensor]:
    """L1 depth over rays with depth (the paper's K+) and L1 colour over all valid rays.

    Depth is compared in the normalised scene frame (metres * ``scene_scale``), as the
    official code does, so loss weights transfer between grids of different extent.

    Returns:
        dict with ``depth`` (always) and ``rgb`` (when both rendered and target colour exist),
        each a scalar tensor; a term with no supervised ray is 0 (keeps the graph).
    """
    m = rays.has_depth & rays.valid
    err = (out.depth - rays.depth).abs() * scene_scale
    losses = {"depth": (err * m).sum() / m.sum().clamp_min(1)}
    if out.rgb is not None and rays.rgb is not None:
        v = rays.valid
        rgb_err = (out.rgb - rays.rgb).abs().mean(-1)
        losses["rgb"] = (rgb_err * v).sum() / v.sum().clamp_min(1)
    return losses


def depth_metrics(out: RenderOutput, rays: RayBundle, region: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """Sums for depth L1 (metres) and abs-rel over supervised rays, optionally restricted to ``region`` [B, R].

    Returns sums and a count so that callers can average exactly over many batches.
    """
    m = rays.has_depth & rays.valid
    if region is not None:
        m = m & region
    err = (out.depth - rays.depth).abs()
    return {
        "l1_sum": (err * m).sum(),
        "absrel_sum": (err / rays.depth.clamp_min(1e-6) * m).sum(),
        "count": m.sum(),
    }


def rgb_metrics(out: RenderOutput, rays: RayBundle) -> dict[str, torch.Tensor]:
    """Sums for the colour error over valid rays: squared error (for PSNR = -10 log10 MSE) and a count.

    Returns {} when colour was not rendered or has no target. The count is of colour channels
    (3 per ray), so ``se_sum / count`` is the MSE of [0, 1] colours.
    """
    if out.rgb is None or rays.rgb is None:
        return {}
    v = rays.valid[..., None].to(out.rgb.dtype)
    return {"rgb_se_sum": ((out.rgb - rays.rgb) ** 2 * v).sum(), "rgb_count": v.sum() * 3}
