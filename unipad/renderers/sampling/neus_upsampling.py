"""NeuS importance upsampling: new interval edges near the surface, with a fixed sharpness per step.

Follows the official ``NeuSSampler`` (72 stratified + 24 importance samples in one step with a
fixed base variance of 64 * 2**step), expressed on interval *edges*: n_samples intervals have
n_samples + 1 edges, each upsampling step adds new edges, and the final n_samples + n_importance
intervals lie between consecutive sorted edges. The upsampler takes an ``evaluate`` callable from
edge distances [B, R, k] to :class:`RaySamples`, so it runs with the neural field or with an
analytic SDF in tests.
"""
from __future__ import annotations

from collections.abc import Callable

import torch

from unipad.renderers.sampling.pdf import sample_pdf
from unipad.renderers.sampling.samples import RaySamples, merge_sorted

__all__ = ["fixed_variance_weights", "neus_upsample"]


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


def neus_upsample(
    samples: RaySamples,
    evaluate: Callable[[torch.Tensor], RaySamples],
    n_importance: int,
    up_sample_steps: int,
    base_variance: float,
    scene_scale: float,
    jitter: bool = False,
    generator: torch.Generator | None = None,
    single_jitter: bool = True,
    evaluate_last: bool = True,
) -> tuple[torch.Tensor, RaySamples | None]:
    """NeuS importance upsampling: add ``n_importance`` edges near the surface.

    Step i (of ``up_sample_steps``) weights the current intervals with the fixed sharpness
    ``base_variance * 2**i`` (:func:`fixed_variance_weights` on ``samples.sdf``, detached),
    draws n_importance // up_sample_steps new edges by inverse CDF (the last step takes the
    remainder), evaluates them with ``evaluate`` and merges them in distance order.

    Args:
        samples: the current edges (``t`` [B, R, K], sorted) and the values there; colour and
            gradients, where present, are merged alongside the SDF.
        evaluate: t [B, R, k] -> RaySamples at those distances, with the same values present.
        n_importance: total new edges (0 returns the inputs).
        up_sample_steps: number of steps (>= 1 when n_importance > 0).
        base_variance: fixed sharpness of step 0 (normalised units).
        scene_scale: metres -> normalised factor (interval lengths).
        jitter, generator, single_jitter: stratified inverse-CDF positions (training).
        evaluate_last: evaluate the last step's new edges too (False when the caller only needs
            the final edges, e.g. to evaluate interval midpoints afterwards).

    Returns:
        (edges [B, R, K + n_importance] sorted, the samples at those edges, or None when
        ``evaluate_last`` is False).
    """
    if n_importance <= 0:
        return samples.t, samples
    if up_sample_steps < 1:
        raise ValueError(f"up_sample_steps={up_sample_steps}: expected >= 1 when n_importance > 0")
    per_step = [n_importance // up_sample_steps] * up_sample_steps
    per_step[-1] += n_importance - sum(per_step)
    for step, n_new in enumerate(per_step):
        if n_new == 0:
            continue
        with torch.no_grad():
            w = fixed_variance_weights(samples.sdf.detach(), samples.t, base_variance * 2**step, scene_scale)
            t_new = sample_pdf(samples.t, w, n_new, jitter=jitter, generator=generator, single_jitter=single_jitter)
        if step == len(per_step) - 1 and not evaluate_last:
            return torch.sort(torch.cat([samples.t, t_new], -1), dim=-1)[0], None
        samples = merge_sorted(samples, evaluate(t_new))
    return samples.t, samples
