"""VolSDF error-bounded sampling (Yariv et al. 2021): samples placed where the opacity error bound accumulates.

All functions are batched over leading dims [...] (usually [B, R]; no loop over rays). Distances t
are metres along unit rays; SDF values, the Laplace scale ``beta`` and interval lengths used in
opacities are in the normalised scene frame (metres * ``scene_scale``).

Density sigma = (1 / beta) * Psi_beta(-sdf) with Psi_beta the CDF of a zero-mean Laplace distribution of
scale beta (:func:`unipad.renderers.compositing.laplace_density`). The sampler, as implemented here:

1. T = the given initial samples (the renderer passes its stratified edges). For a sample set T
   the opacity of the rectangle (left-point) rule has the error bound
   B(T, beta) = max_k exp(-R_k) * (exp(E_k) - 1), with R_k = sum_{i<k} sigma(t_i) delta_i and
   E_k = sum_{i<=k} delta_i^2 / (4 beta^2) * exp(-d*_i / beta), where d*_i is a lower bound of the
   distance to the surface over interval i from |sdf| at its ends (1-Lipschitz SDF, triangle
   geometry; 0 where the SDF changes sign).
2. beta+ = the smallest beta' in [beta, beta_hi] with B(T, beta') <= eps, by bisection in log beta
   (beta_hi starts at sqrt(sum delta^2 / (4 log(1 + eps))), which bounds B by eps for any SDF).
3. For ``upsample_iters`` rounds: add ``n_eval`` samples drawn in proportion to each interval's
   bound term (computed with beta+), evaluate the SDF there, go to 2 with beta_hi = beta+. The
   paper stops once beta+ = beta; here every ray runs all rounds (a converged ray keeps beta+ =
   beta and just gains samples), so a ray's samples never depend on the other rays in its batch
   (chunked rendering equals batched rendering) and the cost is fixed.
4. Draw the output samples by inverse CDF of the left-rule weights at beta+ on T.

With ``upsample_iters=0`` this reduces to "uniform + importance": one bisection on the initial
samples picks the sampling beta per ray (the error-bound-driven beta schedule: as the learned beta
shrinks, the sampling beta follows it only as far as the samples can resolve it).
"""
from __future__ import annotations

import math
from collections.abc import Callable

import torch

from unipad.renderers.compositing import laplace_density, weights_from_log_one_minus_alpha
from unipad.renderers.sampling.pdf import sample_pdf
from unipad.renderers.sampling.samples import RaySamples, merge_sorted

__all__ = [
    "distance_lower_bound",
    "error_bound_beta",
    "error_bounded_samples",
    "log_error_bound_terms",
    "volsdf_left_weights",
]


def distance_lower_bound(deltas: torch.Tensor, sdf: torch.Tensor) -> torch.Tensor:
    """VolSDF's d*: a lower bound of the distance to the surface over each interval.

    With a = interval length and b, c = |sdf| at its two ends, every point of the segment is at
    least d* from the surface: the surface lies outside both balls of radius b and c around the
    ends, so d* = the distance from the segment to the boundary of their union: 0 when the balls
    do not overlap (b + c <= a) or the SDF changes sign, b (or c) when the other ball swallows the
    circle where the spheres meet beyond that end, else the height of the triangle (a, b, c) over a.

    Args:
        deltas: [..., K-1] interval lengths (normalised units).
        sdf: [..., K] SDF at the K samples (normalised units).

    Returns:
        [..., K-1] d* >= 0.
    """
    a, b, c = deltas, sdf[..., :-1].abs(), sdf[..., 1:].abs()
    s = 0.5 * (a + b + c)
    area = (s * (s - a) * (s - b) * (s - c)).clamp_min(0.0).sqrt()  # Heron
    height = 2.0 * area / a.clamp_min(1e-12)
    d = torch.where(b + c > a, height, torch.zeros_like(a))
    d = torch.where(c * c >= a * a + b * b, b, d)  # obtuse at the first end: the nearest exposed point is there
    d = torch.where(b * b >= a * a + c * c, c, d)
    same_side = sdf[..., :-1] * sdf[..., 1:] > 0
    return torch.where(same_side, d, torch.zeros_like(d))


