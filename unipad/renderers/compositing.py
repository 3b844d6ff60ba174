"""Opacity, density, weight and compositing functions shared by the SDF volume renderers (pure functions).

Shapes: leading dims [...] are usually [B, R]; S is the number of intervals along a ray. SDF values
and interval lengths are in the normalised scene frame; ``inv_s`` is the NeuS sharpness s.

Everything is computed in log space: with ls(x) = log sigmoid(x), the NeuS discrete opacity
alpha = max((sig(s a) - sig(s b)) / sig(s a), 0) has log(1 - alpha) = min(ls(s b) - ls(s a), 0),
which is finite for all SDF values (no 0/0 deep inside a surface, no epsilon needed), and the
transmittance is exp of an exclusive cumulative sum of those logs (no cumprod backward).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = [
    "DEPTH_CLIPS",
    "DEPTH_MODES",
    "composite",
    "expected_depth",
    "interval_midpoints",
    "laplace_density",
    "neus_alpha_cos",
    "neus_alpha_sdf_diff",
    "neus_cos_log_one_minus_alpha",
    "neus_log_one_minus_alpha",
    "weights_from_alpha",
    "weights_from_log_one_minus_alpha",
]

# "normalized": sum(w t) / sum(w), clipped to the ray's sampled range (the official renderer);
# "sum": the paper's plain sum(w t), which pulls rays whose weights sum below 1 towards t = 0.
DEPTH_MODES = ("normalized", "sum")
# range the normalized depth is clipped to: "ray": the ray's own samples; "frame": all samples of the frame's
# rays (the official DepthRenderer clips to the min / max over the ray bundle it renders: one frame's rays)
DEPTH_CLIPS = ("ray", "frame")


def neus_log_one_minus_alpha(
    sdf_prev: torch.Tensor, sdf_next: torch.Tensor, inv_s: torch.Tensor | float
) -> torch.Tensor:
    """log(1 - alpha) of the NeuS opacity between SDF values at an interval's two ends.

    alpha = max((sig(s * prev) - sig(s * next)) / sig(s * prev), 0).

    Args:
        sdf_prev: [..., S] SDF at the interval start (normalised units).
        sdf_next: [..., S] SDF at the interval end.
        inv_s: sharpness s (scalar tensor or float).

    Returns:
        [..., S] log(1 - alpha) <= 0.
    """
    return (F.logsigmoid(sdf_next * inv_s) - F.logsigmoid(sdf_prev * inv_s)).clamp_max(0.0)


def neus_alpha_sdf_diff(sdf_edges: torch.Tensor, inv_s: torch.Tensor | float) -> torch.Tensor:
    """The paper's alpha from SDF values at consecutive interval edges.

    Args:
        sdf_edges: [..., S+1] SDF at the S+1 edges of S intervals.
        inv_s: sharpness s.

    Returns:
        [..., S] alpha in [0, 1].
    """
    return -torch.expm1(neus_log_one_minus_alpha(sdf_edges[..., :-1], sdf_edges[..., 1:], inv_s))


def neus_cos_log_one_minus_alpha(
    sdf_mid: torch.Tensor,
    cos: torch.Tensor,
    deltas: torch.Tensor,
    inv_s: torch.Tensor | float,
    cos_anneal_ratio: float = 1.0,
) -> torch.Tensor:
    """log(1 - alpha) of the official NeuS estimator (SDF and its slope at the interval midpoint).

    The section SDFs are extrapolated from the midpoint with the (annealed, never positive)
    cosine between ray and SDF gradient: prev/next = sdf -/+ cos' * delta / 2.

    Args:
        sdf_mid: [..., S] SDF at interval midpoints.
        cos: [..., S] dot(ray direction, d sdf / d x) at the midpoints.
        deltas: [..., S] interval lengths (normalised units).
        inv_s: sharpness s.
        cos_anneal_ratio: 1.0 = no annealing (the official setting).
    """
    iter_cos = -(F.relu(-cos * 0.5 + 0.5) * (1.0 - cos_anneal_ratio) + F.relu(-cos) * cos_anneal_ratio)
    half = iter_cos * deltas * 0.5
    return neus_log_one_minus_alpha(sdf_mid - half, sdf_mid + half, inv_s)


def neus_alpha_cos(
    sdf_mid: torch.Tensor,
    cos: torch.Tensor,
    deltas: torch.Tensor,
    inv_s: torch.Tensor | float,
    cos_anneal_ratio: float = 1.0,
) -> torch.Tensor:
    """alpha [..., S] of the official NeuS estimator (see :func:`neus_cos_log_one_minus_alpha`)."""
    return -torch.expm1(neus_cos_log_one_minus_alpha(sdf_mid, cos, deltas, inv_s, cos_anneal_ratio))


def laplace_density(sdf: torch.Tensor, beta: torch.Tensor | float) -> torch.Tensor:
    """VolSDF density sigma = (1 / beta) * Psi_beta(-sdf), per normalised length.

    Psi_beta(s) = exp(s / beta) / 2 for s <= 0 and 1 - exp(-s / beta) / 2 for s > 0 (the Laplace
    CDF), so sigma -> 1 / beta deep inside (sdf < 0), = 1 / (2 beta) on the surface and decays
    like exp(-sdf / beta) outside. One exp; differentiable in ``sdf`` (also exactly on the
    surface, where both branches have slope -1 / (2 beta^2)) and ``beta``.

    Args:
        sdf: [...] signed distance, normalised units (positive outside).
        beta: Laplace scale, normalised units (scalar tensor, float or broadcastable tensor).
    """
    outside = sdf >= 0
    half = 0.5 * torch.exp(-torch.where(outside, sdf, -sdf) / beta)  # where, not abs: slope at 0
    return torch.where(outside, half, 1.0 - half) / beta


def weights_from_log_one_minus_alpha(log1m_alpha: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Weights w = T * alpha with T the exclusive product of (1 - alpha).

    Args:
        log1m_alpha: [..., S] log(1 - alpha).

    Returns:
        (weights [..., S], transmittance T [..., S]).
    """
    csum = torch.cumsum(log1m_alpha, dim=-1)
    log_t = torch.cat([torch.zeros_like(csum[..., :1]), csum[..., :-1]], dim=-1)
    trans = torch.exp(log_t)
    return trans * -torch.expm1(log1m_alpha), trans


