"""UniSurf's interval around the surface: its half-width schedule and its ends along each ray.

delta_k = max(delta_max * exp(-k * decay), delta_min) (normalised units) at training step k; the
interval [t_s - delta, t_s + delta] around the root t_s is clipped to the ray's [near, far].
"""
from __future__ import annotations

import math

import torch

__all__ = ["surface_interval", "unisurf_delta"]


def unisurf_delta(step: int | torch.Tensor, delta_max: float, delta_min: float, decay: float) -> torch.Tensor | float:
    """UniSurf interval half-width delta_k = max(delta_max * exp(-k * decay), delta_min) (normalised units).

    Args:
        step: training step k (int or integer tensor).
        delta_max, delta_min: start and floor of the half-width.
        decay: exponential decay rate per step.
    """
    if torch.is_tensor(step):
        return (delta_max * torch.exp(-decay * step.to(torch.float64))).clamp_min(delta_min)
    return max(delta_max * math.exp(-decay * step), delta_min)


def surface_interval(
    t_root: torch.Tensor,
    has_root: torch.Tensor,
    half_width: torch.Tensor | float,
    t_near: torch.Tensor,
    t_far: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Ends of [t_root - half_width, t_root + half_width] clipped to [t_near, t_far] (all metres).

    Args:
        t_root, has_root: [...] root distance and whether the ray has one.
        half_width: half-width, metres (float or scalar tensor).
        t_near, t_far: [...] the ray's interval.

    Returns:
        (lo [...], hi [...]); rays without a root get their whole interval [t_near, t_far].
    """
    lo = torch.where(has_root, torch.maximum(t_root - half_width, t_near), t_near)
    hi = torch.where(has_root, torch.minimum(t_root + half_width, t_far), t_far)
    return lo, hi
