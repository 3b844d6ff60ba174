"""The official vs0.1 camera lift: a 1x1 input projection per FPN level, then UVTR sampling with SimpleDepth.

The ablation pipeline of the paper (uvtr_cam_vs0.1_pretrain.py, abl_uvtr_cam_vs0.1_finetune.py) lifts with
``Uni3DViewTrans`` and ``depth_head=dict(type="SimpleDepth")``; in its detector (detectors/uvtr_ssl.py
``UVTRSSL``) every FPN level first goes through ``input_proj`` (Conv2d 1x1, FPN width -> volume width) and
``SimpleDepth`` is one Conv2d 1x1 on that projected feature to the depth bins (softmax), shared by all levels.
So, for every level l:

    P_l = level_proj(F_l)                     # [B, N, C_out, h_l, w_l]
    V   = UVTRViewTransform(P_l ...)          # depth = softmax(depth_net(P_l)), depth_kernel 1

``UVTRViewTransform`` (unipad/view_transforms/uvtr.py) does the sampling and the optional volume convs; with
``in_channels == out_channels`` its own projection is the identity, so the depth net and the sampled features
both read ``P_l``, as the official model. Differences left: the sampling geometry is the project's (voxel centres,
``align_corners=False``, bins at min + k * step), the official samples at voxel min corners with
``align_corners=True`` over [0, 64] m.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from unipad.geometry import VolumeGrid
from unipad.view_transforms.common import ViewTransformOutput
from unipad.view_transforms.uvtr import UVTRViewTransform


class UVTROfficialViewTransform(UVTRViewTransform):
    """UVTR lifting behind the official 1x1 input projection (``level_proj``).

    Args:
        grid: unified voxel grid.
        in_channels: channels of the FPN levels.
        out_channels: channels of ``level_proj``, of the depth net's input and of the volume.
        levels, depth_bins, num_convs, camera_reduce, near: as ``UVTRViewTransform`` (the depth net is 1x1).
    """

    def __init__(
        self,
        grid: VolumeGrid,
        in_channels: int,
        out_channels: int,
        levels: Sequence[int] | None = None,
        depth_bins: Sequence[float] = (0.0, 64.0, 1.0),
        num_convs: int = 0,
        camera_reduce: str = "sum",
        near: float = 0.1,
    ):
        super().__init__(grid, out_channels, out_channels, levels=levels, depth_bins=depth_bins, depth_kernel=1,
                         num_convs=num_convs, camera_reduce=camera_reduce, near=near)
        self.level_proj = nn.Conv2d(in_channels, out_channels, 1)  # official UVTRSSL.input_proj (mmcv Conv2d init)

    def forward(
        self, features: list[torch.Tensor], lidar2img: torch.Tensor, image_hw: tuple[int, int]
    ) -> ViewTransformOutput:
        """Args and returns as ``UVTRViewTransform.forward``: features [B, N, C_in, h_l, w_l] per level,
        lidar2img [B, N, 4, 4], image_hw (H, W) -> volume [B, C_out, Z, Y, X] and the first level's depth logits."""
        projected = [self.level_proj(f.flatten(0, 1)).unflatten(0, f.shape[:2]) for f in features]
        return super().forward(projected, lidar2img, image_hw)
