from tests.unit.rays.scene import SHORT, H, W, make_batch
from unipad.rays.full_image import full_image_rays


def test_full_image_rays_order():
    batch = make_batch()
    rays, (h, w) = full_image_rays(batch, frame=0, camera=0, downsample=2)
    assert (h, w) == (H // 2, W // 2)
    d = rays.directions.view(h, w, 3)
    # columns go right (-y), rows go down (-z)
    assert (d[0, 1:, 1] < d[0, :-1, 1]).all() and (d[1:, 0, 2] < d[:-1, 0, 2]).all()


def test_full_image_rays_mark_targets_beyond_the_box_as_having_no_depth():
    rays, _ = full_image_rays(make_batch(), frame=0, camera=0, grid=SHORT)
    assert not rays.has_depth.any()
