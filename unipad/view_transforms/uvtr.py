"""UVTR-style view transform: sample image features at projected voxel centres, scaled by depth.

For every voxel centre p, camera n and FPN level l (the paper's voxel-space lifting):
    V(p) = sum_n sum_l  F_l,n(u, v) * P_l,n(u, v, z)
where (u, v, z) = lidar2img_n p, F is bilinearly sampled (``grid_sample``, align_corners=False,
border padding so the outer half pixel keeps the edge value; points outside the image are masked) and P is the per-pixel softmax depth distribution over D bins sampled
trilinearly: bilinear in the image and linear between the two nearest bin depths. Voxels with
z <= near, outside the image, or with z outside [first bin, last bin] get zero from that camera;
cameras are combined by a sum (default, as the official code) or a mean over the cameras that
see the voxel.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from unipad.geometry import VolumeGrid
from unipad.ops.border_sample import sample_border
from unipad.view_transforms.common import (
    ViewTransformOutput,
    check_inputs,
    check_levels,
    conv3d_stack,
    depth_bin_values,
    project_to_sampling_grid,
)


class UVTRViewTransform(nn.Module):
    """Voxel-centre projection + depth-scaled feature sampling into the unified volume.

    Args:
        grid: unified voxel grid.
        in_channels: channels of the FPN levels (all levels must share it).
        out_channels: channels of the output volume; a 1x1 Conv2d projects the image features
            when it differs from ``in_channels`` (identity otherwise).
        levels: indices of the FPN levels to sample and sum; None = every level given.
        depth_bins: [min, max, step] camera z-depth bins in metres.
        depth_kernel: kernel size of the depth conv (1 or 3), shared by all levels.
        num_convs: Conv3d k3 + BN + ReLU layers applied to the volume (0 in pre-training).
        camera_reduce: "sum" over cameras, or "mean" over the cameras that see each voxel.
        near: minimum camera depth (metres) for a voxel to count as seen.
    """

    # keys a pre-training hand-off may lack: the volume convs are new at fine-tuning (pre-training has none)
    handoff_optional_prefixes: tuple[str, ...] = ("convs.",)

    def __init__(
        self,
        grid: VolumeGrid,
        in_channels: int,
        out_channels: int,
        levels: Sequence[int] | None = (0,),
        depth_bins: Sequence[float] = (1.0, 60.0, 1.0),
        depth_kernel: int = 1,
        num_convs: int = 0,
        camera_reduce: str = "sum",
        near: float = 0.1,
    ):
        super().__init__()
        if depth_kernel not in (1, 3):
            raise ValueError(f"depth_kernel={depth_kernel}: expected 1 or 3")
        if camera_reduce not in ("sum", "mean"):
            raise ValueError(f"camera_reduce={camera_reduce!r}: expected 'sum' or 'mean'")
        if levels is not None and len(levels) == 0:
            raise ValueError("levels: expected at least one FPN level index (or null for all)")
        self.grid = grid
        self.levels = None if levels is None else [int(lv) for lv in levels]
        self.camera_reduce = camera_reduce
        self.near = float(near)
        self.register_buffer("bins", depth_bin_values(depth_bins), persistent=False)
        self.depth_step = float(depth_bins[2])
        D = self.bins.numel()
        self.depth_net = nn.Conv2d(in_channels, D, depth_kernel, padding=depth_kernel // 2)
        self.input_proj = nn.Conv2d(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()
        self.convs = conv3d_stack(out_channels, num_convs)

    def forward(
        self, features: list[torch.Tensor], lidar2img: torch.Tensor, image_hw: tuple[int, int]
    ) -> ViewTransformOutput:
        """Lift multi-view FPN features into the volume.

        Args:
            features: FPN levels, each [B, N, C_in, h_l, w_l] covering the whole image.
            lidar2img: [B, N, 4, 4] LiDAR frame -> homogeneous original-image pixels.
            image_hw: (H, W) of the original image.

        Returns:
            ViewTransformOutput with volume [B, C_out, Z, Y, X], depth_logits [B, N, D, h, w]
            of the first level in ``levels`` and depth_bins [D] metres.
        """
        check_inputs(features, lidar2img, image_hw)
        levels = check_levels(range(len(features)) if self.levels is None else self.levels, len(features))
        B, N = lidar2img.shape[:2]
        Z, Y, X = self.grid.shape_zyx
        dtype = features[levels[0]].dtype
        centres = self.grid.voxel_centres(dtype=dtype, device=lidar2img.device).reshape(-1, 3)  # [M, 3]
        M = centres.shape[0]
        grid2d, z, valid = project_to_sampling_grid(centres, lidar2img.to(dtype), image_hw, self.near)
        bins = self.bins.to(device=z.device, dtype=dtype)
        D = bins.numel()
        # continuous bin index of every voxel depth; outside [0, D-1] the voxel gets no weight
        k = (z - bins[0]) / self.depth_step
        valid = valid & (k >= 0) & (k <= D - 1)
        # grid_sample(align_corners=False) puts bin k's centre at normalised (2k + 1) / D - 1
        kn = torch.where(valid, (2.0 * k + 1.0) / D - 1.0, torch.full_like(k, -2.0))
        grid3d = torch.cat([grid2d, kn[..., None]], dim=-1).reshape(B * N, 1, 1, M, 3)
        grid2d = grid2d.reshape(B * N, M, 2)

        first_logits = None
        acc = None
        for lv in levels:
            feat = features[lv]
            _, _, C, h, w = feat.shape
            flat = feat.reshape(B * N, C, h, w)
            logits = self.depth_net(flat)  # [BN, D, h, w]
            if first_logits is None:
                first_logits = logits.view(B, N, D, h, w)
            prob = logits.softmax(dim=1)
            # trilinear: bilinear in (u, v), linear between depth bins
            w_depth = F.grid_sample(prob[:, None], grid3d, mode="bilinear", padding_mode="border", align_corners=False)
            w_depth = w_depth.view(B * N, 1, M)
            sampled = sample_border(self.input_proj(flat), grid2d)  # [BN, C, M]: grid_sample with a faster backward
            term = sampled * w_depth
            acc = term if acc is None else acc + term
        acc = acc.view(B, N, -1, M) * valid[:, :, None].to(dtype)
        vol = acc.sum(dim=1)  # [B, C, M]
        if self.camera_reduce == "mean":
            seen = valid.sum(dim=1).clamp_min(1).to(dtype)  # [B, M]
            vol = vol / seen[:, None]
        vol = self.convs(vol.view(B, -1, Z, Y, X))
        return ViewTransformOutput(vol, first_logits, bins)
