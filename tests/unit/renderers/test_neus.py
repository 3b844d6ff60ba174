"""NeuS rendering: known answers on analytic SDFs (pure render function) and the module."""
import math

import pytest
import torch

from tests.unit.renderers.helpers import module_inputs, render
from unipad.fields.sdf_field import SDFField
from unipad.geometry import VolumeGrid
from unipad.renderers.compositing import (
    neus_alpha_cos,
    neus_alpha_sdf_diff,
    weights_from_alpha,
    weights_from_log_one_minus_alpha,
)
from unipad.renderers.neus import NeuSRenderer, render_neus
from unipad.types import FieldOutput, VoxelVolume

D = torch.float64
GRID = VolumeGrid([-10.0, -10.0, -3.0, 10.0, 10.0, 3.0], [1.0, 1.0, 1.0])
SCALE = GRID.scene_scale  # 0.1: SDFs below are in normalised units (metres * SCALE)
N_SAMPLES = 32


def _rays(n=24, seed=0):
    """Rays from near the origin, mostly along +x, slightly spread."""
    g = torch.Generator().manual_seed(seed)
    o = (torch.rand(1, n, 3, dtype=D, generator=g) - 0.5) * 0.4
    d = torch.nn.functional.normalize(
        torch.tensor([1.0, 0.0, 0.0], dtype=D) + 0.25 * (torch.rand(1, n, 3, dtype=D, generator=g) - 0.5), dim=-1
    )
    return o, d


def plane_field(x0: float):
    """Wall x = x0 facing the origin: sdf = (x0 - x) in normalised units, gradient (-1, 0, 0)."""

    def fn(p, dirs, need_grad, need_rgb):
        sdf = (x0 - p[..., 0]) * SCALE
        grad = torch.tensor([-1.0, 0.0, 0.0], dtype=p.dtype).expand(p.shape) if need_grad else None
        rgb = torch.sigmoid(p) if need_rgb else None  # any smooth colour field
        return FieldOutput(sdf=sdf, rgb=rgb, gradients=grad)

    return fn


def sphere_field(centre, radius: float):
    c = torch.tensor(centre, dtype=D)

    def fn(p, dirs, need_grad, need_rgb):
        v = p - c
        r = v.norm(dim=-1)
        return FieldOutput(sdf=(r - radius) * SCALE, gradients=v / r[..., None] if need_grad else None)

    return fn


def _interval_bound(o, d):
    """Width of one stratified interval per ray: importance samples only refine it."""
    t0, t1 = GRID.ray_clip(o, d)
    return (t1 - t0.clamp_min(1.0)) / N_SAMPLES


def _render(field, o, d, alpha="sdf_diff", inv_s=1e4, **kw):
    return render(render_neus, field, GRID, o, d, inv_s, n_samples=N_SAMPLES, n_importance=16, alpha=alpha, **kw)


@pytest.mark.parametrize("alpha", ["sdf_diff", "cos"])
def test_plane_depth_known_answer(alpha):
    """With s >> 1 / (SDF step per interval) all weight sits in the interval that crosses the
    surface, so depth = its midpoint: |depth - t*| <= half that interval (<= half a stratified
    interval), plus a transition of a few / s normalised units (1e-3 m here)."""
    o, d = _rays()
    out = _render(plane_field(6.0), o, d, alpha=alpha, need_rgb=True)
    truth = (6.0 - o[..., 0]) / d[..., 0]
    err = (out.depth - truth).abs()
    assert torch.all(err <= 0.5 * _interval_bound(o, d) + 1e-3)
    assert float(err.max()) < 0.02  # importance upsampling makes the crossing interval ~10x finer
    torch.testing.assert_close(out.accumulation, torch.ones_like(out.accumulation), rtol=0, atol=1e-6)
    assert out.rgb.shape == (1, 24, 3) and out.weights.shape == (1, 24, N_SAMPLES + 16)


def test_sphere_depth_known_answer():
    o, d = _rays(seed=1)
    centre, radius = (7.0, 0.0, 0.0), 2.0
    out = _render(sphere_field(centre, radius), o, d)
    oc = o - torch.tensor(centre, dtype=D)
    b = (oc * d).sum(-1)
    disc = b**2 - ((oc**2).sum(-1) - radius**2)
    truth = -b - disc.sqrt()
    hit = disc > 0.05  # grazing rays cross the surface too briefly for the tolerance below
    assert hit.sum() > 10
    err = (out.depth - truth).abs()[hit]
    assert torch.all(err <= 0.5 * _interval_bound(o, d)[hit] + 1e-3)
    assert float(err.max()) < 0.05


