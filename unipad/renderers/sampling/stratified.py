"""Stratified positions in an interval: the edges of equal intervals, or one point per equal bin."""
from __future__ import annotations

import torch

__all__ = ["stratified_edges", "stratified_points", "uniform01"]


def uniform01(shape: tuple[int, ...], like: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """U[0, 1) of ``like``'s dtype and device, drawn on the generator's device (CPU streams on GPU runs)."""
    device = like.device if generator is None else generator.device
    return torch.rand(shape, dtype=like.dtype, device=device, generator=generator).to(like.device)


def stratified_edges(
    t_near: torch.Tensor,
    t_far: torch.Tensor,
    n_samples: int,
    jitter: bool = False,
    generator: torch.Generator | None = None,
    single_jitter: bool = True,
) -> torch.Tensor:
    """Edges of ``n_samples`` intervals partitioning [t_near, t_far].

    Without jitter the edges are uniform (linspace). With jitter each edge moves uniformly
    between the midpoints of its neighbouring uniform intervals (the first and last stay
    within half an interval of near/far), as the official stratified sampler does;
    ``single_jitter`` uses one random offset per ray.

    Args:
        t_near, t_far: [...] interval per ray (metres).
        n_samples: number of intervals (>= 1).
        jitter: stratified jitter (training).
        generator: random stream for the jitter.
        single_jitter: one offset per ray instead of one per edge.

    Returns:
        [..., n_samples + 1] increasing edge distances.
    """
    if n_samples < 1:
        raise ValueError(f"n_samples={n_samples}: expected >= 1")
    bins = torch.linspace(0.0, 1.0, n_samples + 1, dtype=t_near.dtype, device=t_near.device)
    bins = bins.expand(*t_near.shape, n_samples + 1)
    if jitter:
        shape = (*t_near.shape, 1) if single_jitter else (*t_near.shape, n_samples + 1)
        u = uniform01(shape, t_near, generator)
        centres = 0.5 * (bins[..., 1:] + bins[..., :-1])
        upper = torch.cat([centres, bins[..., -1:]], -1)
        lower = torch.cat([bins[..., :1], centres], -1)
        bins = lower + (upper - lower) * u
    return t_near[..., None] + (t_far - t_near)[..., None] * bins


def stratified_points(
    t_lo: torch.Tensor,
    t_hi: torch.Tensor,
    n: int,
    jitter: bool = False,
    generator: torch.Generator | None = None,
    single_jitter: bool = True,
) -> torch.Tensor:
    """``n`` points in [t_lo, t_hi]: bin centres, or one uniform draw per bin with ``jitter``.

    Args:
        t_lo, t_hi: [...] interval ends (metres).
        n: number of points (>= 1).
        jitter, generator: random position in each of the n equal bins (training).
        single_jitter: one offset per ray instead of one per bin.

    Returns:
        [..., n] increasing distances.
    """
    if n < 1:
        raise ValueError(f"n={n}: expected >= 1")
    base = torch.arange(n, dtype=t_lo.dtype, device=t_lo.device)
    if jitter:
        shape = (*t_lo.shape, 1) if single_jitter else (*t_lo.shape, n)
        u = (base + uniform01(shape, t_lo, generator)) / n
    else:
        u = ((base + 0.5) / n).expand(*t_lo.shape, n)
    return t_lo[..., None] + (t_hi - t_lo)[..., None] * u
