import pytest
import torch

from unipad.geometry import VolumeGrid, project_points
from unipad.view_transforms.common import make_frustum, unproject_frustum
from unipad.view_transforms.lss import LSSViewTransform, voxel_pool

from .rig import H, W, rig, tiny_grid

BINS = [1.0, 6.0, 0.5]  # 1.0, 1.5, ..., 5.5 m (D = 10)
D = 10


def _one_hot_logits(B, N, h, w, k):
    logits = torch.full((B, N, D, h, w), float("-inf"), dtype=torch.float64)
    logits[:, :, k] = 0.0
    return logits


def test_frustum_unprojects_to_points_that_reproject_to_the_pixel_centres():
    l2i, _, _ = rig([(-3.0, True), (3.0, False)])
    depths = torch.tensor([1.0, 2.5], dtype=torch.float64)
    fr = make_frustum((4, 4), (H, W), depths)  # stride 2
    assert torch.allclose(fr[0, 1, 2], torch.tensor([5.0, 3.0, 1.0], dtype=torch.float64))
    pts = unproject_frustum(fr, l2i)  # [1, 2, 2, 4, 4, 3]
    uv, z = project_points(pts.reshape(1, 2, -1, 3), l2i)
    assert torch.allclose(uv, fr[..., :2].reshape(1, 1, -1, 2).expand_as(uv))
    assert torch.allclose(z, fr[..., 2].reshape(1, 1, -1).expand_as(z))


def test_voxel_pool_sums_into_containing_voxels_and_drops_outside():
    grid = tiny_grid()
    pts = torch.tensor([[[0.5, -0.5, 0.5], [0.9, -0.1, 0.1], [-1.5, 1.5, -0.5], [2.5, 0.0, 0.0]]], dtype=torch.float64)
    feats = torch.tensor([[[1.0, 2.0], [10.0, 20.0], [100.0, 200.0], [1e3, 1e3]]], dtype=torch.float64)
    vol = voxel_pool(pts, feats, grid)  # [1, 2, Z, Y, X]
    assert vol.shape == (1, 2, 2, 4, 4)
    assert torch.equal(vol[0, :, 1, 1, 2], torch.tensor([11.0, 22.0], dtype=torch.float64))
    assert torch.equal(vol[0, :, 0, 3, 0], torch.tensor([100.0, 200.0], dtype=torch.float64))
    assert vol.sum() == 333.0  # the point at x = 2.5 is outside and dropped


def test_one_hot_depth_at_one_pixel_lands_in_the_voxel_of_the_back_projected_point():
    l2i, _, _ = rig([(-3.0, True), (3.0, False)])
    vt = LSSViewTransform(tiny_grid(), 4, 3, depth_bins=BINS).double()
    h = w = 4
    ctx = torch.zeros(1, 2, 3, h, w, dtype=torch.float64)
    c = torch.tensor([1.0, -2.0, 3.5], dtype=torch.float64)
    ctx[0, 0, :, 1, 2] = c  # camera 0, pixel (row 1, col 2): centre (u, v) = (5, 3)
    vol = vt.lift_splat(_one_hot_logits(1, 2, h, w, 5), ctx, l2i, (H, W))  # bin 5 = 3.5 m
    # back-projection: x = -3 + 3.5 = 0.5, y = -(5 - 4) * 3.5 / 4 = -0.875, z = (4 - 3) * 3.5 / 4 = 0.875
    # -> voxel (iz, iy, ix) = (1, 1, 2)
    expected = torch.zeros_like(vol)
    expected[0, :, 1, 1, 2] = c
    assert torch.allclose(vol, expected, atol=1e-12)
    assert torch.allclose(vol.sum((2, 3, 4)), c[None])  # mass preserved
    # the same pixel at 5.5 m lands at x = 2.5, outside the grid: dropped
    vol_out = vt.lift_splat(_one_hot_logits(1, 2, h, w, 9), ctx, l2i, (H, W))
    assert (vol_out == 0).all()


