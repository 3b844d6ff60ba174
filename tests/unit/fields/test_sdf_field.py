"""SDF field: fast (fused kernel, analytic normals) == reference (autograd) in float64."""
import pytest
import torch

from unipad.fields.sdf_field import SDFField
from unipad.geometry import VolumeGrid
from unipad.ops import fused_mlp
from unipad.types import VoxelVolume

D = torch.float64
GRID = VolumeGrid([-4.0, -3.0, -2.0, 4.0, 3.0, 2.0], [1.0, 1.0, 2.0])


def _pair(c=5, sdf_layers=6, geo=4, rgb_layers=4, beta=10.0, width=8):
    torch.manual_seed(0)
    fast = SDFField(c, sdf_layers, width, geo, rgb_layers, width, softplus_beta=beta, lookup="fast").double()
    ref = SDFField(c, sdf_layers, width, geo, rgb_layers, width, softplus_beta=beta, lookup="reference").double()
    ref.load_state_dict(fast.state_dict())
    return fast, ref


def _inputs(c=5, b=2, r=4, s=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    feat = torch.randn(b, c, *GRID.shape_zyx, dtype=D, generator=g).requires_grad_()
    pts = (torch.rand(b, r, s, 3, dtype=D, generator=g) * 2 - 1) * torch.tensor([4.6, 3.6, 2.6], dtype=D)
    dirs = torch.nn.functional.normalize(torch.randn(b, r, 3, dtype=D, generator=g), dim=-1)
    return feat, pts, dirs


def _loss(out, s):
    loss = (out.sdf * torch.linspace(-1, 1, s, dtype=D)).sum()
    if out.gradients is not None:
        loss = loss + 0.3 * (out.gradients**2).sum() + (out.gradients * torch.tensor([1.0, -2.0, 0.5], dtype=D)).sum()
    if out.rgb is not None:
        loss = loss + (out.rgb * torch.tensor([1.0, -2.0, 3.0], dtype=D)).sum()
    return loss


CONFIGS = [
    dict(sdf_layers=6, geo=4, rgb_layers=4),  # the paper's depths (narrow widths for speed)
    dict(sdf_layers=1, geo=0, rgb_layers=1),  # no hidden layers at all
    dict(sdf_layers=2, geo=3, rgb_layers=2),
    dict(sdf_layers=3, geo=2, rgb_layers=2, beta=100.0),  # nn.Softplus' linear regime (beta z > 20) is hit
]


@pytest.mark.parametrize("cfg", CONFIGS)
@pytest.mark.parametrize("mode", ["sdf", "gradients", "rgb"])
def test_fast_equals_reference(cfg, mode, monkeypatch):
    monkeypatch.setattr(fused_mlp, "CHUNK_ROWS", 7)  # exercise the blocked kernel (48 rows -> 7 blocks)
    fast, ref = _pair(**cfg)
    feat, pts, dirs = _inputs()
    need_g, need_rgb = mode != "sdf", mode == "rgb"
    outs, grads = [], []
    for field in (fast, ref):
        out = field(VoxelVolume(feat, GRID), pts, dirs, need_gradients=need_g, need_rgb=need_rgb)
        params = [feat, *field.parameters()]
        g = torch.autograd.grad(_loss(out, pts.shape[2]), params, allow_unused=True)
        outs.append(out)
        grads.append([torch.zeros_like(p) if gi is None else gi for p, gi in zip(params, g)])
    a, b = outs
    torch.testing.assert_close(a.sdf, b.sdf, rtol=0, atol=1e-12)
    assert (a.gradients is None) == (not need_g) and (a.rgb is None) == (not need_rgb)
    if need_g:
        torch.testing.assert_close(a.gradients, b.gradients, rtol=0, atol=1e-10)
    if need_rgb:
        torch.testing.assert_close(a.rgb, b.rgb, rtol=0, atol=1e-12)
    for (name, _), ga, gb in zip([("volume", None), *fast.named_parameters()], *grads):
        scale = gb.abs().max().clamp_min(1.0)
        assert (ga - gb).abs().max() <= 1e-10 * scale, name


def test_gradients_match_finite_differences():
    fast, _ = _pair(beta=5.0)
    feat, pts, _ = _inputs()
    feat = feat.detach()
    vol = VoxelVolume(feat, GRID)
    out = fast(vol, pts, need_gradients=True)
    eps = 1e-6
    scale = GRID.scene_scale
    fd = []
    for a in range(3):
        d = torch.zeros(3, dtype=D)
        d[a] = eps / scale  # a step of eps in the normalised frame
        fd.append((fast(vol, pts + d).sdf - fast(vol, pts - d).sdf) / (2 * eps))
    torch.testing.assert_close(out.gradients, torch.stack(fd, -1), rtol=1e-6, atol=1e-7)


def test_no_gradient_work_when_not_needed(monkeypatch):
    calls = []
    from unipad.ops import trilinear

    orig = trilinear.Corners.dw_rows
    monkeypatch.setattr(trilinear.Corners, "dw_rows", lambda self, sl: calls.append(sl) or orig(self, sl))
    orig_dw = trilinear.Corners.dw.fget  # the compiled head takes the whole-lookup derivative
    monkeypatch.setattr(trilinear.Corners, "dw", property(lambda self: calls.append("dw") or orig_dw(self)))
    fast, _ = _pair()
    feat, pts, dirs = _inputs()
    out = fast(VoxelVolume(feat, GRID), pts, dirs)
    assert out.gradients is None and out.rgb is None
    out.sdf.sum().backward()
    assert calls == []  # no lookup Jacobian was built, forward or backward
    fast(VoxelVolume(feat, GRID), pts, dirs, need_gradients=True)
    assert calls


@pytest.mark.parametrize("lookup", ["fast", "reference"])
def test_inference_without_autograd(lookup):
    fast, ref = _pair()
    field = fast if lookup == "fast" else ref
    feat, pts, dirs = _inputs()
    with torch.no_grad():
        out = field(VoxelVolume(feat, GRID), pts, dirs, need_rgb=True)
    assert out.rgb.shape == (2, 4, 6, 3) and out.gradients.shape == (2, 4, 6, 3)
    assert not out.sdf.requires_grad and not out.rgb.requires_grad
    with_grad = field(VoxelVolume(feat, GRID), pts, dirs, need_rgb=True)
    torch.testing.assert_close(out.rgb, with_grad.rgb.detach())


def test_float32_fast_close_to_reference():
    torch.manual_seed(0)
    fast = SDFField(lookup="fast")
    ref = SDFField(lookup="reference")
    ref.load_state_dict(fast.state_dict())
    g = VolumeGrid([-8.0, -8.0, -2.0, 8.0, 8.0, 2.0], [1.0, 1.0, 1.0])
    feat = torch.randn(1, 32, *g.shape_zyx)
    pts = (torch.rand(1, 64, 10, 3) * 2 - 1) * torch.tensor([8.0, 8.0, 2.0])
    dirs = torch.nn.functional.normalize(torch.randn(1, 64, 3), dim=-1)
    a = fast(VoxelVolume(feat, g), pts, dirs, need_rgb=True)
    b = ref(VoxelVolume(feat, g), pts, dirs, need_rgb=True)
    torch.testing.assert_close(a.sdf, b.sdf, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(a.gradients, b.gradients, rtol=1e-3, atol=1e-3)
    torch.testing.assert_close(a.rgb, b.rgb, rtol=1e-4, atol=1e-5)


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="lookup"):
        SDFField(lookup="grid_sample")
    with pytest.raises(ValueError, match="sdf_layers"):
        SDFField(sdf_layers=0)
    fast, _ = _pair()
    feat, pts, dirs = _inputs()
    with pytest.raises(ValueError, match="view_dirs"):
        fast(VoxelVolume(feat, GRID), pts, None, need_rgb=True)
    with pytest.raises(ValueError, match="points"):
        fast(VoxelVolume(feat, GRID), pts[..., :2])
    with pytest.raises(ValueError, match="channels|features"):
        fast(VoxelVolume(feat[:, :3], GRID), pts)
