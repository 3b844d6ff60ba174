"""Inverse-CDF sampling of a piecewise-constant density along rays."""
from __future__ import annotations

import torch

from unipad.renderers.sampling.stratified import uniform01

__all__ = ["sample_pdf"]


def sample_pdf(
    edges: torch.Tensor,
    weights: torch.Tensor,
    n: int,
    jitter: bool = False,
    generator: torch.Generator | None = None,
    single_jitter: bool = True,
    eps: float = 1e-5,
) -> torch.Tensor:
    """Inverse-CDF samples of the piecewise-constant density given by ``weights`` on ``edges``.

    Args:
        edges: [..., S+1] increasing bin edges.
        weights: [..., S] non-negative bin weights (rays with ~zero total are sampled uniformly).
        n: number of samples.
        jitter: stratified random positions u = (i + xi) / n (else u = (i + 0.5) / n).
        generator: random stream for the jitter.
        single_jitter: one xi per ray.

    Returns:
        [..., n] sample distances, non-decreasing along the last dim, detached.
    """
    edges, weights = edges.detach(), weights.detach()
    total = weights.sum(-1, keepdim=True)
    pad = torch.relu(eps - total)
    weights = weights + pad / weights.shape[-1]
    pdf = weights / (total + pad)
    cdf = torch.cumsum(pdf, -1).clamp_max(1.0)
    cdf = torch.cat([torch.zeros_like(cdf[..., :1]), cdf], -1)  # [..., S+1]
    base = torch.arange(n, dtype=edges.dtype, device=edges.device)
    if jitter:
        shape = (*edges.shape[:-1], 1) if single_jitter else (*edges.shape[:-1], n)
        u = (base + uniform01(shape, edges, generator)) / n
    else:
        u = ((base + 0.5) / n).expand(*edges.shape[:-1], n)
    u = u.contiguous()
    inds = torch.searchsorted(cdf.contiguous(), u, right=True)
    last = edges.shape[-1] - 1
    below = (inds - 1).clamp(0, last)
    above = inds.clamp(0, last)
    cdf_lo, cdf_hi = cdf.gather(-1, below), cdf.gather(-1, above)
    t_lo, t_hi = edges.gather(-1, below), edges.gather(-1, above)
    denom = cdf_hi - cdf_lo
    denom = torch.where(denom < eps, torch.ones_like(denom), denom)
    frac = ((u - cdf_lo) / denom).clamp(0.0, 1.0)
    return t_lo + frac * (t_hi - t_lo)
