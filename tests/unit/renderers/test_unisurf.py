"""UniSurf rendering: root finding, delta schedule, known answers on analytic occupancy fields, the module,
config, a real run."""
import math

import numpy as np
import pytest
import torch

from tests.unit.renderers.helpers import module_inputs, render
from unipad.fields.sdf_field import SDFField
from unipad.geometry import VolumeGrid
from unipad.renderers.sampling.root_finding import first_crossing
from unipad.renderers.sampling.stratified import stratified_points
from unipad.renderers.sampling.surface_interval import unisurf_delta
from unipad.renderers.unisurf import UniSurfRenderer, render_unisurf
from unipad.types import FieldOutput, VoxelVolume

D = torch.float64
GRID = VolumeGrid([-10.0, -10.0, -3.0, 10.0, 10.0, 3.0], [1.0, 1.0, 1.0])
SCALE = GRID.scene_scale  # 0.1: delta below is in normalised units (metres * SCALE)
N_SAMPLES, N_IMP = 32, 16


def _rays(n=24, seed=0):
    """Rays from near the origin, mostly along +x, slightly spread."""
    g = torch.Generator().manual_seed(seed)
    o = (torch.rand(1, n, 3, dtype=D, generator=g) - 0.5) * 0.4
    d = torch.nn.functional.normalize(
        torch.tensor([1.0, 0.0, 0.0], dtype=D) + 0.25 * (torch.rand(1, n, 3, dtype=D, generator=g) - 0.5), dim=-1
    )
    return o, d


def plane_field(x0: float, sharpness: float = 1e4):
    """Solid behind the wall x = x0: occupancy logit = sharpness * (x - x0) (normalised units)."""

    def fn(p, dirs, need_grad, need_rgb):
        logit = sharpness * (p[..., 0] - x0) * SCALE
        grad = torch.tensor([sharpness, 0.0, 0.0], dtype=p.dtype).expand(p.shape) if need_grad else None
        rgb = torch.sigmoid(p) if need_rgb else None
        return FieldOutput(sdf=logit, rgb=rgb, gradients=grad)

    return fn


def sphere_field(centre, radius: float, sharpness: float = 5.0):
    """Solid ball: logit = sharpness * (radius - |p - c|) (normalised units), nonlinear along rays."""
    c = torch.tensor(centre, dtype=D)

    def fn(p, dirs, need_grad, need_rgb):
        return FieldOutput(sdf=sharpness * (radius - (p - c).norm(dim=-1)) * SCALE)

    return fn


def _sphere_hit(o, d, centre, radius):
    oc = o - torch.tensor(centre, dtype=D)
    b = (oc * d).sum(-1)
    disc = b**2 - ((oc**2).sum(-1) - radius**2)
    return -b - disc.clamp_min(0).sqrt(), disc


def _render(field, o, d, delta, **kw):
    return render(render_unisurf, field, GRID, o, d, delta, n_samples=N_SAMPLES, n_importance=N_IMP, **kw)


# ----- root finding and schedule -------------------------------------------------------------------
def test_root_finding_on_a_sphere():
    o, d = _rays(seed=1)
    centre, radius = (7.0, 0.0, 0.0), 2.0
    field = sphere_field(centre, radius)
    truth, disc = _sphere_hit(o, d, centre, radius)
    t0, t1 = GRID.ray_clip(o, d)
    t = stratified_points(t0.clamp_min(1.0), t1, 32)

    def logit_at(tt):
        return field(o[..., None, :] + tt[..., None] * d[..., None, :], None, False, False).sdf

    errs = []
    for steps in (0, 2, 8):
        root, has = first_crossing(t, logit_at(t), logit_at, steps)
        assert torch.equal(has, disc > 0)
        errs.append(float((root - truth)[has].abs().max()))
    assert errs[0] < 0.05 and errs[1] < 1e-4 and errs[2] < 1e-10  # regula falsi converges fast


def test_root_finding_takes_the_first_crossing_and_skips_occupied_starts():
    t = torch.linspace(0.0, 9.0, 10, dtype=D).expand(3, 10)
    # ray 0: two solids (crossings in (2, 3) and (6, 7)); ray 1: starts inside, then free, then solid in (7, 8);
    # ray 2: starts inside and never leaves it
    logits = torch.tensor(
        [[-1, -1, -1, 1, 1, -1, -1, 1, 1, 1], [1, 1, -1, -1, -1, -1, -1, -1, 1, 1], [1] * 10], dtype=D
    )
    knots = t

    def interp(tt):  # piecewise-linear logit between the samples
        return torch.stack([torch.from_numpy(np.interp(tt[i].numpy(), knots[i].numpy(), logits[i].numpy())) for i in range(3)])

    root, has = first_crossing(t, logits, interp, n_secant=4)
    assert has.tolist() == [True, True, False]
    torch.testing.assert_close(root[:2], torch.tensor([2.5, 7.5], dtype=D))
    assert float(root[2]) == 0.0  # no crossing: the first sample


