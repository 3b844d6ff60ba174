import math

import pytest
import torch

from unipad.geometry import VolumeGrid, make_lidar2img, project_points
from unipad.samplers.rays import (
    CameraOrLidarRays,
    DepthAwareRays,
    DilationRays,
    LidarOriginRays,
    RandomRays,
    full_image_rays,
    lidar_depth_image,
)
from unipad.types import SensorBatch

H, W = 24, 32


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


def test_depth_aware_only_on_lidar_pixels():
    batch = make_batch()
    rays = DepthAwareRays(rays_per_view=50, close_radius=3.0)(batch, gen())
    assert rays.shape == (1, 100)
    front, back = rays.valid[0, :50], rays.valid[0, 50:]
    assert front.all() and not back.any()  # no LiDAR point projects into the back camera
    # every ray ends exactly on a LiDAR point that is farther than 3 m
    end = rays.origins[0, :50] + rays.directions[0, :50] * rays.depth[0, :50, None]
    d = torch.cdist(end, batch.points[:, :3], compute_mode="donot_use_mm_for_euclid_dist")
    nearest = d.argmin(1)
    assert d.min(1).values.max() < 1e-4
    assert (batch.points[nearest, 0] == 10.0).all()  # the too-close point is never used
    # its colour is the pixel the point projects into
    uv, _ = project_points(end, batch.lidar2img[0, 0])
    r, c = uv[:, 1].floor().long(), uv[:, 0].floor().long()
    assert torch.allclose(rays.rgb[0, :50], batch.images[0, 0, :, r, c].T)
    # max_depth (tau) removes everything beyond it
    rays = DepthAwareRays(rays_per_view=50, max_depth=9.0)(batch, gen())
    assert not rays.valid.any()


def test_depth_aware_fill_pixels_colour_only():
    rays = DepthAwareRays(rays_per_view=40, fill_pixels=True)(make_batch(), gen())
    assert rays.valid.all()
    assert rays.has_depth[0, :40].all() and not rays.has_depth[0, 40:].any()


def test_dilation_counts_and_depth_conversion():
    batch = make_batch()
    rays = DilationRays(interval=8)(batch, gen(3))
    per_view = math.ceil(H / 8) * math.ceil(W / 8)
    assert rays.shape == (1, 2 * per_view) or rays.shape[1] <= 2 * per_view
    assert rays.valid.all() and rays.has_depth.all()
    # z-depth 10 / 6 converted to distance along the ray: the end point lies on the wall
    end = rays.origins + rays.directions * rays.depth[..., None]
    n = rays.shape[1] // 2
    assert torch.allclose(end[0, :n, 0], torch.full((n,), 10.0), atol=1e-4)
    assert torch.allclose(end[0, n:, 0], torch.full((n,), -6.0), atol=1e-4)


def test_random_rays_distinct_and_seeded():
    batch = make_batch()
    a = RandomRays(rays_per_view=64)(batch, gen(1))
    b = RandomRays(rays_per_view=64)(batch, gen(1))
    c = RandomRays(rays_per_view=64)(batch, gen(2))
    assert a.shape == (1, 128)
    assert torch.equal(a.directions, b.directions)
    assert not torch.equal(a.directions, c.directions)
    assert len(torch.unique(a.directions[0, :64], dim=0)) == 64


def test_pixel_rays_without_depth_maps_use_lidar():
    batch = make_batch(with_depth_maps=False)
    depth = lidar_depth_image(batch)
    assert (depth[0, 1] == 0).all()  # back camera sees no points
    hit = depth[0, 0] > 0
    assert hit.sum() > 50
    # the nearest point wins: the wall is at z = 10 except the pixel of the close point at 2 m
    assert set(depth[0, 0][hit].unique().tolist()) == {2.0, 10.0}
    assert int((depth[0, 0] == 2.0).sum()) == 1
    rays = RandomRays(rays_per_view=H * W)(batch, gen())
    assert int(rays.has_depth.sum()) == int(hit.sum())


