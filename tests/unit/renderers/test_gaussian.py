"""Gaussian splatting renderer: projection against gsplat's PyTorch reference, analytic footprints, depth-order
compositing with gsplat's rules, gradcheck, the field, the module, config, a real run (LiDAR and camera)."""
import dataclasses
import math

import pytest
import torch

from tests.unit.renderers.helpers import module_inputs
from unipad.fields.gaussian_field import GaussianField, GaussianParams
from unipad.geometry import VolumeGrid
from unipad.renderers.base import RenderQuery
from unipad.renderers.gaussian import GaussianRenderer, render_gaussian
from unipad.renderers.splatting import (
    ALPHA_MAX,
    composite_sorted,
    footprint_alpha,
    project,
    quat_to_rotmat,
    ray_frames,
)
from unipad.types import VoxelVolume

D = torch.float64
GRID = VolumeGrid([-10.0, -10.0, -3.0, 10.0, 10.0, 3.0], [1.0, 1.0, 1.0])


def _random_gaussians(r=5, k=7, seed=0, spread=0.5):
    """Rays from near the origin and Gaussians ~``spread`` m (per axis) off points 2-9 m along them."""
    g = torch.Generator().manual_seed(seed)
    o = (torch.rand(1, r, 3, dtype=D, generator=g) - 0.5)
    d = torch.nn.functional.normalize(torch.randn(1, r, 3, dtype=D, generator=g), dim=-1)
    t = 2.0 + 7.0 * torch.rand(1, r, k, dtype=D, generator=g)
    means = o[:, :, None] + t[..., None] * d[:, :, None] + spread * torch.randn(1, r, k, 3, dtype=D, generator=g)
    quats = torch.randn(1, r, k, 4, dtype=D, generator=g)
    scales = 0.2 + 0.8 * torch.rand(1, r, k, 3, dtype=D, generator=g)
    return o, d, means, quats, scales


def _view(o, d):
    """gsplat world -> camera matrices [R, 1, 4, 4] of the rays' cameras."""
    f = ray_frames(d)[0]
    v = torch.zeros(f.shape[0], 1, 4, 4, dtype=D)
    v[:, 0, :3, :3] = f
    v[:, 0, :3, 3] = -(f @ o[0, :, :, None])[..., 0]
    v[:, 0, 3, 3] = 1.0
    return v


# ----- the splatting functions ----------------------------------------------------------------------
def test_ray_frames_are_rotations_with_the_ray_as_axis():
    d = torch.nn.functional.normalize(torch.randn(50, 3, dtype=D), dim=-1)
    d = torch.cat([d, torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]], dtype=D)])
    f = ray_frames(d)
    torch.testing.assert_close(f @ f.transpose(-1, -2), torch.eye(3, dtype=D).expand_as(f))
    torch.testing.assert_close(torch.linalg.det(f), torch.ones(len(d), dtype=D))
    torch.testing.assert_close(f[:, 2], d)


def test_rotation_matches_gsplat():
    ref = pytest.importorskip("gsplat.cuda._torch_impl")
    _, _, _, quats, _ = _random_gaussians()
    torch.testing.assert_close(quat_to_rotmat(quats), ref._quat_to_rotmat(quats))


def test_projection_matches_gsplat_pinhole_reference():
    """Each ray is a 1 x 1-pixel gsplat camera (focal 1, principal point at the pixel centre 0.5)."""
    ref = pytest.importorskip("gsplat.cuda._torch_impl")
    o, d, means, quats, scales = _random_gaussians(spread=2.0)
    covs, _ = ref._quat_scale_to_covar_preci(quats, scales, compute_preci=False)  # gsplat's Sigma = R S S^T R^T
    eps2d = 1e-3
    m2, conics, depths = project(means, quats, scales, o, ray_frames(d), eps2d)
    ks = torch.tensor([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5], [0.0, 0.0, 1.0]], dtype=D).expand(5, 1, 3, 3)
    _, m2_ref, depths_ref, conics_ref, _ = ref._fully_fused_projection(
        means[0], covs[0], _view(o, d), ks, width=1, height=1, eps2d=eps2d
    )
    assert (m2[0].abs() > 0.65).any(), "some Gaussians must lie outside the clamped field of view"
    torch.testing.assert_close(m2[0] + 0.5, m2_ref[:, 0])
    torch.testing.assert_close(depths[0], depths_ref[:, 0])
    torch.testing.assert_close(conics[0], conics_ref[:, 0])


