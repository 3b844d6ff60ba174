"""Inverse-CDF sampling."""
import torch

from unipad.renderers.sampling.pdf import sample_pdf

D = torch.float64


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