def test_delta_schedule_values():
    assert unisurf_delta(0, 1.0, 0.05, 1.5e-5) == 1.0
    assert math.isclose(unisurf_delta(100_000, 1.0, 0.05, 1.5e-5), math.exp(-1.5))
    assert unisurf_delta(10**6, 1.0, 0.05, 1.5e-5) == 0.05  # floor
    k = torch.tensor([0, 100_000, 10**6])
    torch.testing.assert_close(unisurf_delta(k, 1.0, 0.05, 1.5e-5), torch.tensor([1.0, math.exp(-1.5), 0.05], dtype=D))


# ----- known answers on analytic fields ------------------------------------------------------------
@pytest.mark.parametrize("delta", [0.05, 0.01])
def test_plane_depth_known_answer(delta):
    """A sharp wall: all weight on the first sample behind it, which the interval sampler puts
    within one interval spacing 2 delta / n_importance (metres: / SCALE) of the true distance."""
    o, d = _rays()
    out = _render(plane_field(6.0), o, d, delta, need_rgb=True)
    truth = (6.0 - o[..., 0]) / d[..., 0]
    err = out.depth - truth
    assert torch.all(err >= -1e-9) and torch.all(err <= 2 * delta / SCALE / N_IMP + 1e-9)
    torch.testing.assert_close(out.accumulation, torch.ones_like(out.accumulation), rtol=0, atol=1e-9)
    assert out.rgb.shape == (1, 24, 3) and out.weights.shape == (1, 24, N_SAMPLES + N_IMP)
    # the interval samples sit in [t* - delta, t* + delta]
    near_surface = ((out.t_mid - truth[..., None]).abs() <= delta / SCALE + 1e-9).sum(-1)
    assert torch.all(near_surface >= N_IMP)


def test_sphere_depth_known_answer():
    o, d = _rays(seed=1)
    centre, radius = (7.0, 0.0, 0.0), 2.0
    out = _render(sphere_field(centre, radius, sharpness=1e4), o, d, 0.02)
    truth, disc = _sphere_hit(o, d, centre, radius)
    hit = disc > 0.05
    err = (out.depth - truth)[hit]
    assert hit.sum() > 10 and torch.all(err >= -1e-6) and torch.all(err <= 2 * 0.02 / SCALE / N_IMP + 1e-6)


def test_weights_bounded_and_peak_at_surface():
    o, d = _rays()
    out = _render(plane_field(6.0, sharpness=300.0), o, d, 0.05)  # logit slope 30 / m: a soft wall
    assert torch.all(out.weights >= 0) and torch.all(out.accumulation <= 1 + 1e-12)
    truth = (6.0 - o[..., 0]) / d[..., 0]
    peak = out.t_mid.gather(-1, out.weights.argmax(-1, keepdim=True))[..., 0]
    # the dense interval samples saturate just in front of the wall (UniSurf's alpha has no interval length)
    assert torch.all(peak - truth <= 0.07) and torch.all(peak - truth >= -0.15)


def test_rays_without_a_root_sample_uniformly():
    o, d = _rays(n=4)
    empty = lambda p, dirs, g, rgb: FieldOutput(sdf=torch.full(p.shape[:-1], -5.0, dtype=p.dtype))
    out = _render(empty, o, d, 0.01)
    t0, t1 = GRID.ray_clip(o, d)
    t0 = t0.clamp_min(1.0)
    both = torch.sort(torch.cat([stratified_points(t0, t1, N_SAMPLES), stratified_points(t0, t1, N_IMP)], -1), -1)[0]
    torch.testing.assert_close(out.t_mid, both)
    expect = 1 - torch.sigmoid(torch.tensor(5.0, dtype=D)) ** (N_SAMPLES + N_IMP)  # 1 - (1 - alpha)^S
    torch.testing.assert_close(out.accumulation, expect.expand(1, 4))


