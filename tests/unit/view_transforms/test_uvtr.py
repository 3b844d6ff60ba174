import pytest
import torch

from unipad.geometry import project_points
from unipad.view_transforms.uvtr import UVTRViewTransform

from .rig import H, W, rig, tiny_grid

BINS = [1.0, 6.0, 1.0]  # bins at 1, 2, 3, 4, 5 m


def _uvtr(C: int = 1, levels=(0,), **kw) -> UVTRViewTransform:
    vt = UVTRViewTransform(tiny_grid(), C, C, levels=levels, depth_bins=BINS, **kw).double()
    return vt


def _set_depth(vt: UVTRViewTransform, onehot_bin: int | None) -> None:
    """Uniform depth distribution (None) or a (numerically) one-hot one at ``onehot_bin``."""
    with torch.no_grad():
        vt.depth_net.weight.zero_()
        vt.depth_net.bias.zero_()
        if onehot_bin is not None:
            vt.depth_net.bias[onehot_bin] = 60.0


def _centres():
    return tiny_grid().voxel_centres(dtype=torch.float64)  # [Z, Y, X, 3]


def test_voxel_centre_projects_to_expected_pixel():
    l2i, _, _ = rig([(-3.0, True), (3.0, False)])
    p = torch.tensor([[1.5, 0.5, 0.5]], dtype=torch.float64)
    uv, z = project_points(p, l2i[0])
    # front camera at x=-3: d = 4.5, u = 4 - 4*0.5/4.5, v = 4 - 4*0.5/4.5
    assert torch.allclose(z[0, 0], torch.tensor(4.5, dtype=torch.float64))
    assert torch.allclose(uv[0, 0], torch.tensor([4 - 2 / 4.5, 4 - 2 / 4.5], dtype=torch.float64))
    # back camera at x=+3 looking -x: d = 1.5, camera x = +y -> u = 4 + 4*0.5/1.5
    assert torch.allclose(z[1, 0], torch.tensor(1.5, dtype=torch.float64))
    assert torch.allclose(uv[1, 0], torch.tensor([4 + 2 / 1.5, 4 - 2 / 1.5], dtype=torch.float64))


@pytest.mark.parametrize("stride", [1, 2])
def test_constant_and_ramp_features_sampled_at_projection(stride):
    l2i, _, _ = rig([(-3.0, True), (3.0, False)])
    vt = _uvtr(C=2)
    _set_depth(vt, None)  # uniform: every in-range voxel gets weight 1/D from each camera
    h, w = H // stride, W // stride
    feat = torch.zeros(1, 2, 2, h, w, dtype=torch.float64)
    feat[0, 0, 0] = 3.0  # channel 0: constant 3 in camera 0, 7 in camera 1
    feat[0, 1, 0] = 7.0
    ramp = (torch.arange(w, dtype=torch.float64) + 0.5) * stride  # channel 1: u of each pixel centre
    feat[0, :, 1] = ramp.view(1, 1, w)
    out = vt([feat], l2i, (H, W))
    D = 5
    assert out.volume.shape == (1, 2, 2, 4, 4)
    assert out.depth_logits.shape == (1, 2, D, h, w)
    assert torch.allclose(out.depth_bins, torch.tensor([1.0, 2, 3, 4, 5], dtype=torch.float64))

    pts = _centres().reshape(-1, 3)
    uv, z = project_points(pts, l2i[0])  # [N, M, 2], [N, M]
    u, v = uv[..., 0], uv[..., 1]
    seen = (z > 0.1) & (u >= 0) & (u < W) & (v >= 0) & (v < H) & (z >= 1.0) & (z <= 5.0)
    assert seen.any(1).all() and (~seen).any()  # the rig has both seen and unseen voxels
    seen = seen.double()
    const = (seen[0] * 3.0 + seen[1] * 7.0) / D
    assert torch.allclose(out.volume[0, 0].reshape(-1), const)
    # bilinear on a ramp is exact inside; the outer half pixel keeps the edge value (border padding)
    uc = u.clamp(stride / 2, W - stride / 2)
    ramp_expected = (seen * uc).sum(0) / D
    assert torch.allclose(out.volume[0, 1].reshape(-1), ramp_expected)


def test_voxels_behind_or_outside_every_camera_are_exactly_zero():
    l2i, _, _ = rig([(0.0, True)])  # one camera at the origin looking +x
    vt = _uvtr(C=1, camera_reduce="mean")
    _set_depth(vt, None)
    feat = torch.ones(1, 1, 1, H, W, dtype=torch.float64)
    vol = vt([feat], l2i, (H, W)).volume[0, 0]  # [Z, Y, X]
    c = _centres()
    x, y, z = c.unbind(-1)
    u, v = 4 - 4 * y / x, 4 - 4 * z / x
    seen = (x > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H) & (x >= 1.0)
    assert seen.any() and (~seen).any()
    assert (vol[~seen] == 0).all()  # exactly zero
    assert torch.allclose(vol[seen], torch.full_like(vol[seen], 1 / 5))
    assert (vol[x < 0] == 0).all()


