"""BEVDet-style Lift-Splat view transform onto the unified voxel volume.

Lift: a depth net predicts, per pixel of one FPN level, D depth logits and C context channels;
the frustum feature at (pixel, bin k) is softmax(depth)_k * context. Splat: every frustum
point (pixel centre u, v at camera depth d_k) is un-projected with the inverse of lidar2img
to the LiDAR frame and its feature is summed into the voxel that contains it (points outside the grid
are dropped). Sum pooling conserves mass: the volume's total equals the total of the in-grid frustum
features. The pooling is ``unipad.ops.lift.splat``, which never stores the whole [B, N, D, h, w, C] outer
product (on CPU two C kernels; elsewhere torch ops over chunks of it), over the frustum points' voxel rows,
which are kept while the cameras stay the same (``frustum_index``).

The frustum has one point column per cell of the lifted feature map (cell = image size /
feature size, e.g. 32 px for stride-32 stage-4 features), at the cell's centre or, as the official
code, its top-left corner (``frustum_anchor``), and one point per depth bin. A frustum point's voxel is the
floor of (p - pc_range min) / voxel_size per axis, or, as the official code (``.int()``), its truncation toward
zero (``voxel_rounding="trunc"``): a point less than one voxel below the grid's lower bound on an axis then
lands in that axis' first voxel instead of being dropped. The depth
net is replaceable: by default a small conv-BN-ReLU-conv head; ``depth_net`` takes a builder,
e.g. ``unipad.view_transforms.aspp_depth.ASPPDepthNet`` (the paper's lifting:
``view_transform=lss_aspp``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
from torch import nn

from unipad.geometry import VolumeGrid
from unipad.ops import lift as lift_ops
from unipad.view_transforms.common import (
    FRUSTUM_ANCHORS,
    VOXEL_ROUNDINGS,
    ViewTransformOutput,
    check_inputs,
    check_levels,
    conv3d_stack,
    depth_bin_values,
    make_frustum,
    truncate_below_grid,
    unproject_frustum,
)


def voxel_pool(points: torch.Tensor, feats: torch.Tensor, grid: VolumeGrid) -> torch.Tensor:
    """Sum-splat point features into the voxels of ``grid``.

    Args:
        points: [B, ..., 3] LiDAR-frame positions, metres (any number of middle dims).
        feats: [B, ..., C] features of those points (same middle dims).
        grid: target grid.

    Returns:
        [B, C, Z, Y, X] sums of the features of the points inside each voxel (outside: dropped).
    """
    if points.shape[:-1] != feats.shape[:-1] or points.shape[-1] != 3:
        raise ValueError(
            f"voxel_pool: expected points [B, ..., 3] and feats [B, ..., C] with equal leading dims, "
            f"got {list(points.shape)} and {list(feats.shape)}"
        )
    B, C = points.shape[0], feats.shape[-1]
    index = lift_ops.voxel_index(points.reshape(B, -1, 3), grid)  # [B, P] rows of [B * Z * Y * X], -1 outside
    out = lift_ops.pool_rows(index.reshape(-1), feats.reshape(-1, C), B * math.prod(grid.shape_zyx))
    return _channels_first(out, B, grid)


def _channels_first(rows: torch.Tensor, B: int, grid: VolumeGrid) -> torch.Tensor:
    """[B * Z * Y * X, C] voxel rows -> [B, C, Z, Y, X] (contiguous)."""
    return rows.view(B, *grid.shape_zyx, rows.shape[-1]).permute(0, 4, 1, 2, 3).contiguous()


class LSSViewTransform(nn.Module):
    """Lift (softmax depth x context) at frustum points, splat-sum into the unified volume.

    Args:
        grid: unified voxel grid.
        in_channels: channels of the chosen FPN level.
        out_channels: context channels C = output volume channels.
        depth_bins: [min, max, step] camera z-depth bins in metres (frustum depths min + k * step).
        level: index of the FPN level that is lifted.
        mid_channels: width of the default depth net's 3x3 conv block (default: in_channels).
        num_convs: Conv3d k3 + BN + ReLU layers applied to the volume (0 in pre-training).
        depth_net: optional builder of the depth net, called as ``depth_net(in_channels=C_in,
            depth_channels=D, context_channels=C)``; the module maps [BN, C_in, h, w] to
            [BN, D + C, h, w] (depth logits first, then context). None: the default head.
        frustum_anchor: "centre" (default) = frustum columns at the feature cells' centres; "corner" = at
            their top-left corners (the official ``Uni3DVoxelPoolDepth`` frustum, ``arange(0, W, 32)``).
        voxel_rounding: "floor" (default) = a frustum point's voxel is floor((p - min) / size); "trunc" = its
            truncation toward zero, as the official ``Uni3DVoxelPoolDepth.coord_preparing`` (``.int()``): points
            less than one voxel below the grid's lower bound on an axis count in the first voxel of that axis.
    """

    # keys a pre-training hand-off may lack: the volume convs are new at fine-tuning (pre-training has none)
    handoff_optional_prefixes: tuple[str, ...] = ("convs.",)

    def __init__(
        self,
        grid: VolumeGrid,
        in_channels: int,
        out_channels: int,
        depth_bins: Sequence[float] = (1.0, 60.0, 0.5),
        level: int = 0,
        mid_channels: int | None = None,
        num_convs: int = 0,
        depth_net: Callable[..., nn.Module] | None = None,
        frustum_anchor: str = "centre",
        voxel_rounding: str = "floor",
    ):
        super().__init__()
        if frustum_anchor not in FRUSTUM_ANCHORS:
            raise ValueError(f"frustum_anchor={frustum_anchor!r}: expected one of {FRUSTUM_ANCHORS}")
        if voxel_rounding not in VOXEL_ROUNDINGS:
            raise ValueError(f"voxel_rounding={voxel_rounding!r}: expected one of {VOXEL_ROUNDINGS}")
        self.frustum_anchor = frustum_anchor
        self.voxel_rounding = voxel_rounding
        self.grid = grid
        self.level = int(level)
        self.out_channels = int(out_channels)
        self.register_buffer("bins", depth_bin_values(depth_bins), persistent=False)
        self.mid_channels = int(mid_channels or in_channels)
        D = self.bins.numel()
        if depth_net is None:
            self.depth_net = self._make_depth_net(in_channels, self.mid_channels, D + self.out_channels)
        else:
            self.depth_net = depth_net(in_channels=int(in_channels), depth_channels=D, context_channels=self.out_channels)
        self.convs = conv3d_stack(self.out_channels, num_convs)
        self._index_cache: tuple | None = None  # frustum_index's last (key, lidar2img, index)

    @staticmethod
    def _make_depth_net(in_channels: int, mid: int, out: int) -> nn.Module:
        return nn.Sequential(
            nn.Conv2d(in_channels, mid, 3, padding=1, bias=False),
            nn.BatchNorm2d(mid),
            nn.ReLU(inplace=True),
            nn.Conv2d(mid, out, 1),
        )

    def predict(
        self, feature: torch.Tensor, lidar2img: torch.Tensor, image_hw: tuple[int, int]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Depth logits [B, N, D, h, w] and context [B, N, C, h, w] from one level [B, N, C_in, h, w]."""
        B, N, Ci, h, w = feature.shape
        out = self.depth_net(feature.reshape(B * N, Ci, h, w))
        D = self.bins.numel()
        if out.shape[1] != D + self.out_channels:
            raise ValueError(
                f"depth_net: expected {D} depth + {self.out_channels} context channels, got {out.shape[1]}"
            )
        return out[:, :D].reshape(B, N, D, h, w), out[:, D:].reshape(B, N, -1, h, w)

    def lift_splat(
        self, depth_logits: torch.Tensor, context: torch.Tensor, lidar2img: torch.Tensor, image_hw: tuple[int, int]
    ) -> torch.Tensor:
        """Softmax depth x context at the frustum points, sum-pooled into [B, C, Z, Y, X].

        depth_logits [B, N, D, h, w], context [B, N, C, h, w], lidar2img [B, N, 4, 4]. The pooling
        (``unipad.ops.lift.splat``) never forms the whole [B, N, D, h, w, C] outer product.
        """
        B, N, D, h, w = depth_logits.shape
        prob = depth_logits.softmax(dim=2)
        index = self.frustum_index(lidar2img, (h, w), image_hw)  # [B * N, D, h * w]
        out = lift_ops.splat(prob.reshape(B * N, D, h * w), context.reshape(B * N, -1, h * w), index,
                             B * math.prod(self.grid.shape_zyx))
        return _channels_first(out, B, self.grid)

    def frustum_index(
        self, lidar2img: torch.Tensor, feature_hw: tuple[int, int], image_hw: tuple[int, int]
    ) -> torch.Tensor:
        """Voxel row of every frustum point: [B * N, D, h * w] int64 rows of the [B * Z * Y * X] volume, -1 outside.

        Fixed by the cameras: the last result is kept (not in the state dict) and reused while ``lidar2img``,
        the feature and image sizes, device, dtype and inference mode are equal (a rig without augmentation,
        validation). Inference mode is part of the key: a tensor made under it cannot be saved for a backward.
        """
        # geometry in at least float32 with autocast off: bf16 would misplace points by decimetres
        geo = torch.promote_types(lidar2img.dtype, torch.float32)
        key = (tuple(feature_hw), tuple(int(v) for v in image_hw), lidar2img.device, geo,
               torch.is_inference_mode_enabled())
        cached = self._index_cache
        if cached is not None and cached[0] == key and torch.equal(cached[1], lidar2img.to(geo)):
            return cached[2]
        B, N = lidar2img.shape[:2]
        with torch.autocast(lidar2img.device.type, enabled=False):
            frustum = make_frustum(feature_hw, image_hw, self.bins.to(device=lidar2img.device, dtype=geo),
                                   self.frustum_anchor)
            points = unproject_frustum(frustum, lidar2img.to(geo))  # [B, N, D, h, w, 3]
            if self.voxel_rounding == "trunc":
                points = truncate_below_grid(points, self.grid)
            index = lift_ops.voxel_index(points.reshape(B, -1, 3), self.grid)
        index = index.view(B * N, frustum.shape[0], -1)
        self._index_cache = (key, lidar2img.to(geo).clone(), index)
        return index

    def forward(
        self, features: list[torch.Tensor], lidar2img: torch.Tensor, image_hw: tuple[int, int]
    ) -> ViewTransformOutput:
        """Lift one FPN level into the volume.

        Args:
            features: FPN levels, each [B, N, C_in, h_l, w_l]; ``features[level]`` is used.
            lidar2img: [B, N, 4, 4] LiDAR frame -> homogeneous original-image pixels.
            image_hw: (H, W) of the original image.

        Returns:
            ViewTransformOutput(volume [B, C, Z, Y, X], depth_logits [B, N, D, h, w], depth_bins [D] metres).
        """
        check_inputs(features, lidar2img, image_hw)
        check_levels([self.level], len(features))
        feature = features[self.level]
        depth_logits, context = self.predict(feature, lidar2img, image_hw)
        vol = self.lift_splat(depth_logits, context, lidar2img.to(torch.promote_types(feature.dtype, torch.float32)), image_hw)
        return ViewTransformOutput(self.convs(vol), depth_logits, self.bins.to(feature.dtype))