def test_pooling_conserves_mass_when_every_frustum_point_is_inside():
    big = VolumeGrid([-10.0, -10.0, -10.0, 10.0, 10.0, 10.0], [1.0, 1.0, 2.0])
    l2i, _, _ = rig([(-3.0, True), (3.0, False)], batch=2)
    vt = LSSViewTransform(big, 4, 3, depth_bins=BINS).double()
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(2, 2, D, 4, 4, generator=g, dtype=torch.float64)
    ctx = torch.randn(2, 2, 3, 4, 4, generator=g, dtype=torch.float64)
    vol = vt.lift_splat(logits, ctx, l2i, (H, W))
    assert torch.allclose(vol.sum((2, 3, 4)), ctx.sum((1, 3, 4)))


def test_batches_are_pooled_separately():
    l2i_a, _, _ = rig([(-3.0, True), (3.0, False)])
    l2i_b, _, _ = rig([(-2.6, True), (2.2, False)])
    l2i = torch.cat([l2i_a, l2i_b])
    vt = LSSViewTransform(tiny_grid(), 4, 3, depth_bins=BINS).double().eval()
    feat = torch.randn(2, 2, 4, 4, 4, dtype=torch.float64)
    both = vt([feat], l2i, (H, W)).volume
    one = vt([feat[1:]], l2i[1:], (H, W)).volume
    assert torch.allclose(both[1:], one)
    assert not torch.allclose(both[0], both[1])