def test_rays_missing_the_box_or_invalid_render_nothing():
    o = torch.tensor([[[0.0, 0.0, 0.0], [0.0, 0.0, 8.0], [0.0, 0.0, 0.0]]], dtype=D)
    d = torch.tensor([[[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]], dtype=D)
    valid = torch.tensor([[True, True, False]])
    out = _render(plane_field(6.0), o, d, 0.02, valid=valid, need_rgb=True, need_gradients=True)
    assert float(out.accumulation[0, 0]) > 0.99
    assert torch.all(out.weights[0, 1:] == 0) and torch.all(out.accumulation[0, 1:] == 0)
    assert torch.all(out.depth[0, 1:] == 0) and torch.all(out.rgb[0, 1:] == 0)
    assert out.gradients.shape == (1, 3, N_SAMPLES + N_IMP, 3)


def test_separate_march_finds_the_same_surface():
    o, d = _rays()
    a = _render(plane_field(6.0), o, d, 0.01)
    b = _render(plane_field(6.0), o, d, 0.01, n_march=64)
    torch.testing.assert_close(a.depth, b.depth, rtol=0, atol=1e-9)  # same root (exact on a linear logit)


# ----- the module ---------------------------------------------------------------------------------
def _renderer(c=4, lookup="fast", **kw):
    torch.manual_seed(0)
    field = SDFField(in_channels=c, sdf_width=8, rgb_width=8, geo_feat_dim=4, lookup=lookup)
    return UniSurfRenderer(field, **{"n_samples": 12, "n_importance": 6, "n_secant": 4, **kw})


@pytest.mark.parametrize("need_rgb", [False, True])
def test_renderer_backward_reaches_the_field(need_rgb):
    vol, rays = module_inputs()
    r = _renderer().double().train()
    feat = vol.features.clone().requires_grad_()
    out = r(VoxelVolume(feat, vol.grid), rays, need_rgb=need_rgb, generator=torch.Generator().manual_seed(0))
    assert out.depth.shape == (2, 10) and out.weights.shape == (2, 10, 18) and (out.rgb is not None) == need_rgb
    assert torch.all(out.weights[1, -2:] == 0) and torch.all(out.weights >= 0)
    assert torch.all(out.accumulation <= 1 + 1e-12)
    loss = (out.depth - rays.depth).abs().mean() + ((out.rgb - rays.rgb).abs().mean() if need_rgb else 0)
    loss.backward()
    assert feat.grad.abs().sum() > 0 and r.field.sdf_fc_c[0].weight.grad.abs().sum() > 0
    assert (r.field.rgb_fc_c[0].weight.grad is not None) == need_rgb


def test_step_counter_advances_in_training_and_survives_state_dict():
    vol, rays = module_inputs(torch.float32)
    r = _renderer(delta_max=1.0, delta_min=0.05, delta_decay=0.5).train()
    assert int(r.steps_seen) == 0 and float(r.delta()) == 1.0
    r(vol, rays, generator=torch.Generator().manual_seed(0))
    r(vol, rays, generator=torch.Generator().manual_seed(1))
    assert int(r.steps_seen) == 2
    assert math.isclose(float(r.delta()), math.exp(-1.0))
    r.eval()
    r(vol, rays)
    r.render_chunked(vol, rays, chunk_rays=4)
    assert int(r.steps_seen) == 2  # evaluation does not advance the schedule
    fresh = _renderer(delta_max=1.0, delta_min=0.05, delta_decay=0.5)
    assert "steps_seen" in r.state_dict()
    fresh.load_state_dict(r.state_dict())
    assert int(fresh.steps_seen) == 2 and math.isclose(float(fresh.delta()), math.exp(-1.0))


def test_renderer_sampling_determinism_and_chunking():
    vol, rays = module_inputs()
    r = _renderer().double().train()
    a = r(vol, rays, generator=torch.Generator().manual_seed(5))
    r.steps_seen.zero_()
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
    with pytest.raises(ValueError, match="delta_min"):
        UniSurfRenderer(SDFField(), delta_min=0.0)
    with pytest.raises(ValueError, match="delta_min"):
        UniSurfRenderer(SDFField(), delta_min=2.0, delta_max=1.0)
    with pytest.raises(ValueError, match="n_secant"):
        UniSurfRenderer(SDFField(), n_secant=-1)
    with pytest.raises(ValueError, match="n_samples"):
        UniSurfRenderer(SDFField(), n_samples=0)
    vol, rays = module_inputs(torch.float32)
    with pytest.raises(ValueError, match="channels|features"):
        _renderer(c=8)(vol, rays)


# ----- a real run ----------------------------------------------------------------------
@pytest.mark.slow
def test_train_smoke_with_unisurf(test_cfg):
    from unipad.app.run import train

    metrics = train(test_cfg("renderer=unisurf", "renderer.n_secant=4", "logger=none"))
    assert math.isfinite(metrics["val/loss_depth"])
