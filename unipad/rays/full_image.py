"""Every pixel ray of one view, for the render panels (visualisation, not training)."""
from __future__ import annotations

import torch

from unipad.geometry import VolumeGrid
from unipad.rays.pixels import rays_at_pixels
from unipad.types import RayBundle, SensorBatch


def full_image_rays(
    batch: SensorBatch, frame: int, camera: int, downsample: int = 1, grid: VolumeGrid | None = None
) -> tuple[RayBundle, tuple[int, int]]:
    """All pixel rays of one view (every ``downsample``-th pixel) for visualisation.

    Returns a RayBundle with B = 1 and R = h * w in row-major order, and (h, w). With ``grid``,
    pixels whose depth target lies outside the volume's box have ``has_depth`` False.
    """
    H, W = batch.image_hw
    rows = torch.arange(0, H, downsample, device=batch.lidar2img.device)
    cols = torch.arange(0, W, downsample, device=batch.lidar2img.device)
    rr, cc = torch.meshgrid(rows, cols, indexing="ij")
    sub = SensorBatch(
        points=batch.points[batch.points_batch == frame],
        points_batch=torch.zeros(int((batch.points_batch == frame).sum()), dtype=torch.long, device=batch.points.device),
        images=None if batch.images is None else batch.images[frame : frame + 1, camera : camera + 1],
        lidar2img=batch.lidar2img[frame : frame + 1, camera : camera + 1],
        cam2lidar=batch.cam2lidar[frame : frame + 1, camera : camera + 1],
        depth_maps=None if batch.depth_maps is None else batch.depth_maps[frame : frame + 1, camera : camera + 1],
        image_size=batch.image_hw,
        meta=batch.meta[frame : frame + 1],
    )
    shape = (1, 1, -1)
    valid = torch.ones_like(rr, dtype=torch.bool).reshape(shape)
    bundle = rays_at_pixels(sub, rr.reshape(shape), cc.reshape(shape), valid, grid)
    return bundle, (len(rows), len(cols))
