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
both read ``P_l``, as the official model.

Two sampling geometries (``sampling_geometry``):

- ``project`` (default): the project's pixel model (unipad/view_transforms/common.py): voxel centres,
  ``align_corners=False`` (image position u at 2 u / W - 1 on every level), bin k at min + k * step, z > near.
- ``official``: ``Uni3DViewTrans.coord_preparing`` / ``feat_sampling`` (models/utils/uni3d_viewtrans.py) as
  written: the points are the voxel min corners (``meshgrid(arange(pc_min, pc_max, voxel_size))``), u / W * 2 - 1
  and v / H * 2 - 1 with (H, W) the ``img_shape`` of the batch (after ``PadMultiViewImage``: the padded size, the
  ``image_hw`` the camera branch passes), depth (z - min) / (max - min) * 2 - 1, so the D bins span [min, max]
  (bin k at min + k (max - min) / (D - 1)), a voxel is seen where z > 1e-5 and all three lie strictly inside
  (-1, 1), and features and depth are sampled with ``align_corners=True`` (zero padding; every sample is inside).
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from unipad.geometry import VolumeGrid, project_points
from unipad.view_transforms.common import ViewTransformOutput, check_inputs, check_levels
from unipad.view_transforms.uvtr import UVTRViewTransform

SAMPLING_GEOMETRIES = ("project", "official")
_EPS = 1e-5  # Uni3DViewTrans.coord_preparing: a voxel is in front of the camera where z > eps


class UVTROfficialViewTransform(UVTRViewTransform):
    """UVTR lifting behind the official 1x1 input projection (``level_proj``).

    Args:
        grid: unified voxel grid.
        in_channels: channels of the FPN levels.
        out_channels: channels of ``level_proj``, of the depth net's input and of the volume.
        levels, depth_bins, num_convs, camera_reduce, near: as ``UVTRViewTransform`` (the depth net is 1x1;
            ``near`` is unused by the official geometry, whose limit is z > 1e-5 and z inside [min, max]).
        sampling_geometry: "project" or "official" (module docstring).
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
        sampling_geometry: str = "project",
    ):
        if sampling_geometry not in SAMPLING_GEOMETRIES:
            raise ValueError(f"sampling_geometry={sampling_geometry!r}: expected one of {SAMPLING_GEOMETRIES}")
        super().__init__(grid, out_channels, out_channels, levels=levels, depth_bins=depth_bins, depth_kernel=1,
                         num_convs=num_convs, camera_reduce=camera_reduce, near=near)
        self.level_proj = nn.Conv2d(in_channels, out_channels, 1)  # official UVTRSSL.input_proj (mmcv Conv2d init)
        self.sampling_geometry = sampling_geometry
        self.depth_range = (float(depth_bins[0]), float(depth_bins[1]))
        if sampling_geometry == "official":  # the depth each bin is read at: [min, max] over the D bins
            lo, hi = self.depth_range
            D = self.bins.numel()
            self.bins = lo + (hi - lo) / (D - 1) * torch.arange(D, dtype=torch.float64).float()

    def forward(
        self, features: list[torch.Tensor], lidar2img: torch.Tensor, image_hw: tuple[int, int]
    ) -> ViewTransformOutput:
        """Args and returns as ``UVTRViewTransform.forward``: features [B, N, C_in, h_l, w_l] per level,
        lidar2img [B, N, 4, 4], image_hw (H, W) the (padded) image size -> volume [B, C_out, Z, Y, X], the first
        level's depth logits [B, N, D, h, w] and the bins' depths [D]."""
        projected = [self.level_proj(f.flatten(0, 1)).unflatten(0, f.shape[:2]) for f in features]
        if self.sampling_geometry == "project":
            return super().forward(projected, lidar2img, image_hw)
        return self._official_forward(projected, lidar2img, image_hw)

    def min_corners(self, dtype=torch.float32, device=None) -> torch.Tensor:
        """[Z*Y*X, 3] (x, y, z) metres: pc_min + i * voxel_size (official ``arange``), in the volume's order."""
        axes = [lo + torch.arange(n, dtype=dtype, device=device) * s
                for lo, n, s in zip(self.grid.pc_range[:3], self.grid.shape_xyz, self.grid.voxel_size)]
        zz, yy, xx = torch.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
        return torch.stack([xx, yy, zz], dim=-1).reshape(-1, 3)

    def _official_forward(
        self, projected: list[torch.Tensor], lidar2img: torch.Tensor, image_hw: tuple[int, int]
    ) -> ViewTransformOutput:
        """``Uni3DViewTrans`` (one sweep, sweep_sum) on the projected levels [B, N, C, h_l, w_l]."""
        check_inputs(projected, lidar2img, image_hw)
        levels = check_levels(range(len(projected)) if self.levels is None else self.levels, len(projected))
        B, N = lidar2img.shape[:2]
        Z, Y, X = self.grid.shape_zyx
        dtype = projected[levels[0]].dtype
        # uv = xy / max(z, 1e-6), official max(z, 1e-5): the same wherever z > 1e-5, the only points kept
        uv, z = project_points(self.min_corners(dtype, lidar2img.device), lidar2img.to(dtype))  # [B, N, M, 2], [B, N, M]
        H, W = image_hw
        lo, hi = self.depth_range
        norm = torch.stack([uv[..., 0] / W, uv[..., 1] / H, (z - lo) / (hi - lo)], dim=-1) * 2 - 1  # [B, N, M, 3]
        valid = (z > _EPS) & (norm > -1.0).all(-1) & (norm < 1.0).all(-1)                          # [B, N, M]
        norm = torch.where(valid[..., None], norm, torch.full_like(norm, -2.0))  # finite where masked out
        M = norm.shape[2]
        grid3d = norm.reshape(B * N, 1, M, 1, 3)
        first_logits, acc = None, None
        for lv in levels:
            _, _, C, h, w = projected[lv].shape
            flat = projected[lv].reshape(B * N, C, h, w)
            logits = self.depth_net(flat)                                                   # [BN, D, h, w]
            if first_logits is None:
                first_logits = logits.view(B, N, -1, h, w)
            w_depth = F.grid_sample(logits.softmax(dim=1)[:, None], grid3d, align_corners=True)  # [BN, 1, 1, M, 1]
            sampled = F.grid_sample(flat, grid3d[:, 0, :, :, :2], align_corners=True)       # [BN, C, M, 1]
            term = sampled[..., 0] * w_depth.view(B * N, 1, M)
            acc = term if acc is None else acc + term
        vol = (acc.view(B, N, -1, M) * valid[:, :, None].to(dtype)).sum(dim=1)              # [B, C, M]
        if self.camera_reduce == "mean":
            vol = vol / valid.sum(dim=1).clamp_min(1).to(dtype)[:, None]
        vol = self.convs(vol.view(B, -1, Z, Y, X))
        return ViewTransformOutput(vol, first_logits, self.bins.to(device=vol.device, dtype=dtype))