class _ErrorBound:
    """The beta-independent parts of the VolSDF bound of one sample set, for repeated evaluation.

    Args:
        deltas: [..., K-1] interval lengths (normalised units).
        sdf: [..., K] SDF at the samples (normalised units).
    """

    def __init__(self, deltas: torch.Tensor, sdf: torch.Tensor):
        left = sdf[..., :-1]
        self.deltas = deltas
        self.inside = left < 0
        self.quarter_d2 = 0.25 * deltas.square()
        self.distances = torch.stack([left.abs(), distance_lower_bound(deltas, sdf)])  # [2, ..., K-1]

    def log_terms(self, beta: torch.Tensor | float) -> torch.Tensor:
        """[..., K-1] log(exp(-R_k) (exp(E_k) - 1)) for beta (scalar or [..., 1]); -inf where 0."""
        inv = 1.0 / beta
        ex = torch.exp(self.distances * -inv)  # one exp for the density and the error terms
        half = 0.5 * ex[0]
        tau = torch.where(self.inside, 1.0 - half, half) * (self.deltas * inv)  # left-rule optical depth
        r_excl = torch.cumsum(tau, -1) - tau
        err = torch.cumsum(self.quarter_d2 * ex[1] * (inv * inv), -1)  # alpha / (4 beta) = 1 / (4 beta^2)
        return err + torch.log(-torch.expm1(-err)) - r_excl  # log(expm1(err)) without overflow

    def max_log(self, beta: torch.Tensor | float) -> torch.Tensor:
        """[...] log B(T, beta), the bound of the whole ray."""
        return self.log_terms(beta).amax(-1)


def log_error_bound_terms(deltas: torch.Tensor, sdf: torch.Tensor, beta: torch.Tensor | float) -> torch.Tensor:
    """log of the VolSDF opacity error bound on each interval: log(exp(-R_k) (exp(E_k) - 1)).

    R_k = sum_{i<k} sigma(t_i) delta_i (left-rule optical depth before interval k) and
    E_k = sum_{i<=k} delta_i^2 exp(-d*_i / beta) / (4 beta^2) (alpha = 1 / beta); the bound of the
    sample set is the maximum over k. Computed in log space (no overflow for tiny beta).

    Args:
        deltas: [..., K-1] interval lengths (normalised units).
        sdf: [..., K] SDF at the samples (normalised units).
        beta: scale, scalar or [..., 1].

    Returns:
        [..., K-1] log bound terms (-inf where the bound is 0).
    """
    return _ErrorBound(deltas, sdf).log_terms(beta)


def _bisect_beta(bound: _ErrorBound, beta: torch.Tensor, beta_hi: torch.Tensor, eps: float, iters: int) -> torch.Tensor:
    """Smallest beta' in [beta, beta_hi] with B(T, beta') <= eps per ray (see :func:`error_bound_beta`)."""
    log_eps = math.log(eps)
    lo = beta.expand_as(beta_hi)
    done = bound.max_log(lo[..., None]) <= log_eps
    hi = beta_hi
    for _ in range(iters):
        mid = (lo * hi).sqrt()
        good = bound.max_log(mid[..., None]) <= log_eps
        hi = torch.where(good, mid, hi)
        lo = torch.where(good, lo, mid)
    return torch.where(done, beta, hi)


def error_bound_beta(
    deltas: torch.Tensor,
    sdf: torch.Tensor,
    beta: torch.Tensor,
    beta_hi: torch.Tensor,
    eps: float,
    iters: int,
) -> torch.Tensor:
    """Smallest beta' in [beta, beta_hi] with B(T, beta') <= eps, per ray (geometric bisection).

    Args:
        deltas: [..., K-1] interval lengths (normalised units).
        sdf: [..., K] SDF at the samples (normalised units).
        beta: learned scale (scalar tensor, detached).
        beta_hi: [...] a value whose bound is <= eps (>= beta).
        eps: error bound on the opacity.
        iters: bisection steps (relative precision (beta_hi / beta) ** (2 ** -iters)).

    Returns:
        [...] beta+ (exactly ``beta`` where beta already meets the bound).
    """
    return _bisect_beta(_ErrorBound(deltas, sdf), beta, beta_hi, eps, iters)


