"""VolSDF rendering: Laplace density, error bound, known answers on analytic SDFs, the module, config, a real run."""
import math

import pytest
import torch

from tests.unit.renderers.helpers import module_inputs, render
from unipad.fields.sdf_field import SDFField
from unipad.geometry import VolumeGrid
from unipad.renderers.compositing import laplace_density
from unipad.renderers.sampling.error_bounded import (
    distance_lower_bound,
    error_bound_beta,
    error_bounded_samples,
    log_error_bound_terms,
)
from unipad.renderers.volsdf import VolSDFRenderer, render_volsdf
from unipad.types import FieldOutput, VoxelVolume

D = torch.float64
GRID = VolumeGrid([-10.0, -10.0, -3.0, 10.0, 10.0, 3.0], [1.0, 1.0, 1.0])
SCALE = GRID.scene_scale  # 0.1: SDFs and beta below are in normalised units (metres * SCALE)
N_SAMPLES, N_IMP = 32, 16


def _rays(n=12, seed=0):
    """Rays from near the origin, mostly along +x, slightly spread."""
    g = torch.Generator().manual_seed(seed)
    o = (torch.rand(1, n, 3, dtype=D, generator=g) - 0.5) * 0.4
    d = torch.nn.functional.normalize(
        torch.tensor([1.0, 0.0, 0.0], dtype=D) + 0.25 * (torch.rand(1, n, 3, dtype=D, generator=g) - 0.5), dim=-1
    )
    return o, d


def plane_field(x0: float):
    """Wall x = x0 facing the origin: sdf = (x0 - x) in normalised units."""

    def fn(p, dirs, need_grad, need_rgb):
        sdf = (x0 - p[..., 0]) * SCALE
        grad = torch.tensor([-1.0, 0.0, 0.0], dtype=p.dtype).expand(p.shape) if need_grad else None
        rgb = torch.sigmoid(p) if need_rgb else None
        return FieldOutput(sdf=sdf, rgb=rgb, gradients=grad)

    return fn


def _render(field, o, d, beta, **kw):
    return render(render_volsdf, field, GRID, o, d, beta, n_samples=N_SAMPLES, n_importance=N_IMP, **kw)


def _dense_reference(field, o, d, beta, n=100_000):
    """The continuous rendering integral over [max(1, entry), exit] by a 100k-interval midpoint rule."""
    t0, t1 = GRID.ray_clip(o, d)
    t0 = t0.clamp_min(1.0)
    e = t0[..., None] + (t1 - t0)[..., None] * torch.linspace(0, 1, n + 1, dtype=D)
    m = 0.5 * (e[..., 1:] + e[..., :-1])
    tau = laplace_density(field(o[..., None, :] + m[..., None] * d[..., None, :], None, False, False).sdf, beta)
    tau = tau * (e[..., 1:] - e[..., :-1]) * SCALE
    w = torch.exp(-(torch.cumsum(tau, -1) - tau)) * -torch.expm1(-tau)
    return (w * m).sum(-1), w.sum(-1)


# ----- density and error bound ---------------------------------------------------------------------
def test_laplace_density_known_values_and_gradients():
    beta = 0.05
    sdf = torch.tensor([0.0, 0.1, -0.1, 10.0, -10.0], dtype=D)
    expect = torch.tensor(
        [0.5, 0.5 * math.exp(-2.0), 1.0 - 0.5 * math.exp(-2.0), 0.5 * math.exp(-200.0), 1.0], dtype=D
    ) / beta
    torch.testing.assert_close(laplace_density(sdf, beta), expect, rtol=1e-12, atol=0)
    # differentiable in sdf (including exactly on the surface) and beta
    s = torch.tensor([0.0, 0.03, -0.02], dtype=D, requires_grad=True)
    b = torch.tensor(0.05, dtype=D, requires_grad=True)
    assert torch.autograd.gradcheck(laplace_density, (s, b))
    z = torch.zeros((), dtype=D, requires_grad=True)
    (g,) = torch.autograd.grad(laplace_density(z, 0.05), z)
    torch.testing.assert_close(g, torch.tensor(-0.5 / 0.05**2, dtype=D))  # d sigma / d sdf at 0 = -1 / (2 beta^2)