def test_full_image_rays_order():
    batch = make_batch()
    rays, (h, w) = full_image_rays(batch, frame=0, camera=0, downsample=2)
    assert (h, w) == (H // 2, W // 2)
    d = rays.directions.view(h, w, 3)
    # columns go right (-y), rows go down (-z)
    assert (d[0, 1:, 1] < d[0, :-1, 1]).all() and (d[1:, 0, 2] < d[:-1, 0, 2]).all()


@pytest.mark.parametrize("cls,kw", [(RandomRays, {"rays_per_view": 0}), (DilationRays, {"interval": -1})])
def test_bad_budget(cls, kw):
    with pytest.raises(ValueError, match="expected a positive"):
        cls(**kw)


# the front wall is at x = 10 m, the back wall at x = -6 m; this box ends at x = 8 in front and holds the back
SHORT = VolumeGrid([-8, -8, -3, 8, 8, 3], [2, 2, 1.5])


def _ends(rays):
    return rays.origins + rays.directions * rays.depth[..., None]


def test_no_sampler_emits_a_depth_target_outside_the_volume():
    batch = make_batch()
    assert not DepthAwareRays(rays_per_view=50, grid=SHORT)(batch, gen()).valid.any()  # every LiDAR point is at x = 10
    lid = LidarOriginRays(SHORT, rays_per_frame=50)(batch, gen())
    assert int(lid.valid.sum()) == 1 and torch.allclose(_ends(lid)[lid.valid], torch.tensor([[2.0, 0.0, 0.0]]))
    for sampler in (RandomRays(rays_per_view=64, grid=SHORT), DilationRays(interval=4, grid=SHORT)):
        rays = sampler(batch, gen())
        n = rays.shape[1] // 2
        # front camera: the wall is beyond the box -> no depth target (colour kept); back camera: supervised
        # exactly where the wall point lies inside the box (the image corners reach beyond z = +-3)
        ends = _ends(rays)
        inside = (ends.abs() < torch.tensor([8.0, 8.0, 3.0])).all(-1)
        assert rays.valid.all() and rays.rgb is not None
        assert not rays.has_depth[0, :n].any() and rays.has_depth[0, n:].sum() > n // 3
        assert torch.equal(rays.has_depth, inside)
    # the same samplers without a grid keep the far targets (the check is the grid's doing)
    assert DepthAwareRays(rays_per_view=50)(batch, gen()).valid.any()
    # full-image visualisation rays mark targets beyond the box as having no depth
    rays, _ = full_image_rays(batch, frame=0, camera=0, grid=SHORT)
    assert not rays.has_depth.any()


def test_camera_or_lidar_rays_picks_by_calibration_and_logs_the_choice(caplog):
    grid = VolumeGrid([-16, -16, -3, 16, 16, 3], [2, 2, 1.5])
    sampler = CameraOrLidarRays(DepthAwareRays(rays_per_view=20, grid=grid), LidarOriginRays(grid, rays_per_frame=30))
    batch = make_batch()
    with caplog.at_level("INFO", logger="unipad"):
        cam = sampler(batch, gen())
        sampler(batch, gen())
    assert cam.shape == (1, 40)  # 2 cameras x 20 rays, from the camera centres
    assert torch.allclose(cam.origins[0, 0], torch.tensor([0.0, 0.0, 0.5]))
    assert [r.getMessage() for r in caplog.records].count(
        "ray sampler: camera rays through projected LiDAR points (DepthAwareRays, 2 cameras)") == 1
    lidar_only = SensorBatch(points=batch.points, points_batch=batch.points_batch, meta=[{}])
    with caplog.at_level("INFO", logger="unipad"):
        lid = sampler(lidar_only, gen())
    assert lid.shape == (1, 30) and torch.equal(lid.origins, torch.zeros(1, 30, 3))
    assert "ray sampler: rays from the LiDAR origin (the data has no camera calibration)" in caplog.text
