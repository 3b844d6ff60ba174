"""Rays from the LiDAR origin to LiDAR points (pre-training on data without cameras)."""
from __future__ import annotations

import torch

from unipad.geometry import VolumeGrid, inside_box
from unipad.rays.bundle import check_positive, choose, padded_bundle
from unipad.types import RayBundle, SensorBatch


class LidarOriginRays:
    """Rays from the LiDAR origin (0, 0, 0) to ``rays_per_frame`` random LiDAR points.

    Depth target: the point's range. Points outside the grid box or closer than
    ``min_range`` are not used. No colour. Returns a bundle of [B, rays_per_frame] rays.
    """

    def __init__(self, grid: VolumeGrid, rays_per_frame: int = 3072, min_range: float = 1.0):
        self.grid = grid
        self.rays_per_frame = check_positive("rays_per_frame", rays_per_frame)
        self.min_range = float(min_range)

    def __call__(self, batch: SensorBatch, generator: torch.Generator) -> RayBundle:
        pts = batch.points[:, :3]
        rng = pts.norm(dim=-1)
        usable = (rng > self.min_range) & inside_box(self.grid, pts)
        B, K = batch.batch_size, self.rays_per_frame
        idx, valid = [], []
        for b in range(B):  # B is small; the per-ray work is vectorised
            i, v = choose(usable & (batch.points_batch == b), K, generator)
            idx.append(i)
            valid.append(v)
        idx, valid = torch.stack(idx), torch.stack(valid)
        target = pts[idx]
        depth = rng[idx]
        directions = target / depth.clamp_min(1e-6)[..., None]
        origins = torch.zeros_like(target)
        return padded_bundle(origins, directions, depth, valid.clone(), valid)