def weights_from_alpha(alpha: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Weights w = T * alpha from alpha [..., S] in [0, 1] (exclusive cumulative product)."""
    one_minus = 1.0 - alpha
    trans = torch.cat([torch.ones_like(alpha[..., :1]), torch.cumprod(one_minus, dim=-1)[..., :-1]], dim=-1)
    return trans * alpha, trans


def composite(weights: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """sum_j w_j * values_j: weights [..., S], values [..., S] or [..., S, K] -> [...] or [..., K]."""
    if values.dim() == weights.dim():
        return (weights * values).sum(-1)
    return torch.einsum("...s,...sk->...k", weights, values)


def expected_depth(
    weights: torch.Tensor,
    t: torch.Tensor,
    mode: str = "normalized",
    clip: str = "ray",
    rays: torch.Tensor | None = None,
) -> torch.Tensor:
    """Rendered depth [..., R] from weights [..., R, S] and sample distances t [..., R, S] (metres).

    ``mode="normalized"``: sum(w t) / (sum(w) + 1e-10), clipped to [min t, max t], so a ray whose weights
    sum below 1 still renders a depth inside the samples; a ray with no weight at all (padding, or missing
    the volume) renders 0. ``mode="sum"``: sum(w t) (Eq. 4 of the paper, read literally; never clipped).

    ``clip`` picks the range: ``"ray"`` = the ray's own samples; ``"frame"`` = every sample of the rays of
    the same frame (the last two dims), restricted to ``rays`` ([..., R] bool, None = all), which is
    what the official renderer does with the bundle of one frame's rays.
    """
    if mode not in DEPTH_MODES:
        raise ValueError(f"depth_mode={mode!r}: expected one of {DEPTH_MODES}")
    if clip not in DEPTH_CLIPS:
        raise ValueError(f"depth_clip={clip!r}: expected one of {DEPTH_CLIPS}")
    raw = composite(weights, t)
    if mode == "sum":
        return raw
    acc = weights.sum(-1)
    if clip == "ray":
        lo, hi = t.amin(-1), t.amax(-1)
    else:
        keep = torch.ones_like(t, dtype=torch.bool) if rays is None else rays[..., None].expand_as(t)
        big = torch.finfo(t.dtype).max
        lo = torch.where(keep, t, big).amin((-2, -1))[..., None]  # [..., 1]: one range per frame
        hi = torch.where(keep, t, -big).amax((-2, -1))[..., None]
    depth = torch.maximum(torch.minimum(raw / (acc + 1e-10), hi), lo)
    return torch.where(acc > 0, depth, torch.zeros_like(depth))


def interval_midpoints(edges: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(midpoints [..., S], lengths [..., S]) of intervals given by edges [..., S+1]."""
    return 0.5 * (edges[..., 1:] + edges[..., :-1]), edges[..., 1:] - edges[..., :-1]
