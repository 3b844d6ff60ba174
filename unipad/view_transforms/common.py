"""Shared pieces of the camera view transforms (image features -> unified voxel volume).

Conventions (see ``unipad.geometry``): ``lidar2img`` [B, N, 4, 4] maps LiDAR-frame points to
homogeneous pixels (u*z, v*z, z, 1) of the ORIGINAL image; pixel (r, c) covers
[c, c+1) x [r, r+1), so its centre is (c + 0.5, r + 0.5). An FPN level of size (h, w)
has stride (H / h, W / w) and its pixel (i, j) covers image pixels
[j*sw, (j+1)*sw) x [i*sh, (i+1)*sh). With ``F.grid_sample(align_corners=False)`` the
normalised coordinate of image position u is therefore 2 u / W - 1 at every level.
Volumes are [B, C, Z, Y, X]; "depth" here is camera z-depth in metres.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import nn

from unipad.geometry import VolumeGrid, project_points
from unipad.ops.dense_conv import Conv3d


@dataclass
class ViewTransformOutput:
    """What a view transform returns.

    Attributes:
        volume: [B, C_out, Z, Y, X] features on the unified grid.
        depth_logits: [B, N, D, h, w] per-pixel depth logits (softmax over D), or None.
        depth_bins: [D] camera z-depth of each bin in metres, or None.
    """

    volume: torch.Tensor
    depth_logits: torch.Tensor | None = None
    depth_bins: torch.Tensor | None = None


def depth_bin_values(depth_bins: Sequence[float]) -> torch.Tensor:
    """[min, max, step] metres -> bin depths [D] = min + k * step, k = 0..D-1 (like ``arange``).

    D = round((max - min) / step); e.g. [1, 60, 1] gives 1, 2, ..., 59 m.
    """
    if len(depth_bins) != 3:
        raise ValueError(f"depth_bins={list(depth_bins)}: expected [min, max, step] in metres")
    lo, hi, step = (float(v) for v in depth_bins)
    if step <= 0 or hi <= lo or lo < 0:
        raise ValueError(f"depth_bins={list(depth_bins)}: expected 0 <= min < max and step > 0")
    n = round((hi - lo) / step)
    if n < 2:
        raise ValueError(f"depth_bins={list(depth_bins)}: expected at least 2 bins, got {n}")
    return lo + step * torch.arange(n, dtype=torch.float64).float()


def check_inputs(features: list[torch.Tensor], lidar2img: torch.Tensor, image_hw: tuple[int, int]) -> None:
    """Validate the common forward arguments (one-line ValueErrors)."""
    if not isinstance(features, (list, tuple)) or len(features) == 0:
        raise ValueError("features: expected a non-empty list of FPN levels [B, N, C, h, w]")
    if lidar2img.dim() != 4 or lidar2img.shape[-2:] != (4, 4):
        raise ValueError(f"lidar2img: expected [B, N, 4, 4], got {list(lidar2img.shape)}")
    if len(image_hw) != 2 or min(image_hw) <= 0:
        raise ValueError(f"image_hw={image_hw}: expected (H, W) of the original image")
    for i, f in enumerate(features):
        if f.dim() != 5 or tuple(f.shape[:2]) != tuple(lidar2img.shape[:2]):
            raise ValueError(
                f"features[{i}]: expected [B, N, C, h, w] with (B, N) = {tuple(lidar2img.shape[:2])}, got {list(f.shape)}"
            )


def check_levels(levels: Sequence[int], num_levels: int) -> list[int]:
    """Validate level indices against the number of FPN levels given."""
    for lv in levels:
        if not 0 <= lv < num_levels:
            raise ValueError(f"levels: level {lv} does not exist; features has {num_levels} levels")
    return list(levels)


def project_to_sampling_grid(
    points: torch.Tensor, lidar2img: torch.Tensor, image_hw: tuple[int, int], near: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Project LiDAR points into every camera as ``grid_sample`` coordinates.

    Args:
        points: [M, 3] LiDAR frame, metres (e.g. flattened voxel centres).
        lidar2img: [B, N, 4, 4].
        image_hw: (H, W) of the original image.
        near: points with camera depth z <= near are invalid.

    Returns:
        grid: [B, N, M, 2] normalised (x, y) for ``F.grid_sample(align_corners=False)``,
            valid for any FPN level that covers the whole image.
        z: [B, N, M] camera depth in metres.
        valid: [B, N, M] bool, z > near and the point falls inside the image.
    """
    H, W = image_hw
    uv, z = project_points(points, lidar2img)  # fp32 with autocast off (bf16 would shift far points)
    u, v = uv[..., 0], uv[..., 1]
    valid = (z > near) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    grid = torch.stack([2.0 * u / W - 1.0, 2.0 * v / H - 1.0], dim=-1)
    # keep invalid entries finite so grid_sample stays NaN-free (they are masked anyway)
    grid = torch.where(valid[..., None], grid, torch.full_like(grid, -2.0))
    return grid, z, valid


