"""Rendered depth from weights: the official normalised form and the paper's plain sum."""
import pytest
import torch

from tests.unit.renderers.helpers import render
from unipad.geometry import VolumeGrid
from unipad.renderers.compositing import expected_depth
from unipad.renderers.neus import render_neus
from unipad.types import FieldOutput

D = torch.float64


def test_ray_whose_weights_sum_below_one():
    t = torch.tensor([[2.0, 4.0, 6.0, 8.0]], dtype=D)
    w = torch.tensor([[0.0, 0.1, 0.3, 0.0]], dtype=D)  # sum 0.4
    # plain sum: 0.4 + 1.8 = 2.2 m, pulled far towards 0 from the surface near 5.5 m
    assert float(expected_depth(w, t, "sum")) == pytest.approx(2.2)
    # normalised: (0.4 + 1.8) / 0.4 = 5.5 m
    assert float(expected_depth(w, t, "normalized")) == pytest.approx(5.5)


def test_normalised_depth_is_clipped_to_the_samples_and_zero_without_weight():
    t = torch.tensor([[2.0, 4.0], [2.0, 4.0], [2.0, 4.0]], dtype=D)
    w = torch.tensor([[0.5, 0.5], [1e-30, 0.0], [0.0, 0.0]], dtype=D)
    d = expected_depth(w, t, "normalized")
    assert d[0] == pytest.approx(3.0)
    assert 2.0 <= float(d[1]) <= 4.0  # tiny weights: eps in the denominator, then clipped into [2, 4]
    assert float(d[2]) == 0.0  # no weight at all (padding ray / missing the volume)
    with pytest.raises(ValueError, match="depth_mode='mean'"):
        expected_depth(w, t, "mean")


def test_normalised_depth_gradient_reaches_every_weight():
    t = torch.tensor([[2.0, 4.0, 6.0]], dtype=D)
    w = torch.tensor([[0.1, 0.2, 0.1]], dtype=D, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: expected_depth(x, t, "normalized"), (w,))


def test_neus_renders_a_half_transparent_wall_at_its_depth_only_when_normalised():
    """A field whose SDF never crosses zero (a faint slab) gives weights summing well below 1: the plain
    sum renders a depth far in front of the weighted mass, the normalised depth renders it inside."""
    grid = VolumeGrid((-16.0, -16.0, -3.0, 16.0, 16.0, 3.0), (1.0, 1.0, 1.0))

    def slab(pts, dirs, grads, rgb):
        x = pts[..., 0] * grid.scene_scale
        c = 8.0 * grid.scene_scale
        sdf = 0.02 + 0.5 * (x - c).abs()  # minimum 0.02 > 0 at x = 8 m: never opaque
        return FieldOutput(sdf=sdf)

    o = torch.zeros(1, 1, 3, dtype=D)
    d = torch.tensor([[[1.0, 0.0, 0.0]]], dtype=D)
    kw = dict(inv_s=torch.tensor(50.0, dtype=D), n_samples=64, n_importance=16)
    summed = render(render_neus, slab, grid, o, d, depth_mode="sum", **kw)
    normed = render(render_neus, slab, grid, o, d, depth_mode="normalized", **kw)
    acc = float(summed.accumulation)
    assert 0.0 < acc < 0.9
    assert float(normed.depth) == pytest.approx(float(summed.depth) / acc, rel=1e-9)
    assert float(normed.depth) > float(summed.depth) + 1.0
