"""NeuS upsampling: fixed-variance weights and new edges near the surface."""
import pytest
import torch

from unipad.geometry import VolumeGrid
from unipad.renderers.sampling.neus_upsampling import fixed_variance_weights, neus_upsample
from unipad.renderers.sampling.samples import RaySamples
from unipad.renderers.sampling.stratified import stratified_edges

D = torch.float64
GRID = VolumeGrid([-10.0, -10.0, -2.0, 10.0, 10.0, 2.0], [1.0, 1.0, 1.0])


def _plane(depth: float, scale: float):
    """SDF (normalised units) of a wall facing rays along +x at x = depth (rgb carries t along)."""
    return lambda t: RaySamples(t, (depth - t) * scale, rgb=t[..., None].expand(*t.shape, 3))


def test_fixed_variance_weights_peak_at_the_crossing():
    scale = GRID.scene_scale
    edges = torch.linspace(1.0, 10.0, 19, dtype=D)[None]  # 0.5 m intervals
    sdf = _plane(6.2, scale)(edges).sdf
    w = fixed_variance_weights(sdf, edges, 64.0 * 8, scale)
    assert int(w.argmax()) == 10  # interval [6.0, 6.5]
    assert float(w.sum()) <= 1.0 + 1e-4  # the official estimator adds 1e-5 per interval to alpha


@pytest.mark.parametrize("steps", [1, 2, 3])
def test_neus_upsample_concentrates_near_surface(steps):
    scale = GRID.scene_scale
    depth = torch.tensor([[3.3, 6.7, 8.1]], dtype=D)
    fn = lambda t: RaySamples(t, (depth[..., None] - t) * scale, rgb=t[..., None].expand(*t.shape, 3))  # noqa: E731
    edges = stratified_edges(torch.ones(1, 3, dtype=D), torch.full((1, 3), 10.0, dtype=D), 18)
    kw = dict(n_importance=12, up_sample_steps=steps, base_variance=64.0, scene_scale=scale)
    out_t, vals = neus_upsample(fn(edges), fn, **kw)
    assert out_t.shape == (1, 3, 19 + 12)
    assert torch.all(out_t[..., 1:] >= out_t[..., :-1])
    torch.testing.assert_close(vals.t, out_t)
    torch.testing.assert_close(vals.rgb[..., 0], out_t)  # values travel with their samples
    new = out_t.numel() - edges.numel()
    near = ((out_t - depth[..., None]).abs() < 0.5).sum() - ((edges - depth[..., None]).abs() < 0.5).sum()
    assert near >= 0.75 * new  # most new samples land within 0.5 m of the surface
    # without values for the last step (callers that evaluate midpoints afterwards)
    t_only, none = neus_upsample(fn(edges), fn, evaluate_last=False, **kw)
    assert none is None and t_only.shape == out_t.shape
    torch.testing.assert_close(t_only, out_t)


def test_neus_upsample_without_importance_is_identity():
    edges = torch.linspace(1, 5, 5, dtype=D)[None]
    vals = RaySamples(edges, torch.zeros_like(edges))
    t, v = neus_upsample(vals, lambda t: RaySamples(t, t), 0, 1, 64.0, 0.1)
    assert t is edges and v is vals
