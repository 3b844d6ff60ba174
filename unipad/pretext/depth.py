"""Dense depth from the image features, supervised by projected LiDAR (DD3D: Park et al., ICCV 2021; no labels).

DD3D pre-trains its detector's backbone + FPN with a depth head on every FPN level, L1 on the depth of the LiDAR
points projected into the images. Here a shared head (two 3x3 convs + ReLU, a 1x1 conv; DD3D's per-level learned
scale) reads every FPN level of the camera branch (the levels its view transform lifts), predicts camera z-depth as
``exp(scale_l * x + log(init_depth))`` and is compared with the LiDAR depth min-pooled to the level's stride
(:func:`unipad.losses.depth.downsample_depth`), L1 in the normalised scene frame (metres * ``grid.scene_scale``,
as the rendering objective's depth term). The task runs only the camera branch's backbone and FPN (no lift, no
projection), so the exported view transform and projection stay at their initialisation, BatchNorm statistics
included.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from unipad.geometry import lidar_depth_image
from unipad.losses.depth import downsample_depth
from unipad.pretext.base import Pretext, PretextInput, PretextOutput


class ImageDepthPretext(Pretext):
    """DD3D-style dense depth on the FPN levels.

    Args:
        in_channels: FPN channels (``fpn.out_channels``; None = no camera branch, refused).
        width: head width.
        init_depth: depth in metres the head starts at.
        loss_weights: ``depth`` (L1, normalised frame).
    """

    needs_image_features = True
    needs_volume = False  # the FPN levels only: the task skips the lift and the projection

    def __init__(self, in_channels: int | None, width: int = 64, init_depth: float = 10.0,
                 loss_weights: dict[str, float] | None = None):
        super().__init__(loss_weights or {"depth": 10.0}, ("depth",))
        if in_channels is None:
            raise ValueError("pretext=depth: no fpn.out_channels; it needs the camera branch (modality=camera or fusion)")
        if not init_depth > 0:
            raise ValueError(f"pretext.init_depth={init_depth}: expected a positive depth in metres")
        c, w = int(in_channels), int(width)
        self.head = nn.Sequential(nn.Conv2d(c, w, 3, padding=1), nn.ReLU(), nn.Conv2d(w, w, 3, padding=1), nn.ReLU(),
                                  nn.Conv2d(w, 1, 1))
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)
        self.log_init = math.log(float(init_depth))
        self.scales = nn.Parameter(torch.ones(8))  # one per FPN level (at most 8 levels)

    def predict(self, levels: list[torch.Tensor]) -> list[torch.Tensor]:
        """FPN levels [BN, C, h_l, w_l] -> depth [BN, h_l, w_l] metres (camera z)."""
        if len(levels) > len(self.scales):
            raise ValueError(f"pretext=depth: {len(levels)} FPN levels; at most {len(self.scales)} are supported")
        return [torch.exp(self.scales[i] * self.head(lv)[:, 0] + self.log_init) for i, lv in enumerate(levels)]

    def forward(self, inputs: PretextInput, generator: torch.Generator | None = None) -> PretextOutput:
        batch, levels = inputs.batch, inputs.image_levels
        if levels is None or inputs.image_hw is None or batch.lidar2img is None:
            raise ValueError("pretext=depth: needs the camera branch (modality=camera or fusion)")
        Hp, Wp = inputs.image_hw
        gt = lidar_depth_image(batch.points, batch.points_batch, batch.lidar2img, batch.image_hw)  # [B, N, H, W]
        gt = F.pad(gt, (0, Wp - gt.shape[-1], 0, Hp - gt.shape[-2])).float()
        scale = inputs.grid.scene_scale
        errs, counts, sums = [], [], {}
        for i, d in enumerate(self.predict(levels)):
            h, w = d.shape[-2:]
            if Hp % h or Wp % w:  # an extra level of odd size: no exact min-pool target
                continue
            t = downsample_depth(gt, (h, w)).flatten(0, 1)  # [BN, h, w], 0 = none
            has = t > 0
            err = (d - t).abs() * has
            errs.append(err.sum() * scale)
            counts.append(has.sum())
            if i == 0:  # metrics at the finest level
                sums = {"depth_l1_sum": err.detach().sum(), "depth_absrel_sum": (err / t.clamp_min(1e-6)).detach().sum(),
                        "depth_count": has.sum()}
        if not errs:
            raise ValueError(f"pretext=depth: no FPN level divides the padded image size {(Hp, Wp)}")
        terms = {"depth": sum(errs) / sum(counts).clamp_min(1)}
        return PretextOutput(terms, sums)

    def metrics(self, sums: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """``depth_abs_rel`` and ``depth_l1`` (metres) over the finest level's pixels with a LiDAR depth."""
        if "depth_count" not in sums:
            return {}
        n = sums["depth_count"].clamp_min(1)
        return {"depth_abs_rel": sums["depth_absrel_sum"] / n, "depth_l1": sums["depth_l1_sum"] / n}