def volsdf_left_weights(t: torch.Tensor, sdf: torch.Tensor, beta: torch.Tensor, scene_scale: float) -> torch.Tensor:
    """Rectangle-rule weights [..., K-1] of the intervals between samples t [..., K] (density at starts).

    Args:
        t: [..., K] sorted distances (metres); sdf: [..., K] SDF there (normalised).
        beta: scale, scalar or [..., 1].
        scene_scale: metres -> normalised.
    """
    deltas = (t[..., 1:] - t[..., :-1]) * scene_scale
    w, _ = weights_from_log_one_minus_alpha(-laplace_density(sdf[..., :-1], beta) * deltas)
    return w


def error_bounded_samples(
    t0: torch.Tensor,
    sdf0: torch.Tensor,
    evaluate_sdf: Callable[[torch.Tensor], torch.Tensor],
    beta: torch.Tensor,
    n_out: int,
    scene_scale: float,
    n_eval: int = 32,
    eps: float = 0.1,
    upsample_iters: int = 3,
    beta_iters: int = 10,
    jitter: bool = False,
    generator: torch.Generator | None = None,
    single_jitter: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """VolSDF error-bounded sampling (module doc, steps 1-4), no gradients.

    Args:
        t0: [..., K0] sorted initial samples (metres), K0 >= 2.
        sdf0: [..., K0] SDF there (normalised; detached).
        evaluate_sdf: t [..., k] -> SDF [..., k] (called without autograd).
        beta: learned Laplace scale (scalar tensor; detached here).
        n_out: samples returned.
        scene_scale: metres -> normalised.
        n_eval: samples added per upsampling round.
        eps: opacity error bound.
        upsample_iters: upsampling rounds (0 = one bisection on t0, no new samples).
        beta_iters: bisection steps per round.
        jitter, generator, single_jitter: stratified inverse-CDF positions (training).

    Returns:
        (samples [..., n_out] sorted, detached; beta+ [...] the per-ray sampling scale).
    """
    with torch.no_grad():
        beta = beta.detach().to(t0.dtype)
        t, sdf = t0.detach(), sdf0.detach()
        deltas = (t[..., 1:] - t[..., :-1]) * scene_scale
        # any SDF: E_k <= sum delta^2 / (4 beta^2), so this beta bounds the error by eps
        beta_hi = (deltas.square().sum(-1) / (4.0 * math.log1p(eps))).sqrt().clamp_min(float(beta))
        for it in range(upsample_iters + 1):
            bound = _ErrorBound(deltas, sdf)
            beta_plus = _bisect_beta(bound, beta, beta_hi, eps, beta_iters)
            if it == upsample_iters:
                break  # (no early exit when all rays converge: results must not depend on the batch)
            # new samples where the bound (at beta+) accumulates
            log_terms = bound.log_terms(beta_plus[..., None])
            pdf = torch.exp(log_terms - log_terms.amax(-1, keepdim=True).clamp_min(-1e30))
            t_new = sample_pdf(t, pdf, n_eval, jitter=jitter, generator=generator, single_jitter=single_jitter)
            merged = merge_sorted(RaySamples(t, sdf), RaySamples(t_new, evaluate_sdf(t_new).detach()))
            t, sdf = merged.t, merged.sdf
            deltas = (t[..., 1:] - t[..., :-1]) * scene_scale
            beta_hi = beta_plus
        w = volsdf_left_weights(t, sdf, beta_plus[..., None], scene_scale)
        samples = sample_pdf(t, w, n_out, jitter=jitter, generator=generator, single_jitter=single_jitter)
    return samples, beta_plus
