import torch

from tests.unit.rays.scene import SHORT, ends, gen, make_batch
from unipad.geometry import VolumeGrid
from unipad.rays.lidar_origin import LidarOriginRays


def test_lidar_origin_rays_hit_points():
    batch = make_batch()
    grid = VolumeGrid([-16, -16, -3, 16, 16, 3], [2, 2, 1.5])
    rays = LidarOriginRays(grid, rays_per_frame=300)(batch, gen())
    assert rays.shape == (1, 300)
    n_valid = int(rays.valid.sum())
    assert n_valid == len(batch.points)  # all usable points taken, rest padded
    v = rays.valid[0]
    end = rays.origins[0, v] + rays.directions[0, v] * rays.depth[0, v, None]
    d = torch.cdist(end, batch.points[:, :3], compute_mode="donot_use_mm_for_euclid_dist").min(1).values
    assert d.max() < 1e-5
    assert torch.allclose(rays.directions.norm(dim=-1), torch.ones(1, 300))
    assert (rays.has_depth == rays.valid).all()


def test_lidar_origin_rays_never_target_a_point_outside_the_volume():
    lid = LidarOriginRays(SHORT, rays_per_frame=50)(make_batch(), gen())
    assert int(lid.valid.sum()) == 1 and torch.allclose(ends(lid)[lid.valid], torch.tensor([[2.0, 0.0, 0.0]]))