@pytest.mark.parametrize("alpha", ["sdf_diff", "cos"])
def test_weights_bounded_and_peak_at_surface(alpha):
    o, d = _rays()
    out = _render(plane_field(6.0), o, d, alpha=alpha, inv_s=300.0)
    assert torch.all(out.weights >= 0) and torch.all(out.accumulation <= 1 + 1e-12)
    truth = (6.0 - o[..., 0]) / d[..., 0]
    peak = out.t_mid.gather(-1, out.weights.argmax(-1, keepdim=True))[..., 0]
    assert torch.all((peak - truth).abs() <= 0.5 * _interval_bound(o, d))


def test_importance_sampling_concentrates_samples():
    o, d = _rays()
    truth = ((6.0 - o[..., 0]) / d[..., 0])[..., None]
    kw = dict(n_samples=N_SAMPLES, alpha="sdf_diff")
    with_imp = render(render_neus, plane_field(6.0), GRID, o, d, 1e3, n_importance=16, **kw)
    without = render(render_neus, plane_field(6.0), GRID, o, d, 1e3, n_importance=0, **kw)
    near_imp = ((with_imp.t_mid - truth).abs() < 0.25).sum(-1)
    near_uni = ((without.t_mid - truth).abs() < 0.25).sum(-1)
    assert torch.all(near_imp >= near_uni + 8)  # at least half of the 16 new samples land within 0.25 m


def test_cos_and_sdf_diff_agree_on_a_plane():
    o, d = _rays()
    a = _render(plane_field(5.5), o, d, alpha="sdf_diff", inv_s=2e3)
    b = _render(plane_field(5.5), o, d, alpha="cos", inv_s=2e3)
    # same sample positions; for an SDF linear along the ray the two estimators coincide
    torch.testing.assert_close(a.t_mid, b.t_mid, rtol=0, atol=1e-12)
    torch.testing.assert_close(a.weights, b.weights, rtol=0, atol=1e-9)
    torch.testing.assert_close(a.depth, b.depth, rtol=0, atol=1e-9)


