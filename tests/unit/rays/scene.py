"""The test scene of the ray-selection tests: two cameras facing a wall in front and one behind."""
import math

import torch

from unipad.geometry import VolumeGrid, make_lidar2img
from unipad.types import SensorBatch

H, W = 24, 32

# the front wall is at x = 10 m, the back wall at x = -6 m; this box ends at x = 8 in front and holds the back
SHORT = VolumeGrid([-8, -8, -3, 8, 8, 3], [2, 2, 1.5])


def _camera(yaw: float) -> torch.Tensor:
    """cam2lidar of a camera at (0, 0, 0.5) looking along yaw (OpenCV axes)."""
    c, s = math.cos(yaw), math.sin(yaw)
    fwd, right, down = torch.tensor([c, s, 0.0]), torch.tensor([s, -c, 0.0]), torch.tensor([0.0, 0, -1])
    m = torch.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2] = right, down, fwd
    m[:3, 3] = torch.tensor([0.0, 0.0, 0.5])
    return m


def make_batch(with_depth_maps=True) -> SensorBatch:
    """Two cameras facing a wall at x = 10 (front) and a wall at x = -6 (back)."""
    K = torch.tensor([[16.0, 0, W / 2], [0, 16.0, H / 2], [0, 0, 1]])
    c2l = torch.stack([_camera(0.0), _camera(math.pi)])
    l2i = make_lidar2img(K.expand(2, 3, 3), c2l)
    # LiDAR points on the front wall, plus some behind the camera plane and one too close
    ys, zs = torch.meshgrid(torch.linspace(-4, 4, 21), torch.linspace(-1.5, 2.5, 11), indexing="ij")
    front = torch.stack([torch.full_like(ys, 10.0), ys, zs], -1).reshape(-1, 3)
    close = torch.tensor([[2.0, 0.0, 0.0]])
    pts = torch.cat([front, close])
    points = torch.cat([pts, torch.ones(len(pts), 1)], 1)
    depth_maps = None
    if with_depth_maps:
        # exact z-depth of the two walls: front wall 10 m ahead, back wall 6 m behind
        depth_maps = torch.stack([torch.full((H, W), 10.0), torch.full((H, W), 6.0)])[None]
    images = torch.rand(1, 2, 3, H, W, generator=torch.Generator().manual_seed(0))
    return SensorBatch(
        points=points,
        points_batch=torch.zeros(len(points), dtype=torch.long),
        images=images,
        lidar2img=l2i[None],
        cam2lidar=c2l[None],
        depth_maps=depth_maps,
        meta=[{}],
    )


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


def ends(rays):
    """End points [B, R, 3] of the rays at their depth targets."""
    return rays.origins + rays.directions * rays.depth[..., None]
