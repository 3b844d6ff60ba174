"""Along-ray sampling: interval clipping, stratified edges, PDF inversion, merging, NeuS upsampling."""
import pytest
import torch

from unipad.geometry import VolumeGrid
from unipad.renderers.sampling.interval import ray_interval
from unipad.renderers.sampling.neus_upsampling import fixed_variance_weights, neus_upsample
from unipad.renderers.sampling.pdf import sample_pdf
from unipad.renderers.sampling.samples import RaySamples, merge_sorted
from unipad.renderers.sampling.stratified import stratified_edges

D = torch.float64
GRID = VolumeGrid([-10.0, -10.0, -2.0, 10.0, 10.0, 2.0], [1.0, 1.0, 1.0])


def test_ray_interval_near_far_and_misses():
    o = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [-20.0, 0.0, 0.0], [0.0, 0.0, 5.0], [9.5, 0.0, 0.0]], dtype=D)
    d = torch.tensor([[1.0, 0, 0], [0, 0, 1.0], [1.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0]], dtype=D)
    t0, t1, hit = ray_interval(GRID, o, d, near=1.0)
    torch.testing.assert_close(t0[:3], torch.tensor([1.0, 1.0, 10.0], dtype=D))
    torch.testing.assert_close(t1[:3], torch.tensor([10.0, 2.0, 30.0], dtype=D))
    # above the box: miss; starts inside but leaves before near: miss (dummy interval of 1 m)
    assert hit.tolist() == [True, True, True, False, False]
    assert torch.all(t1 > t0)


def test_stratified_edges_eval_and_jitter():
    t0 = torch.tensor([1.0, 2.0], dtype=D)
    t1 = torch.tensor([5.0, 10.0], dtype=D)
    e = stratified_edges(t0, t1, 4)
    torch.testing.assert_close(e[0], torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0], dtype=D))
    for single in (True, False):
        a = stratified_edges(t0, t1, 4, jitter=True, generator=torch.Generator().manual_seed(3), single_jitter=single)
        b = stratified_edges(t0, t1, 4, jitter=True, generator=torch.Generator().manual_seed(3), single_jitter=single)
        torch.testing.assert_close(a, b)  # reproducible from the generator
        assert not torch.allclose(a, e)
        assert torch.all(a[..., 1:] >= a[..., :-1])  # still increasing
        width = ((t1 - t0) / 4)[:, None]
        assert torch.all((a - e).abs() <= 0.5 * width + 1e-12)  # within half an interval of uniform
        assert torch.all(a >= t0[:, None]) and torch.all(a <= t1[:, None])
    with pytest.raises(ValueError, match="n_samples"):
        stratified_edges(t0, t1, 0)


def test_sample_pdf_follows_weights():
    edges = torch.linspace(0.0, 10.0, 11, dtype=D).expand(3, 11)
    w = torch.zeros(3, 10, dtype=D)
    w[0, 4] = 1.0  # all mass in [4, 5]
    w[1] = 1.0  # uniform
    # w[2] = 0: degenerate, sampled uniformly
    t = sample_pdf(edges, w, 8)
    assert torch.all((t[0] >= 4.0) & (t[0] <= 5.0))
    torch.testing.assert_close(t[0], 4.0 + (torch.arange(8, dtype=D) + 0.5) / 8)
    torch.testing.assert_close(t[1], 10.0 * (torch.arange(8, dtype=D) + 0.5) / 8)
    torch.testing.assert_close(t[2], t[1])
    tj = sample_pdf(edges, w, 8, jitter=True, generator=torch.Generator().manual_seed(0))
    assert torch.all(tj[..., 1:] >= tj[..., :-1]) and torch.all((tj[0] >= 4.0) & (tj[0] <= 5.0))


def test_merge_sorted_keeps_values_aligned():
    ta = torch.tensor([[0.0, 2.0, 4.0]], dtype=D)
    tb = torch.tensor([[1.0, 3.5]], dtype=D)
    a = RaySamples(ta, ta * 10, gradients=torch.stack([ta, -ta, ta], -1))
    b = RaySamples(tb, tb * 10, gradients=torch.stack([tb, -tb, tb], -1))
    m = merge_sorted(a, b)
    torch.testing.assert_close(m.t, torch.tensor([[0.0, 1.0, 2.0, 3.5, 4.0]], dtype=D))
    torch.testing.assert_close(m.sdf, m.t * 10)
    torch.testing.assert_close(m.gradients, torch.stack([m.t, -m.t, m.t], -1))
    assert m.rgb is None
    with pytest.raises(ValueError, match="gradients"):
        merge_sorted(a, RaySamples(tb, tb * 10))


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