def _one(z, offset, sigma, opacity, eps2d=0.0):
    """One isotropic Gaussian on the ray +x from the origin, at depth z, moved ``offset`` along +y."""
    o = torch.zeros(1, 1, 3, dtype=D)
    d = torch.tensor([[[1.0, 0.0, 0.0]]], dtype=D)
    mean = torch.tensor([[[[z, offset, 0.0]]]], dtype=D)
    quats = torch.randn(1, 1, 1, 4, dtype=D)  # any rotation of an isotropic Gaussian
    m2, conics, depths = project(mean, quats, torch.full((1, 1, 1, 3), sigma, dtype=D), o, ray_frames(d), eps2d)
    return footprint_alpha(m2, conics, torch.full((1, 1, 1), opacity, dtype=D)), depths


def test_isotropic_gaussian_head_on_gives_its_opacity_and_depth():
    alpha, depth = _one(z=7.0, offset=0.0, sigma=0.4, opacity=0.6)
    torch.testing.assert_close(alpha, torch.full_like(alpha, 0.6))
    torch.testing.assert_close(depth, torch.full_like(depth, 7.0))


@pytest.mark.parametrize("eps2d", [0.0, 1e-3])
def test_off_axis_footprint_is_the_analytic_ewa_value(eps2d):
    """Offset u = y / z off the axis: J J^T has diagonal (1 / z^2 + y^2 / z^4) along the offset, 1 / z^2 across,
    so alpha = o exp(-u^2 / (2 (sigma^2 (1 / z^2 + y^2 / z^4) + eps2d)))."""
    z, y, s, op = 5.0, 0.3, 0.25, 0.8
    alpha, depth = _one(z, y, s, op, eps2d)
    var = s**2 * (1 / z**2 + y**2 / z**4) + eps2d
    expected = op * math.exp(-0.5 * (y / z) ** 2 / var)
    torch.testing.assert_close(alpha.item(), expected)
    assert depth.item() == pytest.approx(z)
    far, _ = _one(z, 3 * y, s, op, eps2d)
    assert far.item() < alpha.item() < op


def test_two_gaussians_composite_front_to_back_whatever_their_order():
    alphas = torch.tensor([[0.3, 0.6]], dtype=D)  # listed back (z = 9) first
    depths = torch.tensor([[9.0, 4.0]], dtype=D)
    w, z, order = composite_sorted(alphas, depths, torch.ones(1, 2, dtype=torch.bool))
    torch.testing.assert_close(z, torch.tensor([[4.0, 9.0]], dtype=D))
    torch.testing.assert_close(w, torch.tensor([[0.6, 0.4 * 0.3]], dtype=D))
    assert order.tolist() == [[1, 0]]


def test_compositing_follows_gsplat_rules():
    ones = torch.ones(1, 4, dtype=torch.bool)
    z = torch.arange(1.0, 5.0, dtype=D)[None]
    # alphas below 1/255 are skipped (the next Gaussian sees T = 1)
    w, _, _ = composite_sorted(torch.tensor([[0.003, 0.5, 0.5, 0.5]], dtype=D), z, ones)
    torch.testing.assert_close(w, torch.tensor([[0.0, 0.5, 0.25, 0.125]], dtype=D))
    # the Gaussian that would leave T <= 1e-4 is not composited, nor anything behind it
    w, _, _ = composite_sorted(torch.tensor([[ALPHA_MAX, 0.95, 0.5, 0.5]], dtype=D), z, ones)
    torch.testing.assert_close(w, torch.tensor([[ALPHA_MAX, 0.0, 0.0, 0.0]], dtype=D))
    # invalid Gaussians are transparent
    w, _, _ = composite_sorted(torch.full((1, 4), 0.5, dtype=D), z, torch.tensor([[True, False, True, True]]))
    torch.testing.assert_close(w, torch.tensor([[0.5, 0.0, 0.25, 0.125]], dtype=D))
    alpha, _ = _one(z=3.0, offset=0.0, sigma=0.5, opacity=1.0)
    assert alpha.item() == ALPHA_MAX


def test_splatting_gradcheck_float64():
    o, d, means, quats, scales = _random_gaussians(r=2, k=3, seed=3)
    opac = torch.tensor([[[0.3, 0.5, 0.7], [0.6, 0.4, 0.2]]], dtype=D)
    rgb = torch.rand(1, 2, 3, 3, dtype=D, generator=torch.Generator().manual_seed(1))
    frames = ray_frames(d)

    def fn(means, quats, scales, opac, rgb):
        m2, conics, depths = project(means, quats, scales, o, frames, 1e-3)
        w, z, order = composite_sorted(footprint_alpha(m2, conics, opac), depths, torch.ones_like(depths).bool())
        c = torch.einsum("brk,brkc->brc", w, rgb.gather(-2, order[..., None].expand(*order.shape, 3)))
        return (w * z).sum(-1), c

    inputs = [t.clone().requires_grad_() for t in (means, quats, scales, opac, rgb)]
    assert torch.autograd.gradcheck(fn, inputs)


