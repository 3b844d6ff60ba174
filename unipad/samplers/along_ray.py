"""Sample positions along rays: [near, far] interval, stratified edges, NeuS importance upsampling.

All functions are batched over leading dims [B, R] (no loop over rays) and pure: the upsampler
takes an ``evaluate`` callable mapping edge distances [B, R, K] to per-sample values, so it runs
with the neural field or with an analytic SDF in tests. Distances t are metres along unit rays;
SDF values and the fixed upsampling sharpness are in the normalised scene frame, so interval
lengths are converted with ``scene_scale``.

Sampling follows the official ``NeuSSampler`` (72 stratified + 24 importance samples in one
step with a fixed base variance of 64 * 2**step), expressed on interval *edges*: n_samples
intervals have n_samples + 1 edges, each upsampling step adds new edges, and the final
n_samples + n_importance intervals lie between consecutive sorted edges.
"""
from __future__ import annotations

from typing import Callable

import torch

from unipad.geometry import VolumeGrid

__all__ = [
    "ray_interval",
    "stratified_edges",
    "fixed_variance_weights",
    "sample_pdf",
    "merge_sorted",
    "neus_upsample",
]


def _uniform(shape: tuple[int, ...], like: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """U[0, 1) of ``like``'s dtype and device, drawn on the generator's device (CPU streams on GPU runs)."""
    device = like.device if generator is None else generator.device
    return torch.rand(shape, dtype=like.dtype, device=device, generator=generator).to(like.device)


def ray_interval(
    grid: VolumeGrid, origins: torch.Tensor, directions: torch.Tensor, near: float = 1.0
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """[near, far] of each ray: from max(near, box entry) to the box exit.

    Args:
        grid: the volume grid (its box bounds the rays).
        origins: [..., 3] ray origins, metres.
        directions: [..., 3] unit directions.
        near: minimum distance, metres.

    Returns:
        (t_near [...], t_far [...], hit [...] bool). Rays that miss the box (or leave it before
        ``near``) get hit=False and a dummy interval [t_near, t_near + 1] so that shapes and
        values stay finite; renderers zero their weights.
    """
    t_in, t_out = grid.ray_clip(origins, directions)
    t_near = t_in.clamp_min(near)
    hit = t_out > t_near
    t_far = torch.where(hit, t_out, t_near + 1.0)
    return t_near, t_far, hit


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
        u = _uniform(shape, t_near, generator)
        centres = 0.5 * (bins[..., 1:] + bins[..., :-1])
        upper = torch.cat([centres, bins[..., -1:]], -1)
        lower = torch.cat([bins[..., :1], centres], -1)
        bins = lower + (upper - lower) * u
    return t_near[..., None] + (t_far - t_near)[..., None] * bins


def fixed_variance_weights(sdf: torch.Tensor, edges: torch.Tensor, inv_s: float, scene_scale: float) -> torch.Tensor:
    """NeuS upsampling weights [..., S] from SDF at edges [..., S+1] with a fixed sharpness.

    The official estimator: the slope of each interval is (next - prev) / delta, replaced by
    the smaller of it and the previous interval's slope and clipped to [-1e3, 0] (robust where
    the ray passes a surface it does not cross), and section SDFs are extrapolated from the
    interval midpoint with it.
    """
    prev, nxt = sdf[..., :-1], sdf[..., 1:]
    deltas = (edges[..., 1:] - edges[..., :-1]) * scene_scale
    mid = 0.5 * (prev + nxt)
    slope = (nxt - prev) / (deltas + 1e-5)
    prev_slope = torch.cat([torch.zeros_like(slope[..., :1]), slope[..., :-1]], -1)
    slope = torch.minimum(slope, prev_slope).clamp(-1e3, 0.0)
    prev_est = mid - slope * deltas * 0.5
    next_est = mid + slope * deltas * 0.5
    prev_cdf = torch.sigmoid(prev_est * inv_s)
    next_cdf = torch.sigmoid(next_est * inv_s)
    alpha = ((prev_cdf - next_cdf + 1e-5) / (prev_cdf + 1e-5)).clamp(0.0, 1.0)
    trans = torch.cat([torch.ones_like(alpha[..., :1]), torch.cumprod(1.0 - alpha + 1e-7, -1)[..., :-1]], -1)
    return alpha * trans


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
        u = (base + _uniform(shape, edges, generator)) / n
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


def merge_sorted(
    t_a: torch.Tensor, values_a: dict[str, torch.Tensor], t_b: torch.Tensor, values_b: dict[str, torch.Tensor]
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Merge two sample sets along the last sample dim, sorted by distance.

    Args:
        t_a, t_b: [..., Ka], [..., Kb] distances.
        values_a, values_b: same keys; tensors [..., K] or [..., K, D] aligned with t.

    Returns:
        (t [..., Ka+Kb] sorted, values gathered in the same order).
    """
    t, order = torch.sort(torch.cat([t_a, t_b], -1), dim=-1)
    merged = {}
    for key in values_a:
        v = torch.cat([values_a[key], values_b[key]], t.dim() - 1)
        idx = order
        if v.dim() > t.dim():
            idx = order.reshape(*order.shape, *([1] * (v.dim() - t.dim()))).expand(*order.shape, *v.shape[t.dim() :])
        merged[key] = v.gather(t.dim() - 1, idx)
    return t, merged


def neus_upsample(
    edges: torch.Tensor,
    values: dict[str, torch.Tensor],
    evaluate: Callable[[torch.Tensor], dict[str, torch.Tensor]],
    n_importance: int,
    up_sample_steps: int,
    base_variance: float,
    scene_scale: float,
    jitter: bool = False,
    generator: torch.Generator | None = None,
    single_jitter: bool = True,
    evaluate_last: bool = True,
) -> tuple[torch.Tensor, dict[str, torch.Tensor] | None]:
    """NeuS importance upsampling: add ``n_importance`` edges near the surface.

    Step i (of ``up_sample_steps``) weights the current intervals with the fixed sharpness
    ``base_variance * 2**i`` (:func:`fixed_variance_weights` on ``values["sdf"]``, detached),
    draws n_importance // up_sample_steps new edges by inverse CDF (the last step takes the
    remainder), evaluates them with ``evaluate`` and merges them in distance order.

    Args:
        edges: [B, R, K] current edges (sorted).
        values: per-edge values, must contain "sdf" [B, R, K]; other entries [B, R, K, ...]
            are merged alongside (e.g. colour and gradients evaluated with the SDF).
        evaluate: t [B, R, k] -> dict with the same keys for the new edges.
        n_importance: total new edges (0 returns the inputs).
        up_sample_steps: number of steps (>= 1 when n_importance > 0).
        base_variance: fixed sharpness of step 0 (normalised units).
        scene_scale: metres -> normalised factor (interval lengths).
        jitter, generator, single_jitter: stratified inverse-CDF positions (training).
        evaluate_last: evaluate the last step's new edges too (False when the caller only needs
            the final edges, e.g. to evaluate interval midpoints afterwards).

    Returns:
        (edges [B, R, K + n_importance] sorted, values merged likewise, or None when
        ``evaluate_last`` is False).
    """
    if n_importance <= 0:
        return edges, values
    if up_sample_steps < 1:
        raise ValueError(f"up_sample_steps={up_sample_steps}: expected >= 1 when n_importance > 0")
    per_step = [n_importance // up_sample_steps] * up_sample_steps
    per_step[-1] += n_importance - sum(per_step)
    for step, n_new in enumerate(per_step):
        if n_new == 0:
            continue
        with torch.no_grad():
            w = fixed_variance_weights(values["sdf"].detach(), edges, base_variance * 2**step, scene_scale)
            t_new = sample_pdf(edges, w, n_new, jitter=jitter, generator=generator, single_jitter=single_jitter)
        if step == len(per_step) - 1 and not evaluate_last:
            return torch.sort(torch.cat([edges, t_new], -1), dim=-1)[0], None
        edges, values = merge_sorted(edges, values, t_new, evaluate(t_new))
    return edges, values
