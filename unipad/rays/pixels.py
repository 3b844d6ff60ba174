"""Rays through chosen pixels of calibrated cameras, with their depth and colour targets.

Pixel positions are (u, v) = (column, row) in pixel units, (0, 0) the top-left pixel's corner;
all rays are in the LiDAR frame.
"""
from __future__ import annotations

import torch

from unipad.geometry import VolumeGrid, inside_box, lidar_depth_image
from unipad.rays.bundle import padded_bundle
from unipad.types import RayBundle, SensorBatch


def camera_frames(batch: SensorBatch) -> tuple[torch.Tensor, torch.Tensor]:
    """Camera centres [B, N, 3] and pixel->LiDAR-direction matrices [B, N, 3, 3].

    A pixel (u, v) maps to the unnormalised direction M @ (u, v, 1) in the LiDAR frame
    whose camera-z component is 1, so distance t = z_depth * |M @ (u, v, 1)|.
    """
    if batch.cam2lidar is None or batch.lidar2img is None:
        raise ValueError("rays: this ray strategy needs camera calibration (batch.cam2lidar / batch.lidar2img)")
    k4 = batch.lidar2img @ batch.cam2lidar  # camera -> image, [B, N, 4, 4]
    k_inv = torch.linalg.inv(k4[..., :3, :3])
    return batch.cam2lidar[..., :3, 3], batch.cam2lidar[..., :3, :3] @ k_inv


def pixel_rays(batch: SensorBatch, uv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Rays through pixel positions uv [B, N, M, 2] (u right, v down, pixel units).

    Returns origins [B, N, M, 3], unit directions [B, N, M, 3] and the factor [B, N, M]
    that turns camera z-depth into distance along the ray.
    """
    centres, pix2dir = camera_frames(batch)
    homo = torch.cat([uv, torch.ones_like(uv[..., :1])], dim=-1)
    d = homo @ pix2dir.transpose(-1, -2)
    norm = d.norm(dim=-1)
    return centres[:, :, None].expand_as(d), d / norm[..., None], norm


def gather_pixels(maps: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
    """maps [B, N, C, H, W], rows/cols [B, N, M] long -> [B, N, M, C]."""
    B, N, C, H, W = maps.shape
    flat = maps.reshape(B, N, C, H * W)
    lin = (rows * W + cols)[:, :, None].expand(B, N, C, rows.shape[-1])
    return flat.gather(3, lin).permute(0, 1, 3, 2)


def rays_at_pixels(
    batch: SensorBatch, rows: torch.Tensor, cols: torch.Tensor, valid: torch.Tensor, grid: VolumeGrid | None = None
) -> RayBundle:
    """Rays through the centres of pixels rows/cols [B, N, M] long (valid [B, N, M] bool).

    Depth target from ``batch.depth_maps``, else from projected LiDAR points (none where no
    point falls); with ``grid``, targets outside its box are not supervised. Colour when the
    batch has images. Returns a bundle of [B, N * M] rays, view-major.
    """
    B, N, M = rows.shape
    uv = torch.stack([cols, rows], dim=-1).to(torch.float32) + 0.5
    origins, dirs, z2t = pixel_rays(batch, uv)
    if batch.depth_maps is not None:
        depth_maps = batch.depth_maps
    else:
        depth_maps = lidar_depth_image(batch.points, batch.points_batch, batch.lidar2img, batch.image_hw)
    z = gather_pixels(depth_maps[:, :, None], rows, cols)[..., 0]
    has_depth = valid & (z > 0) & inside_box(grid, origins + dirs * (z * z2t)[..., None])
    rgb = None if batch.images is None else gather_pixels(batch.images, rows, cols)
    flat = lambda t: t.reshape(B, N * M, *t.shape[3:])  # noqa: E731
    return padded_bundle(
        flat(origins), flat(dirs), flat(z * z2t), flat(has_depth), flat(valid), None if rgb is None else flat(rgb)
    )