def test_distance_lower_bound_cases():
    # rows: isosceles with height 1; obtuse at the first end (d* = b); balls apart (0); sign change (0)
    deltas = torch.tensor([[2.0], [1.0], [1.0], [3.0], [0.5]], dtype=D)
    sdf = torch.tensor([[2**0.5, 2**0.5], [1.0, 2.0], [2.0, 1.0], [1.0, 1.0], [0.3, -0.3]], dtype=D)
    torch.testing.assert_close(distance_lower_bound(deltas, sdf)[:, 0], torch.tensor([1.0, 1.0, 1.0, 0.0, 0.0], dtype=D))
    # it is a lower bound: a plane at distance 1 crossed obliquely never comes closer than d* to the segment
    g = torch.Generator().manual_seed(0)
    p, q = torch.randn(200, 3, dtype=D, generator=g), torch.randn(200, 3, dtype=D, generator=g)
    sdf = torch.stack([p[:, 2] + 3.0, q[:, 2] + 3.0], -1)  # plane z = -3, points mostly above
    d_star = distance_lower_bound((q - p).norm(dim=-1)[:, None], sdf)[:, 0]
    true_min = torch.minimum(sdf[:, 0], sdf[:, 1]).clamp_min(0.0)  # distance of a segment to a plane: an endpoint
    assert torch.all(d_star <= true_min + 1e-12)


def test_initial_beta_bounds_the_error_for_any_sdf():
    """sqrt(sum delta^2 / (4 log(1 + eps))) meets the bound whatever the SDF values are."""
    g = torch.Generator().manual_seed(1)
    t = torch.sort(torch.rand(64, 40, dtype=D, generator=g) * 2.0, -1)[0]
    sdf = torch.randn(64, 40, dtype=D, generator=g) * 0.3
    deltas = t[:, 1:] - t[:, :-1]
    eps = 0.1
    beta_hi = (deltas.square().sum(-1) / (4 * math.log1p(eps))).sqrt()
    terms = log_error_bound_terms(deltas, sdf, beta_hi[:, None])
    assert torch.all(terms.amax(-1) <= math.log(eps) + 1e-12)


def test_bisection_finds_the_smallest_beta_meeting_the_bound():
    o, d = _rays(n=6)
    t = torch.linspace(1.0, 10.0, 33, dtype=D).expand(1, 6, 33)
    sdf = plane_field(6.0)(o[..., None, :] + t[..., None] * d[..., None, :], None, False, False).sdf
    deltas = (t[..., 1:] - t[..., :-1]) * SCALE
    beta, eps = torch.tensor(1e-3, dtype=D), 0.1
    beta_hi = (deltas.square().sum(-1) / (4 * math.log1p(eps))).sqrt()
    beta_plus = error_bound_beta(deltas, sdf, beta, beta_hi, eps, iters=30)
    bound = lambda b: log_error_bound_terms(deltas, sdf, b[..., None]).amax(-1)
    assert torch.all(beta_plus > beta) and torch.all(beta_plus < beta_hi)
    assert torch.all(bound(beta_plus) <= math.log(eps)) and torch.all(bound(beta_plus * 0.99) > math.log(eps))
    # a beta that already meets the bound is kept as it is
    torch.testing.assert_close(error_bound_beta(deltas, sdf, beta_hi.max(), beta_hi.max().expand(1, 6), eps, 10),
                               beta_hi.max().expand(1, 6))


@pytest.mark.parametrize("iters", [0, 4])
def test_error_bounded_sampler_meets_the_bound_and_refines(iters):
    o, d = _rays(n=6)
    t0, t1 = GRID.ray_clip(o, d)
    t = t0.clamp_min(1.0)[..., None] + (t1 - t0.clamp_min(1.0))[..., None] * torch.linspace(0, 1, 33, dtype=D)
    field = plane_field(6.0)
    sdf_at = lambda tt: field(o[..., None, :] + tt[..., None] * d[..., None, :], None, False, False).sdf
    beta = torch.tensor(1e-3, dtype=D)
    samples, beta_plus = error_bounded_samples(t, sdf_at(t), sdf_at, beta, 16, SCALE, n_eval=32, upsample_iters=iters)
    assert samples.shape == (1, 6, 16) and torch.all(samples[..., 1:] >= samples[..., :-1])
    assert torch.all(beta_plus >= beta) and torch.all(beta_plus < 0.1)
    truth = ((6.0 - o[..., 0]) / d[..., 0])[..., None]
    # the samples gather around the surface, within a few sampling-beta (metres: beta / SCALE)
    assert torch.all((samples - truth).abs().median(-1)[0] < 4 * beta_plus / SCALE)
    if iters:
        _, coarse_beta = error_bounded_samples(t, sdf_at(t), sdf_at, beta, 16, SCALE, upsample_iters=0)
        assert torch.all(beta_plus < 0.5 * coarse_beta)  # upsampling resolves a sharper density


