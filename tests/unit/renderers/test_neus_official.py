"""The official NeuS opacity and depth (cos_at=start, depth_at=start, depth_clip=frame) against a
straightforward float64 reference written here, and the frame-wide depth clip on known answers."""
import pytest
import torch

from tests.unit.renderers.helpers import module_inputs
from unipad.fields.sdf_field import SDFField
from unipad.renderers.compositing import expected_depth
from unipad.renderers.neus import NeuSRenderer
from unipad.renderers.sampling.interval import ray_interval
from unipad.types import VoxelVolume

OFFICIAL = {"alpha": "cos", "cos_at": "start", "depth_at": "start", "depth_clip": "frame"}


def _renderer(lookup: str) -> NeuSRenderer:
    torch.manual_seed(0)
    field = SDFField(in_channels=4, sdf_width=8, rgb_width=8, geo_feat_dim=4, lookup=lookup)
    return NeuSRenderer(field, n_samples=16, n_importance=8, **OFFICIAL).double().eval()


def _reference(r: NeuSRenderer, vol: VoxelVolume, rays, t_mid: torch.Tensor):
    """The official head's arithmetic, spelled out: field at the interval starts, sections extrapolated
    from there with the cosine, alpha = (sig(s prev) - sig(s next)) / sig(s prev) (no log space),
    w = alpha * prod(1 - alpha), depth = sum w t_start / sum w clipped to the frame's sample range."""
    o, d = rays.origins, rays.directions
    t_near, _, hit = ray_interval(vol.grid, o, d, r.near)
    mask = hit & rays.valid
    edges = [t_near]  # the renderer's edges from its midpoints: e_{k+1} = 2 m_k - e_k
    for k in range(t_mid.shape[-1]):
        edges.append(2.0 * t_mid[..., k] - edges[-1])
    edges = torch.stack(edges, -1)
    starts, deltas = edges[..., :-1], (edges[..., 1:] - edges[..., :-1]) * vol.grid.scene_scale
    out = r.field.query(r.field.prepare(vol), o[..., None, :] + starts[..., None] * d[..., None, :], d, True, True)
    cos = (out.gradients * d[..., None, :]).sum(-1)
    half = -torch.relu(-cos) * deltas * 0.5
    s = r.inv_s()
    prev, nxt = torch.sigmoid((out.sdf - half) * s), torch.sigmoid((out.sdf + half) * s)
    alpha = ((prev - nxt) / prev).clip(0.0, 1.0)
    trans = torch.cumprod(torch.cat([torch.ones_like(alpha[..., :1]), 1.0 - alpha[..., :-1]], -1), -1)
    w = alpha * trans * mask[..., None]
    acc = w.sum(-1)
    depth = (w * starts).sum(-1) / (acc + 1e-10)
    # the frame's range: every sample of its rendered rays
    depth = torch.stack([x.clamp(t[m].min(), t[m].max()) for x, t, m in zip(depth, starts, mask)])
    depth = torch.where(acc > 0, depth, torch.zeros_like(depth))
    return depth, (w[..., None] * out.rgb).sum(-2)


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    a, b = a.detach(), b.detach()
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-30))


def test_official_cos_fast_path_equals_the_reference_in_float64():
    vol, rays = module_inputs()
    fast, ref = _renderer("fast"), _renderer("reference")
    with torch.no_grad():  # sharper than at init, so the weights concentrate as in training
        fast.variance.fill_(0.45)
        ref.variance.fill_(0.45)
    feat = vol.features.clone().requires_grad_()
    out = fast(VoxelVolume(feat, vol.grid), rays, need_rgb=True)
    params = [feat, *fast.parameters()]
    g_fast = torch.autograd.grad(out.depth.sum() + out.rgb.sum(), params)
    feat_r = vol.features.clone().requires_grad_()
    depth, rgb = _reference(ref, VoxelVolume(feat_r, vol.grid), rays, out.t_mid.detach())
    g_ref = torch.autograd.grad(depth.sum() + rgb.sum(), [feat_r, *ref.parameters()])
    assert _rel(out.depth, depth) <= 1e-6 and _rel(out.rgb, rgb) <= 1e-6
    assert out.depth[rays.valid].min() > 0  # every valid ray rendered a depth
    for (name, _), a, b in zip([("features", None), *fast.named_parameters()], g_fast, g_ref):
        assert _rel(a, b) <= 1e-6, name
    # the choices act: midpoints and the per-ray clip give another depth on the same field
    mid = NeuSRenderer(fast.field, n_samples=16, n_importance=8, alpha="cos").double().eval()
    mid.load_state_dict(fast.state_dict())
    assert _rel(mid(vol, rays).depth, depth.detach()) > 1e-3


def test_frame_clip_known_answer():
    """A ray with (almost) no weight falls below its samples: the ray clip returns its own nearest
    sample (5 m), the frame clip the nearest sample of the frame's rendered rays (1 m; the padded
    third ray's 0.5 m does not count)."""
    t = torch.tensor([[[1.0, 2.0], [5.0, 6.0], [0.5, 0.6]]], dtype=torch.float64)
    w = torch.tensor([[[0.5, 0.5], [1e-12, 0.0], [0.0, 0.0]]], dtype=torch.float64)
    rays = torch.tensor([[True, True, False]])
    ray = expected_depth(w, t, clip="ray")
    frame = expected_depth(w, t, clip="frame", rays=rays)
    torch.testing.assert_close(ray, torch.tensor([[1.5, 5.0, 0.0]], dtype=torch.float64))
    torch.testing.assert_close(frame, torch.tensor([[1.5, 1.0, 0.0]], dtype=torch.float64))
    # without a mask the padded ray's samples count
    torch.testing.assert_close(expected_depth(w, t, clip="frame")[0, 1], torch.tensor(0.5, dtype=torch.float64))


def test_official_choices_are_checked():
    for key, bad in (("cos_at", "end"), ("depth_at", "centre"), ("depth_clip", "batch")):
        with pytest.raises(ValueError, match=key):
            NeuSRenderer(SDFField(), **{key: bad})
    with pytest.raises(ValueError, match="depth_clip"):
        expected_depth(torch.ones(1, 2, 3), torch.ones(1, 2, 3), clip="batch")
