"""A hand-built tiny camera rig for the view-transform tests (float64).

Grid: x, y in [-2, 2], z in [-1, 1], 1 m voxels -> (Z, Y, X) = (2, 4, 4).
Cameras are OpenCV pinholes (x right, y down, z forward) on the x axis, looking along +x
("front", at x = front_x) or -x ("back", at x = back_x); image 8 x 8, f = 4, c = (4, 4).
A LiDAR point (x, y, z) seen by the front camera has depth d = x - front_x and pixel
u = 4 - 4 y / d, v = 4 - 4 z / d.
"""

from __future__ import annotations

import torch

from unipad.geometry import VolumeGrid, make_lidar2img

H = W = 8
F_PX = 4.0


def tiny_grid() -> VolumeGrid:
    return VolumeGrid([-2.0, -2.0, -1.0, 2.0, 2.0, 1.0], [1.0, 1.0, 1.0])


def intrinsics() -> torch.Tensor:
    return torch.tensor([[F_PX, 0.0, W / 2], [0.0, F_PX, H / 2], [0.0, 0.0, 1.0]], dtype=torch.float64)


def cam2lidar(position_x: float, forward: bool) -> torch.Tensor:
    """Camera on the x axis looking along +x (forward) or -x."""
    m = torch.eye(4, dtype=torch.float64)
    if forward:  # columns: camera x, y, z axes in the LiDAR frame
        m[:3, :3] = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]], dtype=torch.float64)
    else:
        m[:3, :3] = torch.tensor([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]], dtype=torch.float64)
    m[0, 3] = position_x
    return m


def rig(cameras: list[tuple[float, bool]], batch: int = 1) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(lidar2img [B, N, 4, 4], intrinsics [B, N, 3, 3], cam2lidar [B, N, 4, 4]) for the given cameras."""
    c2l = torch.stack([cam2lidar(x, f) for x, f in cameras])[None].expand(batch, -1, -1, -1)
    k = intrinsics().expand(batch, len(cameras), 3, 3)
    return make_lidar2img(k, c2l), k, c2l