# ----- known answers on analytic SDFs --------------------------------------------------------------
def test_perpendicular_plane_depth_closed_form():
    """Continuous VolSDF rendering of a plane hit head-on, far from near/far: the expected
    termination lies beta * (2 (1 - e^-1/2) - Ein(1/2)) = 0.34329 beta behind the surface (the dense
    reference integral matches it to 1e-7 m; the renderer discretises it with 48 intervals)."""
    o = torch.zeros(1, 1, 3, dtype=D)
    d = torch.tensor([[[1.0, 0.0, 0.0]]], dtype=D)
    ein_half = sum((-1) ** (k + 1) * 0.5**k / (k * math.factorial(k)) for k in range(1, 20))
    offset = 2 * (1 - math.exp(-0.5)) - ein_half
    for beta in (0.02, 0.005):
        out = _render(plane_field(6.0), o, d, beta, sampling="error_bound")
        expect = 6.0 + offset * beta / SCALE
        assert abs(float(out.depth) - expect) < 4e-3, (beta, float(out.depth), expect)  # 48 intervals: ~3 mm


@pytest.mark.parametrize("sampling,tol", [("error_bound", 8e-3), ("uniform_importance", 0.1)])
def test_plane_depth_matches_the_continuous_integral(sampling, tol):
    """48 intervals reproduce the continuous integral (100k intervals) over two decades of beta:
    within 8 mm with error-bound upsampling, within a third of a stratified interval (~0.28 m here)
    with one bisection on the stratified samples only. The reference is the plain integral of w t, so
    the renderer composites with depth_mode="sum" here (at beta = 0.1 the weights sum below 1)."""
    o, d = _rays()
    field = plane_field(6.0)
    for beta in (0.1, 0.02, 1e-3):
        out = _render(field, o, d, beta, sampling=sampling, need_rgb=True, depth_mode="sum")
        ref_depth, ref_acc = _dense_reference(field, o, d, beta)
        assert float((out.depth - ref_depth).abs().max()) < tol, (beta, sampling)
        torch.testing.assert_close(out.accumulation, ref_acc, rtol=0, atol=1e-4)
    truth = (6.0 - o[..., 0]) / d[..., 0]
    assert float((out.depth - truth).abs().max()) < tol + 0.35 * 1e-3 / SCALE  # sharp beta: depth ~ the wall
    assert out.rgb.shape == (1, 12, 3) and out.weights.shape == (1, 12, N_SAMPLES + N_IMP)


@pytest.mark.parametrize("sampling", ["error_bound", "uniform_importance"])
def test_weights_bounded_and_peak_at_surface(sampling):
    o, d = _rays()
    out = _render(plane_field(6.0), o, d, 0.01, sampling=sampling)
    assert torch.all(out.weights >= 0) and torch.all(out.accumulation <= 1 + 1e-12)
    truth = (6.0 - o[..., 0]) / d[..., 0]
    peak = out.t_mid.gather(-1, out.weights.argmax(-1, keepdim=True))[..., 0]
    assert torch.all((peak - truth).abs() < 0.3)  # within 3 beta (0.1 m each) of the wall