# ----- field and module -------------------------------------------------------------------------------
def _renderer(lookup="fast", c=4, **kw):
    torch.manual_seed(0)
    return GaussianRenderer(GaussianField(in_channels=c, lookup=lookup), n_samples=12, n_importance=4, **kw)


def test_field_outputs_stay_in_their_ranges():
    vol, rays = module_inputs()
    field = GaussianField(in_channels=4).double()
    t = torch.linspace(1.5, 7.0, 6, dtype=D)
    anchors = rays.origins[:, :, None] + t[:, None] * rays.directions[:, :, None]
    with torch.no_grad():  # large weights: outputs reach the ends of their ranges
        for p in field.parameters():
            p.mul_(50.0)
    g = field.query(field.prepare(vol), anchors, rays.directions, need_rgb=True)
    assert isinstance(g, GaussianParams) and g.means.shape == (2, 10, 6, 3) and g.rgb.shape == (2, 10, 6, 3)
    offset = (g.means - anchors).abs()
    assert torch.all(offset <= 0.5 + 1e-12) and offset.max() > 0.45  # 0.5 voxel of 1 m
    assert torch.all((g.scales >= 0.05 - 1e-12) & (g.scales <= 1.0 + 1e-12))
    torch.testing.assert_close(g.quats.norm(dim=-1), torch.ones(2, 10, 6, dtype=D))
    assert torch.all((g.opacities >= 0) & (g.opacities <= 1)) and torch.all((g.rgb >= 0) & (g.rgb <= 1))
    assert torch.sigmoid(GaussianField(in_channels=4).geometry.bias[-1]).item() == pytest.approx(0.1)