FRUSTUM_ANCHORS = ("centre", "corner")


def make_frustum(
    feature_hw: tuple[int, int], image_hw: tuple[int, int], depths: torch.Tensor, anchor: str = "centre"
) -> torch.Tensor:
    """Frustum points (u, v, d) [D, h, w, 3] at the cells of a feature level x depth bins.

    u, v are original-image pixel coordinates of each feature cell: its centre ((j + 0.5) * stride,
    ``anchor="centre"``) or its top-left corner (j * stride, ``anchor="corner"``: the official frustum,
    ``arange(0, W, stride)``); d is camera z-depth in metres.
    """
    if anchor not in FRUSTUM_ANCHORS:
        raise ValueError(f"frustum_anchor={anchor!r}: expected one of {FRUSTUM_ANCHORS}")
    h, w = feature_hw
    H, W = image_hw
    dev, dt = depths.device, depths.dtype
    offset = 0.5 if anchor == "centre" else 0.0
    u = (torch.arange(w, device=dev, dtype=dt) + offset) * (W / w)
    v = (torch.arange(h, device=dev, dtype=dt) + offset) * (H / h)
    D = depths.shape[0]
    uu = u.view(1, 1, w).expand(D, h, w)
    vv = v.view(1, h, 1).expand(D, h, w)
    dd = depths.view(D, 1, 1).expand(D, h, w)
    return torch.stack([uu, vv, dd], dim=-1)


VOXEL_ROUNDINGS = ("floor", "trunc")


def truncate_below_grid(points: torch.Tensor, grid: VolumeGrid) -> torch.Tensor:
    """Points [..., 3] (metres) less than one voxel below the grid's lower bound on an axis moved onto that bound.

    The floor-based voxel index (``unipad.ops.lift.voxel_index``) of the result is the official truncating index
    ``((p - min) / size).int()`` (``Uni3DVoxelPoolDepth.coord_preparing``): t = (p - min) / size in (-1, 0)
    truncates to 0, where floor gives -1 (outside). Every other point is returned unchanged.
    """
    lower = points.new_tensor(grid.pc_range[:3])
    t = (points - lower) / points.new_tensor(grid.voxel_size)
    return torch.where((t > -1.0) & (t < 0.0), lower.expand_as(points), points)


def unproject_frustum(frustum: torch.Tensor, lidar2img: torch.Tensor) -> torch.Tensor:
    """Frustum (u, v, d) [D, h, w, 3] -> LiDAR-frame points [B, N, D, h, w, 3] via inverse lidar2img."""
    u, v, d = frustum.unbind(-1)
    homo = torch.stack([u * d, v * d, d, torch.ones_like(d)], dim=-1)  # [D, h, w, 4]
    img2lidar = torch.linalg.inv(lidar2img)  # [B, N, 4, 4]
    B, N = lidar2img.shape[:2]
    pts = homo.reshape(1, 1, -1, 4).to(lidar2img.dtype) @ img2lidar.transpose(-1, -2)  # [B, N, Dhw, 4]
    return pts[..., :3].reshape(B, N, *frustum.shape[:3], 3)


def conv3d_stack(channels: int, num_convs: int) -> nn.Module:
    """``num_convs`` x (Conv3d k3 + BatchNorm3d + ReLU) at constant width; Identity for 0."""
    if num_convs < 0:
        raise ValueError(f"num_convs={num_convs}: expected >= 0")
    layers: list[nn.Module] = []
    for _ in range(num_convs):
        layers += [
            Conv3d(channels, channels, 3, padding=1, bias=False),
            nn.BatchNorm3d(channels),
            nn.ReLU(inplace=True),
        ]
    return nn.Sequential(*layers) if layers else nn.Identity()
