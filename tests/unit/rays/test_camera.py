import math

import pytest
import torch

from tests.unit.rays.scene import SHORT, H, W, ends, gen, make_batch
from unipad.geometry import lidar_depth_image, project_points
from unipad.rays.camera import DepthAwareRays, DilationRays, RandomRays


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


def test_depth_aware_fill_pixels_without_images_is_refused():
    batch = make_batch()
    batch.image_size, batch.images = tuple(batch.images.shape[-2:]), None  # calibrated cameras, images not loaded
    with pytest.raises(ValueError, match=r"rays.fill_pixels=true .* no images: expected data.load_images=true"):
        DepthAwareRays(rays_per_view=40, fill_pixels=True)(batch, gen())
    assert DepthAwareRays(rays_per_view=40)(batch, gen()).rgb is None  # depth-only rays need no images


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
    depth = lidar_depth_image(batch.points, batch.points_batch, batch.lidar2img, batch.image_hw)
    assert (depth[0, 1] == 0).all()  # back camera sees no points
    hit = depth[0, 0] > 0
    assert hit.sum() > 50
    # the nearest point wins: the wall is at z = 10 except the pixel of the close point at 2 m
    assert set(depth[0, 0][hit].unique().tolist()) == {2.0, 10.0}
    assert int((depth[0, 0] == 2.0).sum()) == 1
    rays = RandomRays(rays_per_view=H * W)(batch, gen())
    assert int(rays.has_depth.sum()) == int(hit.sum())


@pytest.mark.parametrize("cls,kw", [(RandomRays, {"rays_per_view": 0}), (DilationRays, {"interval": -1})])
def test_bad_budget(cls, kw):
    with pytest.raises(ValueError, match="expected a positive"):
        cls(**kw)


def test_no_camera_strategy_emits_a_depth_target_outside_the_volume():
    batch = make_batch()
    assert not DepthAwareRays(rays_per_view=50, grid=SHORT)(batch, gen()).valid.any()  # every LiDAR point is at x = 10
    for rays_of in (RandomRays(rays_per_view=64, grid=SHORT), DilationRays(interval=4, grid=SHORT)):
        rays = rays_of(batch, gen())
        n = rays.shape[1] // 2
        # front camera: the wall is beyond the box -> no depth target (colour kept); back camera: supervised
        # exactly where the wall point lies inside the box (the image corners reach beyond z = +-3)
        inside = (ends(rays).abs() < torch.tensor([8.0, 8.0, 3.0])).all(-1)
        assert rays.valid.all() and rays.rgb is not None
        assert not rays.has_depth[0, :n].any() and rays.has_depth[0, n:].sum() > n // 3
        assert torch.equal(rays.has_depth, inside)
    # the same strategies without a grid keep the far targets (the check is the grid's doing)
    assert DepthAwareRays(rays_per_view=50)(batch, gen()).valid.any()