def test_renderer_shapes_padding_and_gradients():
    vol, rays = module_inputs()
    r = _renderer().double().train()
    feat = vol.features.clone().requires_grad_()
    out = r(VoxelVolume(feat, vol.grid), rays, need_rgb=True, generator=torch.Generator().manual_seed(0))
    assert out.depth.shape == (2, 10) and out.weights.shape == (2, 10, 16) and out.rgb.shape == (2, 10, 3)
    assert torch.all(out.weights[1, -2:] == 0) and torch.all(out.depth[1, -2:] == 0)
    assert torch.all(out.weights >= 0) and torch.all(out.accumulation <= 1 + 1e-12)
    assert torch.all(out.t_mid[..., 1:] >= out.t_mid[..., :-1])  # depth order
    ((out.depth - rays.depth).abs().mean() + (out.rgb - rays.rgb).abs().mean()).backward()
    assert feat.grad.abs().sum() > 0
    for name, p in r.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_renderer_determinism_chunking_and_lookups():
    vol, rays = module_inputs()
    r = _renderer().double().train()
    a = r(vol, rays, generator=torch.Generator().manual_seed(5))
    b = r(vol, rays, generator=torch.Generator().manual_seed(5))
    c = r(vol, rays, generator=torch.Generator().manual_seed(6))
    torch.testing.assert_close(a.depth, b.depth)
    assert not torch.allclose(a.depth, c.depth)
    r.eval()
    e = r(vol, rays, need_rgb=True)
    chunked = r.render_chunked(vol, rays, chunk_rays=3, need_rgb=True)
    torch.testing.assert_close(chunked.depth, e.depth.detach())
    torch.testing.assert_close(chunked.rgb, e.rgb.detach())
    ref = _renderer(lookup="reference").double().eval()
    ref.load_state_dict(r.state_dict())
    f = ref(vol, rays, need_rgb=True)
    torch.testing.assert_close(f.depth, e.depth, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(f.rgb, e.rgb, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("recompute", ["splat", "all"])
def test_recomputed_chunks_give_the_same_values_and_gradients(recompute, monkeypatch):
    """Chunks of 3 rays recomputed in backward: outputs and every gradient as without recomputation."""
    import unipad.renderers.gaussian as gaussian

    vol, rays = module_inputs()

    def run(chunk):
        monkeypatch.setattr(gaussian, "CHUNK_RAYS", chunk)
        r = _renderer(recompute=recompute).double().train()
        feat = vol.features.clone().requires_grad_()
        out = r(VoxelVolume(feat, vol.grid), rays, need_rgb=True, generator=torch.Generator().manual_seed(0))
        (out.depth.sum() + out.rgb.sum()).backward()
        return out, feat.grad, [p.grad for p in r.parameters()]

    (a, ga, pa), (b, gb, pb) = run(3), run(10**6)
    torch.testing.assert_close(a.depth, b.depth)
    torch.testing.assert_close(a.rgb, b.rgb)
    torch.testing.assert_close(ga, gb)
    for x, y in zip(pa, pb):
        torch.testing.assert_close(x, y)


def test_opaque_wall_of_gaussians_renders_its_depth():
    """A field that moves the Gaussians of anchors within 0.3 m of the plane x = 6 onto the plane (opaque) and
    leaves the others nearly transparent renders depth 6 / d_x and the wall's colour along each ray."""
    o = torch.zeros(1, 4, 3, dtype=D)
    d = torch.nn.functional.normalize(torch.tensor([[[1.0, 0.0, 0.0], [1.0, 0.2, 0.0], [1.0, -0.3, 0.1],
                                                      [1.0, 0.1, -0.1]]], dtype=D), dim=-1)

    def wall(anchors, dirs, rgb):
        k = anchors.shape[:-1]
        near_wall = (6.0 - anchors[..., 0]).abs() < 0.3
        on_wall = o[:, :, None] + (6.0 / dirs[..., 0])[..., None, None] * dirs[:, :, None]
        means = torch.where(near_wall[..., None], on_wall.expand_as(anchors), anchors)
        opac = torch.where(near_wall, 0.99, 1e-4).to(D)
        quats = torch.tensor([1.0, 0, 0, 0], dtype=D).expand(*k, 4)
        colour = torch.tensor([0.2, 0.5, 0.9], dtype=D).expand(*k, 3) if rgb else None
        return GaussianParams(means, torch.full((*k, 3), 0.1, dtype=D), quats, opac, colour)

    out = render_gaussian(RenderQuery(wall, GRID, o, d, need_rgb=True), n_samples=400, n_importance=0, near=1.0)
    torch.testing.assert_close(out.depth, 6.0 / d[..., 0])
    torch.testing.assert_close(out.rgb, torch.tensor([0.2, 0.5, 0.9], dtype=D).expand(1, 4, 3) * out.accumulation[
        ..., None])
    assert torch.all(out.accumulation >= 0.99 - 1e-12)  # a second 0.99 would leave T = 1e-4: gsplat stops


def test_bad_arguments():
    with pytest.raises(ValueError, match="eps2d"):
        GaussianRenderer(GaussianField(), eps2d=0.0)
    with pytest.raises(ValueError, match="backend"):
        GaussianRenderer(GaussianField(), backend="optix")
    with pytest.raises(ValueError, match="recompute"):
        GaussianRenderer(GaussianField(), recompute="none")
    with pytest.raises(ValueError, match="max_scale"):
        GaussianField(min_scale=1.0, max_scale=0.5)
    with pytest.raises(ValueError, match="init_opacity"):
        GaussianField(init_opacity=1.0)
    with pytest.raises(ValueError, match="max_offset"):
        GaussianField(max_offset=float("inf"))
    vol, rays = module_inputs(torch.float32)
    with pytest.raises(ValueError, match="features"):
        _renderer(c=8)(vol, rays)
    with pytest.raises(ValueError, match="need_gradients"):
        _renderer().float()(vol, rays, need_gradients=True)
    with pytest.raises(ValueError, match="CUDA"):
        _renderer(backend="gsplat").float()(vol, rays)
    assert _renderer(backend="auto").resolved_backend(torch.device("cpu")) == "torch"


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_gsplat_backend_matches_the_torch_path_on_cuda():
    pytest.importorskip("gsplat")
    vol, rays = module_inputs(torch.float32)
    dev = torch.device("cuda")
    vol = VoxelVolume(vol.features.to(dev), vol.grid)
    rays = type(rays)(**{f.name: None if getattr(rays, f.name) is None else getattr(rays, f.name).to(dev)
                         for f in dataclasses.fields(rays)})
    a = _renderer().to(dev).eval()
    b = _renderer(backend="gsplat").to(dev).eval()
    ta, tb = a(vol, rays, need_rgb=True), b(vol, rays, need_rgb=True)
    torch.testing.assert_close(tb.depth, ta.depth, atol=1e-3, rtol=1e-3)
    torch.testing.assert_close(tb.rgb, ta.rgb, atol=1e-3, rtol=1e-3)


# ----- real runs --------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("modality", ["lidar", "camera"])
def test_train_smoke_with_gaussians(test_cfg, modality):
    from unipad.app.run import train

    metrics = train(test_cfg(f"modality={modality}", "renderer=gaussian", "logger=none"))
    assert math.isfinite(metrics["val/loss_depth"])
    if modality == "camera":
        assert math.isfinite(metrics["val/rgb_psnr"])
