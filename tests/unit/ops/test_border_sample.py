"""sample_border: grid_sample (bilinear, border, align_corners=False) with a splat for the input gradient."""
import pytest
import torch
import torch.nn.functional as F

from tests.conftest import torch_threads
from unipad.ops import native
from unipad.ops.border_sample import sample_border

needs_kernels = pytest.mark.skipif(not native.available(), reason="no C compiler: kernels not built")


def _grid(n, m, dtype, seed=0):
    gen = torch.Generator().manual_seed(seed)
    grid = torch.rand(n, m, 2, dtype=dtype, generator=gen) * 2.6 - 1.3  # inside, on and beyond the border
    grid[:, 0] = torch.tensor([-1.0, -1.0], dtype=dtype)  # the image corners exactly
    grid[:, 1] = torch.tensor([1.0, 1.0], dtype=dtype)
    grid[:, 2] = -2.0  # the invalid-point marker of project_to_sampling_grid
    return grid


def _value_and_grad(fn, feat, grid, g):
    x = feat.clone().requires_grad_()
    out = fn(x, grid)
    (grad,) = torch.autograd.grad(out, x, g)
    return out, grad


def _reference(x, grid):
    return F.grid_sample(x, grid[:, None], mode="bilinear", padding_mode="border", align_corners=False)[:, :, 0]


@needs_kernels
@pytest.mark.parametrize("hw", [(1, 1), (1, 5), (3, 6), (7, 4), (24, 48)])
@pytest.mark.parametrize("threads", [1, 2])
def test_values_and_gradient_equal_grid_sample(hw, threads):
    n, c, m = 3, 5, 301
    gen = torch.Generator().manual_seed(1)
    feat = torch.randn(n, c, *hw, dtype=torch.float64, generator=gen)
    grid = _grid(n, m, torch.float64)
    g = torch.randn(n, c, m, dtype=torch.float64, generator=gen)
    ref, gref = _value_and_grad(_reference, feat, grid, g)
    with torch_threads(threads):
        out, gout = _value_and_grad(sample_border, feat, grid, g)
    assert out.grad_fn.__class__.__name__.startswith("_BorderSampleFn")  # the splat path ran
    torch.testing.assert_close(out, ref, rtol=0, atol=0)  # the forward is grid_sample itself
    torch.testing.assert_close(gout, gref, rtol=1e-12, atol=1e-12)


@needs_kernels
def test_border_corners_known_answer():
    # a 2 x 3 map: x = 0.5 * 3 / 2 + 1 = 1.75, y = 0 * 2 / 2 + 0.5 = 0.5 -> corners (y, x) (0, 1) (0, 2) (1, 1) (1, 2)
    idx, w = native.border_corners(torch.tensor([[[0.5, 0.0]]], dtype=torch.float64), 2, 3)
    assert idx[0, :4].tolist() == [1, 2, 4, 5] and w[0, :4].tolist() == [0.5 * 0.25, 0.5 * 0.75, 0.5 * 0.25, 0.5 * 0.75]
    assert w[0, 4:].abs().sum() == 0
    # top-right image corner: x clips to 2 (the far column is off the map: weight 0, the nw row), y to 0
    idx, w = native.border_corners(torch.tensor([[[1.0, -1.0]]], dtype=torch.float64), 2, 3)
    assert idx[0, :4].tolist() == [2, 2, 5, 2] and w[0, :4].tolist() == [1.0, 0.0, 0.0, 0.0]


def test_without_kernels_or_with_a_grid_gradient_it_is_grid_sample(monkeypatch):
    feat = torch.randn(2, 3, 4, 5, dtype=torch.float64, requires_grad=True)
    grid = _grid(2, 50, torch.float64)
    ref = _reference(feat, grid)
    monkeypatch.setattr(native, "usable", lambda *t: False)
    assert torch.equal(sample_border(feat, grid), ref)
    monkeypatch.undo()
    out = sample_border(feat, grid.clone().requires_grad_())
    assert not out.grad_fn.__class__.__name__.startswith("_BorderSampleFn") and torch.equal(out, ref)