def test_one_hot_depth_weights_only_voxels_at_that_bin_with_linear_interpolation():
    # camera at x = -3.2: voxel depths 1.7, 2.7, 3.7, 4.7 for x = -1.5, -0.5, 0.5, 1.5
    l2i, _, _ = rig([(-3.2, True)])
    vt = _uvtr(C=1)
    _set_depth(vt, 2)  # all mass on the 3 m bin
    feat = torch.ones(1, 1, 1, H, W, dtype=torch.float64)
    vol = vt([feat], l2i, (H, W)).volume[0, 0]  # [Z, Y, X]
    c = _centres()
    x, y, z = c.unbind(-1)
    d = x + 3.2
    u, v = 4 - 4 * y / d, 4 - 4 * z / d
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    expected = torch.clamp(1 - (d - 3.0).abs(), min=0) * inside  # 2.7 m -> 0.7, 3.7 m -> 0.3
    assert torch.allclose(vol, expected, atol=1e-12)
    col = vol[:, 1:3, :]  # central voxels, all inside the image
    assert torch.allclose(col[..., 1], torch.full_like(col[..., 1], 0.7))
    assert torch.allclose(col[..., 2], torch.full_like(col[..., 2], 0.3))
    assert col[..., 0].abs().max() < 1e-20 and col[..., 3].abs().max() < 1e-20  # 1.7 m / 4.7 m: off the bin


def test_levels_are_summed_and_mean_over_cameras():
    l2i, _, _ = rig([(-3.0, True), (3.0, False)])
    vt = _uvtr(C=1, levels=(0, 1), camera_reduce="mean")
    _set_depth(vt, None)
    f0 = torch.full((1, 2, 1, H, W), 2.0, dtype=torch.float64)
    f1 = torch.full((1, 2, 1, H // 2, W // 2), 5.0, dtype=torch.float64)
    vol = vt([f0, f1], l2i, (H, W)).volume[0, 0]
    nz = vol != 0
    assert nz.any()
    assert torch.allclose(vol[nz], torch.full_like(vol[nz], 7.0 / 5))  # mean of identical cameras


def test_levels_none_samples_every_level_given():
    l2i, _, _ = rig([(-3.0, True), (3.0, False)])
    torch.manual_seed(0)
    every = UVTRViewTransform(tiny_grid(), 4, 3, levels=None, depth_bins=BINS).double()
    two = UVTRViewTransform(tiny_grid(), 4, 3, levels=[0, 1], depth_bins=BINS).double()
    one = UVTRViewTransform(tiny_grid(), 4, 3, levels=[0], depth_bins=BINS).double()
    two.load_state_dict(every.state_dict())
    one.load_state_dict(every.state_dict())
    f = [torch.randn(1, 2, 4, H, W, dtype=torch.float64), torch.randn(1, 2, 4, H // 2, W // 2, dtype=torch.float64)]
    assert torch.equal(every(f, l2i, (H, W)).volume, two(f, l2i, (H, W)).volume)
    assert torch.equal(every(f[1:], l2i, (H, W)).volume, one(f[1:], l2i, (H, W)).volume)  # a one-output FPN


def test_gradients_reach_features_and_depth_net_and_convs():
    l2i, _, _ = rig([(-3.0, True), (3.0, False)], batch=2)
    vt = UVTRViewTransform(tiny_grid(), 4, 3, levels=[0, 1], depth_bins=BINS, depth_kernel=3, num_convs=1)
    f0 = torch.randn(2, 2, 4, H, W, requires_grad=True)
    f1 = torch.randn(2, 2, 4, H // 2, W // 2, requires_grad=True)
    out = vt([f0, f1], l2i.float(), (H, W))
    assert out.volume.shape == (2, 3, 2, 4, 4)
    out.volume.square().sum().backward()
    for t in (f0, f1, vt.depth_net.weight, vt.input_proj.weight, vt.convs[0].weight):
        assert t.grad is not None and t.grad.abs().sum() > 0


def test_bad_inputs_raise():
    l2i, _, _ = rig([(-3.0, True)])
    vt = _uvtr(C=1, levels=(1,))
    with pytest.raises(ValueError, match="levels"):
        vt([torch.zeros(1, 1, 1, H, W, dtype=torch.float64)], l2i, (H, W))
    with pytest.raises(ValueError, match="lidar2img"):
        vt([torch.zeros(1, 1, 1, H, W)], l2i[0], (H, W))
    with pytest.raises(ValueError, match="camera_reduce"):
        UVTRViewTransform(tiny_grid(), 1, 1, camera_reduce="max")


def test_projection_stays_in_lidar2img_dtype_under_bf16_autocast():
    from unipad.view_transforms.common import project_to_sampling_grid

    l2i, _, _ = rig([(-40.3, True)])  # points ~45-50 m from the camera: bf16 would move them by pixels
    pts = torch.tensor([[5.7, 1.3, 0.4], [10.1, -0.9, 0.2], [8.3, 0.1, -0.7]])
    ref = project_to_sampling_grid(pts, l2i.float(), (H, W), 0.1)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        amp = project_to_sampling_grid(pts, l2i.float(), (H, W), 0.1)
    for a, r in zip(amp, ref):
        assert a.dtype == r.dtype and torch.equal(a, r)