def test_rays_missing_the_box_or_invalid_render_nothing():
    o = torch.tensor([[[0.0, 0.0, 0.0], [0.0, 0.0, 8.0], [0.0, 0.0, 0.0]]], dtype=D)
    d = torch.tensor([[[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]], dtype=D)
    valid = torch.tensor([[True, True, False]])
    out = _render(plane_field(6.0), o, d, 0.01, valid=valid, need_rgb=True, need_gradients=True)
    assert float(out.accumulation[0, 0]) > 0.99
    assert torch.all(out.weights[0, 1:] == 0) and torch.all(out.accumulation[0, 1:] == 0)
    assert torch.all(out.depth[0, 1:] == 0) and torch.all(out.rgb[0, 1:] == 0)
    assert out.gradients.shape == (1, 3, N_SAMPLES + N_IMP, 3)


def test_depth_is_differentiable_in_beta_with_fixed_samples():
    """No importance samples: positions do not depend on beta, so finite differences apply."""
    o, d = _rays(n=3)
    b = torch.tensor(0.03, dtype=D, requires_grad=True)
    fn = lambda v: render(render_volsdf, plane_field(6.0), GRID, o, d, v, n_samples=64, n_importance=0).depth
    assert torch.autograd.gradcheck(fn, (b,))


# ----- the module ---------------------------------------------------------------------------------
def _renderer(sampling="error_bound", c=4, lookup="fast", **kw):
    torch.manual_seed(0)
    field = SDFField(in_channels=c, sdf_width=8, rgb_width=8, geo_feat_dim=4, lookup=lookup)
    return VolSDFRenderer(field, sampling=sampling, **{"n_samples": 12, "n_importance": 6, "n_eval_samples": 16, **kw})


@pytest.mark.parametrize("sampling", ["error_bound", "uniform_importance"])
@pytest.mark.parametrize("need_rgb", [False, True])
def test_renderer_backward_reaches_field_and_beta(sampling, need_rgb):
    vol, rays = module_inputs()
    r = _renderer(sampling).double().train()
    feat = vol.features.clone().requires_grad_()
    out = r(VoxelVolume(feat, vol.grid), rays, need_rgb=need_rgb, generator=torch.Generator().manual_seed(0))
    assert out.depth.shape == (2, 10) and out.weights.shape == (2, 10, 18) and (out.rgb is not None) == need_rgb
    assert torch.all(out.weights[1, -2:] == 0) and torch.all(out.weights >= 0)
    assert torch.all(out.accumulation <= 1 + 1e-12)
    loss = (out.depth - rays.depth).abs().mean() + ((out.rgb - rays.rgb).abs().mean() if need_rgb else 0)
    loss.backward()
    assert feat.grad.abs().sum() > 0
    assert r.beta_offset.grad is not None and torch.isfinite(r.beta_offset.grad) and r.beta_offset.grad != 0
    assert r.field.sdf_fc_c[0].weight.grad.abs().sum() > 0
    assert (r.field.rgb_fc_c[0].weight.grad is not None) == need_rgb
    torch.testing.assert_close(r.beta().detach(), torch.tensor(0.1, dtype=D))


def test_renderer_sampling_determinism_and_chunking():
    """float64: the sampler's bisection turns float32 rounding differences between chunk shapes
    into different (equally valid) sample positions."""
    vol, rays = module_inputs()
    r = _renderer().double().train()
    a = r(vol, rays, generator=torch.Generator().manual_seed(5))
    b = r(vol, rays, generator=torch.Generator().manual_seed(5))
    c = r(vol, rays, generator=torch.Generator().manual_seed(6))
    torch.testing.assert_close(a.depth, b.depth)
    assert not torch.allclose(a.t_mid, c.t_mid)
    r.eval()
    e1 = r(vol, rays, need_rgb=True)
    chunked = r.render_chunked(vol, rays, chunk_rays=7, need_rgb=True)
    torch.testing.assert_close(chunked.depth, e1.depth.detach())
    torch.testing.assert_close(chunked.rgb, e1.rgb.detach())
    torch.testing.assert_close(chunked.weights, e1.weights.detach())
    assert not chunked.depth.requires_grad and not r.training


def test_renderer_fast_equals_reference_lookup():
    vol, rays = module_inputs()
    fast, ref = _renderer(lookup="fast").double().eval(), _renderer(lookup="reference").double().eval()
    ref.load_state_dict(fast.state_dict())
    a, b = fast(vol, rays, need_rgb=True), ref(vol, rays, need_rgb=True)
    torch.testing.assert_close(a.depth, b.depth, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(a.rgb, b.rgb, rtol=1e-9, atol=1e-9)


def test_renderer_bad_arguments():
    with pytest.raises(ValueError, match="sampling"):
        VolSDFRenderer(SDFField(), sampling="sphere_tracing")
    with pytest.raises(ValueError, match="init_beta"):
        VolSDFRenderer(SDFField(), init_beta=0.0)
    with pytest.raises(ValueError, match="beta_min"):
        VolSDFRenderer(SDFField(), beta_min=0.0)
    with pytest.raises(ValueError, match="n_importance"):
        VolSDFRenderer(SDFField(), n_importance=-1)
    with pytest.raises(ValueError, match="eps"):
        VolSDFRenderer(SDFField(), eps=0.0)
    vol, rays = module_inputs(torch.float32)
    with pytest.raises(ValueError, match="channels|features"):
        _renderer(c=8)(vol, rays)


# ----- a real run ----------------------------------------------------------------------
@pytest.mark.slow
def test_train_smoke_with_volsdf(test_cfg):
    from unipad.app.run import train

    # a lighter sampler (the default's 3 x 32 no-gradient evaluations per ray triple the field work)
    cfg = test_cfg("renderer=volsdf", "renderer.n_eval_samples=16", "renderer.upsample_iters=1", "logger=none")
    metrics = train(cfg)
    assert math.isfinite(metrics["val/loss_depth"])
