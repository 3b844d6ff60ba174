"""Stratified interval edges."""
import pytest
import torch

from unipad.renderers.sampling.stratified import stratified_edges

D = torch.float64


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
