"""Validation scoring of the rendering pre-training: depth errors over all / masked / visible rays, colour PSNR.

Per epoch, pooled over every validation ray with a depth target (not averaged per batch):
``val/depth_l1`` (m) and ``val/depth_abs_rel`` over all rays, and with ``_masked`` / ``_visible`` over the rays
whose target point lies in / outside a masked input region (when a branch masks); ``val/rgb_psnr`` from the
pooled squared error of [0, 1] colours (runs that render colour).
"""
from __future__ import annotations

from typing import Any

import torch

from unipad.losses.render import depth_metrics, rgb_metrics
from unipad.types import RayBundle

REGIONS = ("", "_masked", "_visible")


class RenderEvaluator:
    """Scores a ``PretrainTask``'s rendering validation (module docstring); no arguments.

    ``update(task, rays, render, masked)``: the step's ``RayBundle`` [B, R], the renderer's output and ``masked``
    [B, R] bool (the ray's target point is in a masked input region) or None without masks.
    """

    def __init__(self):
        self._sums: dict[str, torch.Tensor] = {}

    def reset(self, task: Any) -> None:
        self._sums = {}

    def update(self, task: Any, rays: RayBundle, render, masked: torch.Tensor | None) -> None:
        sums = {}
        regions = {"": None}
        if masked is not None:
            regions.update({"_masked": masked, "_visible": ~masked})
        for suffix, region in regions.items():
            for k, v in depth_metrics(render, rays, region).items():
                sums[f"{k}{suffix}"] = v.detach().double()
        sums.update({k: v.detach().double() for k, v in rgb_metrics(render, rays).items()})
        for k, v in sums.items():
            self._sums[k] = self._sums.get(k, 0) + v

    def compute(self, task: Any) -> dict[str, torch.Tensor]:
        if not self._sums:
            return {}
        s = task.reduce_sums(self._sums)
        metrics = {}
        for suffix in REGIONS:
            if f"count{suffix}" in s:
                c = s[f"count{suffix}"].clamp_min(1)
                metrics[f"val/depth_l1{suffix}"] = s[f"l1_sum{suffix}"] / c
                metrics[f"val/depth_abs_rel{suffix}"] = s[f"absrel_sum{suffix}"] / c
        if "rgb_count" in s:  # PSNR of the pooled MSE over all validation rays ([0, 1] colours)
            mse = s["rgb_se_sum"] / s["rgb_count"].clamp_min(1)
            metrics["val/rgb_psnr"] = -10.0 * torch.log10(mse.clamp_min(1e-10))
        return metrics


__all__ = ["RenderEvaluator"]
