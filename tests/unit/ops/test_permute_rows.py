"""permute_rows: x[idx] for a permutation, values and gradient, with a gather backward."""
import torch

from unipad.ops.permute_rows import permute_rows


def test_equals_indexing_values_and_gradient():
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(7, 3, dtype=torch.float64, generator=gen, requires_grad=True)
    idx = torch.randperm(7, generator=gen)
    inv = torch.empty_like(idx)
    inv[idx] = torch.arange(7)
    g = torch.randn(7, 3, dtype=torch.float64, generator=gen)
    out = permute_rows(x, idx, inv)
    assert torch.equal(out, x[idx])
    (ga,) = torch.autograd.grad(out, x, g)
    (gb,) = torch.autograd.grad(x[idx], x, g)
    assert torch.equal(ga, gb)
    assert torch.equal(ga[idx[0]], g[0])  # known answer: output row 0 came from input row idx[0]