def test_forward_shapes_and_gradients_reach_features_and_depth_net():
    l2i, _, _ = rig([(-3.0, True), (3.0, False)], batch=2)
    vt = LSSViewTransform(tiny_grid(), 4, 3, depth_bins=BINS, level=1, num_convs=1)
    f0 = torch.randn(2, 2, 4, H, W)
    f1 = torch.randn(2, 2, 4, H // 2, W // 2, requires_grad=True)
    out = vt([f0, f1], l2i.float(), (H, W))
    assert out.volume.shape == (2, 3, 2, 4, 4)
    assert out.depth_logits.shape == (2, 2, D, H // 2, W // 2)
    assert torch.allclose(out.depth_bins, torch.arange(1.0, 6.0, 0.5))
    out.volume.square().sum().backward()
    assert f1.grad is not None and f1.grad.abs().sum() > 0
    for p in vt.depth_net.parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="depth_bins"):
        LSSViewTransform(tiny_grid(), 4, 3, depth_bins=[5.0, 1.0, 0.5])
    vt = LSSViewTransform(tiny_grid(), 4, 3, level=2)
    l2i, _, _ = rig([(-3.0, True)])
    with pytest.raises(ValueError, match="levels"):
        vt([torch.zeros(1, 1, 4, 4, 4)], l2i.float(), (H, W))
    with pytest.raises(ValueError, match="voxel_pool"):
        voxel_pool(torch.zeros(1, 5, 3), torch.zeros(1, 4, 2), tiny_grid())


def test_frustum_points_lie_on_the_samplers_pixel_rays():
    from unipad.rays.pixels import pixel_rays
    from unipad.types import SensorBatch

    l2i, _, c2l = rig([(-3.0, True), (3.0, False)])
    fr = make_frustum((4, 4), (H, W), torch.tensor([1.5, 4.0], dtype=torch.float64))
    pts = unproject_frustum(fr, l2i).reshape(1, 2, -1, 3)
    batch = SensorBatch(
        points=torch.zeros(1, 4), points_batch=torch.zeros(1, dtype=torch.long), lidar2img=l2i, cam2lidar=c2l
    )
    uv = fr[..., :2].reshape(1, 1, -1, 2).expand(1, 2, -1, 2)
    origins, dirs, z2t = pixel_rays(batch, uv)
    t = fr[..., 2].reshape(1, 1, -1) * z2t  # camera z-depth -> distance along the ray
    assert torch.allclose(origins + dirs * t[..., None], pts)


def test_geometry_stays_float32_under_bf16_autocast():
    """Frustum points 35-42 m out: bf16 (8-bit mantissa, 0.25 m steps there) would move some across voxel faces."""
    grid = VolumeGrid([36.0, -2.0, -1.0, 42.0, 2.0, 1.0], [1.0, 1.0, 1.0])
    l2i, _, _ = rig([(35.9, True)])  # frustum x = 36.9, 37.4, ...: 36.9 rounds to 37.0 in bf16
    vt = LSSViewTransform(grid, 4, 1, depth_bins=BINS)
    logits = torch.zeros(1, 1, D, 4, 4)  # uniform depth: every frustum point carries 1 / D
    ctx = torch.ones(1, 1, 1, 4, 4)
    ref = vt.lift_splat(logits, ctx, l2i.float(), (H, W))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        amp = vt.lift_splat(logits.bfloat16(), ctx.bfloat16(), l2i.float(), (H, W))
    assert torch.equal((amp > 0), (ref > 0))  # the same voxels receive mass
    assert torch.allclose(amp.float(), ref, rtol=1e-2, atol=1e-3)


def _outer_product_lift(vt, logits, ctx, l2i):
    """The lift as the outer product [B, N, D, h, w, C] at the unprojected frustum, pooled by ``voxel_pool``."""
    h, w = logits.shape[-2:]
    lifted = (logits.softmax(2)[:, :, :, None] * ctx[:, :, None]).permute(0, 1, 2, 4, 5, 3)
    points = unproject_frustum(make_frustum((h, w), (H, W), vt.bins.double(), vt.frustum_anchor), l2i)
    return voxel_pool(points, lifted, vt.grid)


def test_lift_splat_equals_the_outer_product_and_keeps_the_frustum_rows_per_rig():
    big = VolumeGrid([-4.0, -3.0, -2.0, 4.0, 3.0, 2.0], [1.0, 1.0, 1.0])  # most frustum points in, some out
    l2i, _, _ = rig([(-3.0, True), (3.0, False)], batch=2)
    vt = LSSViewTransform(big, 4, 3, depth_bins=BINS).double()
    g = torch.Generator().manual_seed(3)
    logits = torch.randn(2, 2, D, 4, 4, generator=g, dtype=torch.float64, requires_grad=True)
    ctx = torch.randn(2, 2, 3, 4, 4, generator=g, dtype=torch.float64, requires_grad=True)
    gout = torch.randn(2, 3, *big.shape_zyx, generator=g, dtype=torch.float64)
    results = []
    for fn in (vt.lift_splat, lambda a, b, m, _hw: _outer_product_lift(vt, a, b, m)):
        vol = fn(logits, ctx, l2i, (H, W))
        results.append((vol, *torch.autograd.grad(vol, (logits, ctx), gout)))
    assert 0 < results[1][0].abs().sum() and (results[1][0] == 0).any()
    for a, b in zip(*results):
        assert torch.allclose(a, b, rtol=1e-12, atol=1e-12)
    # the frustum rows are reused for the same cameras and rebuilt for others (here: cameras moved by 0.4 m)
    index = vt.frustum_index(l2i, (4, 4), (H, W))
    assert vt.frustum_index(l2i.clone(), (4, 4), (H, W)) is index
    moved, _, _ = rig([(-2.6, True), (3.4, False)], batch=2)
    vol = vt.lift_splat(logits, ctx, moved, (H, W))
    assert vt.frustum_index(moved, (4, 4), (H, W)) is not index
    assert torch.allclose(vol, _outer_product_lift(vt, logits, ctx, moved), rtol=1e-12, atol=1e-12)
    assert list(vt.state_dict()) == list(LSSViewTransform(big, 4, 3, depth_bins=BINS).state_dict())  # no cache
    # rows made under inference mode (validation) are not reused by a training step (autograd cannot save them)
    with torch.inference_mode():
        vt.lift_splat(logits, ctx, l2i, (H, W))  # rows rebuilt (the cache held the moved rig's)
    torch.autograd.grad(vt.lift_splat(logits, ctx, l2i, (H, W)).sum(), logits)
