"""Samples along rays: merging keeps the values with their distances."""
import pytest
import torch

from unipad.renderers.sampling.samples import RaySamples, merge_sorted

D = torch.float64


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