def test_rays_missing_the_box_or_invalid_render_nothing():
    o = torch.tensor([[[0.0, 0.0, 0.0], [0.0, 0.0, 8.0], [0.0, 0.0, 0.0]]], dtype=D)
    d = torch.tensor([[[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]], dtype=D)
    valid = torch.tensor([[True, True, False]])
    out = _render(plane_field(6.0), o, d, valid=valid, need_rgb=True)
    assert float(out.accumulation[0, 0]) > 0.99
    assert torch.all(out.weights[0, 1:] == 0) and torch.all(out.accumulation[0, 1:] == 0)
    assert torch.all(out.depth[0, 1:] == 0) and torch.all(out.rgb[0, 1:] == 0)


def test_colour_only_where_needed_is_bounded_and_cheaper():
    """rgb_min_weight > 0 drops only intervals lighter than it: |rgb - exact| <= S * threshold."""
    o, d = _rays()
    seen = []
    base = plane_field(6.0)

    def counting(p, dirs, need_grad, need_rgb):
        if need_rgb:
            seen.append(p.shape[1] * p.shape[2])
        return base(p, dirs, need_grad, need_rgb)

    exact = _render(counting, o, d, inv_s=300.0, need_rgb=True)
    n_exact, seen[:] = sum(seen), []
    for tau in (1e-12, 1e-3):
        approx = _render(counting, o, d, inv_s=300.0, need_rgb=True, rgb_min_weight=tau)
        n_approx, seen[:] = sum(seen), []
        bound = (N_SAMPLES + 16) * tau
        assert float((approx.rgb - exact.rgb).abs().max()) <= bound + 1e-12
        torch.testing.assert_close(approx.depth, exact.depth)
        assert n_approx < n_exact  # colour evaluated at fewer samples
    assert n_approx < 0.5 * n_exact


def test_render_is_differentiable_in_the_sharpness():
    o, d = _rays(n=4)
    s = torch.tensor(40.0, dtype=D, requires_grad=True)
    assert torch.autograd.gradcheck(lambda v: _render(plane_field(6.0), o, d, inv_s=v).depth, (s,))


def test_compositing_forms_agree():
    g = torch.Generator().manual_seed(0)
    sdf = torch.randn(5, 9, dtype=D, generator=g).cumsum(-1) * -0.1
    alpha = neus_alpha_sdf_diff(sdf, 30.0)
    w1, t1 = weights_from_alpha(alpha)
    w2, t2 = weights_from_log_one_minus_alpha(torch.log1p(-alpha))
    torch.testing.assert_close(w1, w2)
    torch.testing.assert_close(t1, t2)
    # cos estimator with the exact slope reproduces the edge formula for piecewise-linear SDFs
    deltas = torch.full((5, 8), 0.2, dtype=D)
    mid = 0.5 * (sdf[:, 1:] + sdf[:, :-1])
    cos = (sdf[:, 1:] - sdf[:, :-1]) / deltas
    falling = cos < 0
    torch.testing.assert_close(neus_alpha_cos(mid, cos, deltas, 30.0)[falling], alpha[falling])


# ----- the module ---------------------------------------------------------------------------------
def _module_inputs(dtype=D, c=4, r=12):
    return module_inputs(dtype, c, r, padding=False)


def _renderer(lookup="fast", alpha="sdf_diff", c=4):
    torch.manual_seed(0)
    field = SDFField(in_channels=c, sdf_width=8, rgb_width=8, geo_feat_dim=4, lookup=lookup)
    return NeuSRenderer(field, alpha=alpha, n_samples=16, n_importance=8)


@pytest.mark.parametrize("alpha", ["sdf_diff", "cos"])
def test_renderer_fast_equals_reference(alpha):
    vol, rays = _module_inputs()
    fast, ref = _renderer("fast", alpha).double().eval(), _renderer("reference", alpha).double().eval()
    ref.load_state_dict(fast.state_dict())
    feat = vol.features.clone().requires_grad_()
    res = []
    for r in (fast, ref):
        out = r(VoxelVolume(feat, vol.grid), rays, need_rgb=True)
        loss = out.depth.sum() + out.rgb.sum()
        res.append((out, torch.autograd.grad(loss, [feat, *r.parameters()])))
    (a, ga), (b, gb) = res
    torch.testing.assert_close(a.depth, b.depth, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(a.rgb, b.rgb, rtol=1e-9, atol=1e-9)
    for x, y in zip(ga, gb):
        torch.testing.assert_close(x, y, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("need_rgb", [False, True])
def test_renderer_backward_reaches_everything(need_rgb):
    vol, rays = _module_inputs(torch.float32)
    r = _renderer()
    feat = vol.features.clone().requires_grad_()
    out = r(VoxelVolume(feat, vol.grid), rays, need_rgb=need_rgb, generator=torch.Generator().manual_seed(0))
    assert out.depth.shape == (2, 12) and out.weights.shape == (2, 12, 24) and (out.rgb is not None) == need_rgb
    loss = (out.depth - rays.depth).abs().mean() + (out.rgb.mean() if need_rgb else 0)
    loss.backward()
    assert feat.grad.abs().sum() > 0 and r.variance.grad is not None and r.variance.grad != 0
    assert r.field.sdf_fc_c[0].weight.grad.abs().sum() > 0
    assert (r.field.rgb_fc_c[0].weight.grad is not None) == need_rgb
    torch.testing.assert_close(r.inv_s().detach(), torch.tensor(math.exp(3.0)))


def test_renderer_sampling_determinism_and_chunking():
    vol, rays = _module_inputs(torch.float32)
    r = _renderer()
    r.train()
    a = r(vol, rays, generator=torch.Generator().manual_seed(5))
    b = r(vol, rays, generator=torch.Generator().manual_seed(5))
    c = r(vol, rays, generator=torch.Generator().manual_seed(6))
    torch.testing.assert_close(a.depth, b.depth)
    assert not torch.allclose(a.t_mid, c.t_mid)
    r.eval()
    e1 = r(vol, rays, need_rgb=True)
    chunked = r.render_chunked(vol, rays, chunk_rays=5, need_rgb=True)
    torch.testing.assert_close(chunked.depth, e1.depth.detach())
    torch.testing.assert_close(chunked.rgb, e1.rgb.detach())
    assert not chunked.depth.requires_grad


def test_renderer_colour_where_needed_matches_exact_at_tiny_threshold():
    vol, rays = _module_inputs()
    exact = _renderer().double().eval()
    sparse = _renderer().double().eval()
    sparse.rgb_min_weight = 1e-300  # every interval with any weight: same result, other code path
    feat = vol.features.clone().requires_grad_()
    outs = []
    for r in (exact, sparse):
        out = r(VoxelVolume(feat, vol.grid), rays, need_rgb=True)
        outs.append((out, torch.autograd.grad(out.rgb.sum() + out.depth.sum(), [feat, *r.parameters()])))
    (a, ga), (b, gb) = outs
    torch.testing.assert_close(a.rgb, b.rgb, rtol=1e-10, atol=1e-12)
    for x, y in zip(ga, gb):
        torch.testing.assert_close(x, y, rtol=1e-8, atol=1e-10)


def test_renderer_bad_arguments():
    with pytest.raises(ValueError, match="alpha"):
        NeuSRenderer(SDFField(), alpha="density")
    with pytest.raises(ValueError, match="rgb_min_weight"):
        NeuSRenderer(SDFField(), rgb_min_weight=1.5)
    with pytest.raises(ValueError, match="n_importance"):
        NeuSRenderer(SDFField(), n_importance=-1)
    vol, rays = _module_inputs(torch.float32)
    with pytest.raises(ValueError, match="channels|features"):
        _renderer(c=8)(vol, rays)
